"""Realtime common start (issue 16) on a real DDS domain: simulator, leader and obstacle node in
realtime mode with ``realtime_start_topic`` hold their first tick until the start instant S arrives
(``/ffsm/start_at``, published here as the run monitor), then all start at S (the leader and the obstacle node ``realtime_phase_s`` after it, with their
trajectory time still counted from S).

Not timed: what is checked is exact (every node reports the same S; the leader's and the obstacle
node's trajectory time 0 *is* S, checked through the positions they publish; no state, pose or
obstacle message is stamped before S), never how close to S a node woke up.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from rosnode import TestSideNode

TOPIC = '/ffsm/start_at'
PHASE_S = 0.005          # the leader and the obstacle node tick half a period after the simulator


@pytest.mark.ros
def test_realtime_nodes_start_at_the_common_instant(ros_domain):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState, PointCloud2
    from std_msgs.msg import Float64MultiArray, Header

    from ffsm_interfaces import startgate
    from ffsm_interfaces import topics as T
    from ffsm_interfaces.admission import RUN_MONITOR
    from ffsm_interfaces.convert import cloud_to_obstacles, labelled_row, ns_to_stamp, stamp_to_ns
    from ffsm_graph.launcher import GraphSpec, Launcher, NodeSpec

    common = {'realtime_start_topic': TOPIC, 'diagnostics_period_s': 0.2}
    spec = GraphSpec(nodes=(
        NodeSpec('ffsm_sim', executable='ffsm_sim_node', parameters={**common, 'mode': 'realtime'}),
        NodeSpec('virtual_leader', executable='virtual_leader_node',
                 parameters={**common, 'mode': 'realtime', 'realtime_phase_s': PHASE_S}),
        NodeSpec('obstacle_node', executable='obstacle_node',
                 parameters={**common, 'mode': 'realtime', 'realtime_phase_s': PHASE_S}),
    ))
    with Launcher(spec, domain=ros_domain, echo=False, grace_int=3.0) as graph:
        h = TestSideNode(RUN_MONITOR)                 # the entitled publisher of the start instant
        try:
            js, poses, truth, clouds, diags = [], [], [], [], []
            h.node.create_subscription(JointState, T.TOPIC_JOINT_STATES, js.append, T.qos(T.QOS_STATE))
            h.node.create_subscription(PoseStamped, T.TOPIC_LEADER_POSE, poses.append, T.qos(T.QOS_STATE))
            h.node.create_subscription(Float64MultiArray, T.TOPIC_LEADER_TRUTH, truth.append, T.qos(T.QOS_LOG))
            h.node.create_subscription(PointCloud2, T.TOPIC_OBSTACLES, clouds.append, T.qos(T.QOS_STATE))
            h.node.create_subscription(DiagnosticArray, T.TOPIC_DIAGNOSTICS, diags.append, T.qos(T.QOS_STATE))
            pub = h.node.create_publisher(Header, TOPIC, T.qos(T.QOS_START))
            assert h.spin_until(lambda: pub.get_subscription_count() >= 3, 20.0), 'start gate not subscribed'
            h.spin_for(1.0)
            assert not js and not poses and not clouds, 'a node ticked before the run was opened'
            start_ns = startgate.start_instant_ns(time.time_ns())
            msg = Header()
            msg.stamp = ns_to_stamp(start_ns)
            pub.publish(msg)

            def reported() -> dict[str, str]:
                out = {}
                for d in diags:
                    for st in d.status:
                        v = {kv.key: kv.value for kv in st.values}
                        if 'start_instant_ns' in v:
                            out[st.name] = v['start_instant_ns']
                return out
            assert h.spin_until(lambda: len(reported()) == 3 and len(js) > 20 and len(poses) > 20
                                and len(clouds) > 20, 30.0), f'nodes did not start: {reported()}'
            assert graph.failure is None
        finally:
            h.close()

    assert reported() == {'ffsm_sim': str(start_ns), 'virtual_leader': str(start_ns),
                          'obstacle_node': str(start_ns)}
    assert min(stamp_to_ns(m.header.stamp) for m in js) >= start_ns
    # with realtime_phase_s the leader's and the obstacle node's ticks start that much after S
    assert min(stamp_to_ns(m.header.stamp) for m in poses) >= start_ns + PHASE_S * 1e9
    assert min(stamp_to_ns(m.header.stamp) for m in clouds) >= start_ns + PHASE_S * 1e9
    # the leader's trajectory time is t - S (the phase shifts its ticks, not its time): the default circle x = cos(t - S), y = sin(t - S)
    for m in truth[:50]:
        r = labelled_row(m)
        tau = (round(r['t_s'] * 1e9) - start_ns) * 1e-9
        assert (r['x_m'], r['y_m']) == pytest.approx((math.cos(tau), math.sin(tau)), abs=1e-6)
    # the obstacle node's motion time is t - S too (the default: the paper's obstacle)
    from obstacle_node.motions import obstacle_states, obstacles_from_list
    obs = obstacles_from_list(None)
    for c in clouds[:50]:
        states, _ids = cloud_to_obstacles(c)
        tau = (stamp_to_ns(c.header.stamp) - start_ns) * 1e-9
        np.testing.assert_allclose(states[:, :2], obstacle_states(obs, tau)[0][:, :2], atol=1e-9)
