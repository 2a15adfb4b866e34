"""Admission rules without DDS (ffsm_interfaces.admission): publisher gate, stamps against the own clock,
the entitled publishers the launcher derives from the graph it starts (issue 15)."""
from __future__ import annotations

import pytest

from ffsm_interfaces import topics as T
from ffsm_interfaces.admission import (PublisherGate, default_publishers, format_input_publishers, gate_config,
                                  graph_publishers, judge_stamp, parse_input_publishers)
from ffsm_model.errors import ConfigError

SIM_GID, NMPC_GID, STRAY_GID, NEW_GID = b'\x01' * 16, b'\x02' * 16, b'\x03' * 16, b'\x04' * 16


class Graph:
    """A fake ROS graph: topic -> [(gid (24 bytes, as rmw lists it), node name)]."""

    def __init__(self) -> None:
        self.pubs = {T.TOPIC_JOINT_STATES: [(SIM_GID + b'\0' * 8, 'ffsm_sim'), (STRAY_GID + b'\0' * 8, 'stray')],
                     T.TOPIC_TORQUE_CMD: [(NMPC_GID + b'\0' * 8, 'ffsm_nmpc')]}
        self.calls = 0

    def __call__(self, topic):
        self.calls += 1
        return list(self.pubs.get(topic, []))


def test_gate_admits_the_entitled_node_refuses_and_counts_the_others():
    g = Graph()
    now = [0.0]
    gate = PublisherGate(default_publishers(), g, clock=lambda: now[0], retry_s=0.05)
    assert gate.check(T.TOPIC_JOINT_STATES, SIM_GID) is None
    assert gate.check(T.TOPIC_JOINT_STATES, STRAY_GID) == 'foreign_publisher'
    assert gate.check(T.TOPIC_JOINT_STATES, NMPC_GID) == 'unknown_publisher'     # not on that topic
    assert gate.check(T.TOPIC_JOINT_STATES, None) == 'unknown_publisher'
    assert gate.check(T.TOPIC_TORQUE_CMD, SIM_GID) == 'unknown_publisher'
    assert gate.count(T.TOPIC_JOINT_STATES, 'foreign_publisher') == 1
    assert gate.count(T.TOPIC_JOINT_STATES, 'unknown_publisher') == 2
    # verdicts of named GIDs are cached; an unknown GID is looked up again only after retry_s
    calls = g.calls
    for _ in range(100):
        gate.check(T.TOPIC_JOINT_STATES, SIM_GID)
        gate.check(T.TOPIC_JOINT_STATES, STRAY_GID)
        gate.check(T.TOPIC_JOINT_STATES, NEW_GID)
    assert g.calls == calls + 1            # NEW_GID once; then it waits for retry_s
    g.pubs[T.TOPIC_JOINT_STATES].append((NEW_GID, 'ffsm_sim'))   # its node's discovery data arrives
    assert gate.check(T.TOPIC_JOINT_STATES, NEW_GID) == 'unknown_publisher'
    now[0] = 0.06
    assert gate.check(T.TOPIC_JOINT_STATES, NEW_GID) is None
    # a topic without an entitled publisher is not guarded
    assert not gate.guards('/some/other') and gate.check('/some/other', STRAY_GID) is None


def test_allow_foreign_publishers_turns_the_check_off():
    cfg = gate_config({'allow_foreign_publishers': True})
    gate = PublisherGate(cfg.publishers, Graph(), allow_foreign=cfg.allow_foreign)
    assert not gate.guards(T.TOPIC_JOINT_STATES)
    assert gate.check(T.TOPIC_JOINT_STATES, STRAY_GID) is None


def test_input_publishers_override_the_defaults_and_bad_entries_are_named():
    cfg = gate_config({'input_publishers': ['/ffsm/joint_states=stray', '/extra=x']})
    assert cfg.publishers[T.TOPIC_JOINT_STATES] == 'stray' and cfg.publishers['/extra'] == 'x'
    assert cfg.publishers[T.TOPIC_TORQUE_CMD] == 'ffsm_nmpc'          # not listed: default
    gate = PublisherGate(cfg.publishers, Graph())
    assert gate.check(T.TOPIC_JOINT_STATES, STRAY_GID) is None
    assert gate.check(T.TOPIC_JOINT_STATES, SIM_GID) == 'foreign_publisher'
    for bad in (['ffsm/joint_states=x'], ['/a'], ['/a='], ['/a=ns/node']):
        with pytest.raises(ConfigError, match=r'input_publishers\[0\]'):
            parse_input_publishers(bad)
    m = {'/b': 'n1', '/a': 'n2'}
    assert parse_input_publishers(format_input_publishers(m)) == m


def test_stamp_is_judged_against_the_own_clock():
    tol = 500_000_000
    assert judge_stamp(0, 0, tol) is None
    assert judge_stamp(tol, 0, tol) is None
    assert judge_stamp(tol + 1, 0, tol) == 'future_stamp'          # before the first /clock too
    assert judge_stamp(100 * 10**9, 99 * 10**9, tol) == 'future_stamp'
    assert judge_stamp(0, 100 * 10**9, tol) is None                 # old: the ordering checks' business


def test_graph_publishers_follow_the_node_names_and_remaps_of_the_graph():
    pubs = graph_publishers([('sim_a', 'ffsm_sim_node', {'ffsm/joint_states': '/a/joint_states'}),
                             ('ctl', 'ffsm_nmpc_node', {}),
                             ('rec', 'ffsm_recorder', {}), ('tool', None, {})])
    assert pubs['/a/joint_states'] == 'sim_a' and T.TOPIC_JOINT_STATES not in pubs
    assert pubs[T.TOPIC_CLOCK] == 'sim_a' and pubs[T.TOPIC_TORQUE_CMD] == 'ctl'
    assert T.TOPIC_LEADER_POSE not in pubs        # no leader in this graph: the default stays
    assert T.TOPIC_START not in pubs
    assert set(pubs.values()) == {'sim_a', 'ctl'}
    with pytest.raises(ConfigError, match='input_publishers'):
        graph_publishers([('s1', 'ffsm_sim_node', {}), ('s2', 'ffsm_sim_node', {})])
    # two simulators are fine when their topics do not collide
    two = graph_publishers([('s1', 'ffsm_sim_node', {}),
                            ('s2', 'ffsm_sim_node', {t: '/s2' + t for t in
                                                     (T.TOPIC_CLOCK, T.TOPIC_JOINT_STATES, T.TOPIC_BASE_ODOM,
                                                      T.TOPIC_EE_POSE, T.TOPIC_SIM_MARKERS)})])
    assert two[T.TOPIC_CLOCK] == 's1' and two['/s2' + T.TOPIC_CLOCK] == 's2'


def test_launcher_gives_every_admitting_node_the_graphs_publishers():
    from ffsm_graph.launcher import GraphSpec, Launcher, NodeSpec
    spec = GraphSpec((NodeSpec('my_sim', executable='ffsm_sim_node', parameters={'mode': 'lockstep'}),
                      NodeSpec('my_ctl', executable='ffsm_nmpc_node',
                               parameters={'input_publishers': ['/ffsm/start=me']}),
                      NodeSpec('rec', executable='ffsm_recorder', parameters={'out': '/tmp/x'}),
                      NodeSpec('talker', module='some.module', parameters={'a': 1})))
    graph = Launcher(spec)                       # nothing started
    sim, ctl, rec, talker = (graph.parameters(n) for n in spec.nodes)
    for p in (sim, ctl, rec):
        got = parse_input_publishers(p['input_publishers'])
        assert got[T.TOPIC_JOINT_STATES] == 'my_sim' and got[T.TOPIC_TORQUE_CMD] == 'my_ctl'
        assert T.TOPIC_LEADER_POSE not in got
    assert parse_input_publishers(ctl['input_publishers'])[T.TOPIC_START] == 'me'    # the spec's own entry wins
    assert sim['mode'] == 'lockstep'
    assert talker == {'a': 1}                    # not one of the project's nodes: untouched


def test_recorder_ledger_uses_the_input_publishers():
    from ffsm_recorder.recorder import PublisherLedger, config_from_values
    cfg = config_from_values({'out': '/tmp/x', 'input_publishers': ['/ffsm/joint_states=my_sim']})
    led = PublisherLedger()
    led.entitled.update(dict(cfg.input_publishers))
    led.note(T.TOPIC_JOINT_STATES, SIM_GID, 1)
    led.note(T.TOPIC_JOINT_STATES, STRAY_GID, 2)
    led.resolve(lambda topic: [(SIM_GID, 'my_sim'), (STRAY_GID, 'ffsm_sim')])
    assert led.summary()['not_entitled'] == {T.TOPIC_JOINT_STATES: [2]}
    with pytest.raises(ConfigError, match=r'input_publishers\[0\]'):
        config_from_values({'out': '/tmp/x', 'input_publishers': ['nope']})


# ---------------------------------------------------------------- the A/B executor loops (ROS)

@pytest.mark.ros
@pytest.mark.parametrize('exe,env', [('virtual_leader_node', {'FFSM_SPIN': 'executor'})])
def test_unchecked_executor_loop_needs_allow_foreign_publishers(ros_domain, exe, env):
    """The executor loops cannot check publishers (rclpy's take has no GID): with the check on, the
    node refuses to start (exit 2, naming the parameter); with allow_foreign_publishers it runs and
    stops cleanly."""
    import os
    import signal
    import subprocess
    import sys

    from diagnostic_msgs.msg import DiagnosticArray

    from ffsm_graph import procs
    from rosnode import TestSideNode
    argv = [os.path.join(os.path.dirname(sys.executable), exe), '--ros-args']
    penv = dict(os.environ, **env)
    r = subprocess.run(argv, env=penv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    assert 'allow_foreign_publishers' in r.stderr and list(env)[0] in r.stderr, r.stderr[-2000:]

    side = TestSideNode('admission_test_watcher')
    got = []
    side.node.create_subscription(DiagnosticArray, T.TOPIC_DIAGNOSTICS, got.append, T.qos(T.QOS_STATE))
    p = subprocess.Popen(argv + ['-p', 'allow_foreign_publishers:=true'], env=penv, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, start_new_session=True,
                         preexec_fn=procs.node_preexec)
    try:
        assert side.spin_until(lambda: bool(got) or p.poll() is not None, timeout=60.0) and p.poll() is None, \
            p.stdout.read()[-2000:] if p.poll() is not None else 'no diagnostics'
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=30) == 0
    finally:
        if p.poll() is None:
            procs.stop_group(p)
        p.stdout.close()
        side.close()
