"""Parameters as a ROS 2 user expects them (issue 17): real descriptors (type, range, read-only),
live ``set_parameters`` of the controller's weights, limits, damper gains and predictor choice
(validated, applied at the next step, recorded in the bag), and unknown keys rejected by name.

Pure part: the descriptors built from the specs, ``NmpcController.reconfigure`` and the tracker's,
the ``./ffsm param`` value parser and printout, parameter events read back from a bag. ROS part:
the controller node started with a misspelt key exits 2 naming it; on a running node
``./ffsm param describe / set / get`` show the range, refuse read-only and cross-checked values
with the node's reason, and accept a live one; in-process, a set is applied at the next step.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_nmpc_node.config import LIVE_PARAMS, NMPC_PARAMS, NmpcConfig, config_from_dict
from ffsm_nmpc_node.mpc import NmpcController
from ffsm_nmpc_node.params import NODE_PARAMS
from ffsm_nmpc_node.reference import ReferenceTracker

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PARAMS_FILE = ROOT / 'ros2_ws/params/ffsm_nmpc.yaml'


# ------------------------------------------------------------------------------------------ pure
def test_descriptors_carry_the_type_the_range_and_read_only():
    from rcl_interfaces.msg import ParameterType

    from ffsm_interfaces.rosparams import descriptor
    by = {s.name: descriptor(s) for s in NODE_PARAMS}
    np_ = by['Np']
    assert np_.type == ParameterType.PARAMETER_INTEGER and np_.read_only and not np_.dynamic_typing
    assert (np_.integer_range[0].from_value, np_.integer_range[0].to_value) == (1, 200)
    q = by['Q']
    assert q.type == ParameterType.PARAMETER_DOUBLE and not q.read_only
    assert q.floating_point_range[0].from_value == 0.0 and q.floating_point_range[0].to_value == math.inf
    assert '> 0;' in q.additional_constraints and '[1/m^2]' in q.description
    assert by['predictor'].type == ParameterType.PARAMETER_STRING and 'one of auto' in by['predictor'].additional_constraints
    assert by['tau_max'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    for s in NODE_PARAMS:
        d = by[s.name]
        assert d.read_only == (not s.live), s.name
        if s.type in ('float', 'int') and (s.min is not None or s.max is not None):
            assert d.floating_point_range or d.integer_range, s.name
    # what sizes the QP or the buffers is never live
    assert not {'h', 'Np', 'Nc', 'max_obstacles', 'damper_stride', 'qp_solver', 'predictor_N'} & LIVE_PARAMS
    assert {'Q', 'T', 'tau_max', 'xi', 'd_uf', 'predictor'} <= LIVE_PARAMS


def _far_state(model):
    """Arm at rest with the reference 0.4 m away: the tracking QP asks for the largest torque."""
    q = np.array([0.0, 0.0, 0.0, 0.6, 0.9])
    qd = np.zeros(5)
    ee = fm.end_effector_position(model, q)
    R = np.tile(ee + np.array([0.4, 0.0]), (NmpcConfig().Np, 1))
    return q, qd, R


def test_reconfigure_applies_live_parameters_at_the_next_step_and_keeps_the_plan():
    model = fm.default_model()
    ctrl = NmpcController(model, config_from_dict({'tau_max': [10.0]}))
    q, qd, R = _far_state(model)
    first = ctrl.step(0.0, q, qd, R)
    assert np.max(np.abs(first.tau)) > 2.0            # the far reference needs more than 2 N m
    changed = ctrl.reconfigure(config_from_dict({'tau_max': [2.0], 'Q': 2.0e6}))
    assert sorted(changed) == ['Q', 'tau_max']
    assert ctrl.counters['steps'] == 1                 # counters and plan kept
    second = ctrl.step(0.01, q, qd, R)
    assert np.all(np.abs(second.tau) <= 2.0 + 1e-9)
    # the step after a reconfigure equals a fresh controller's with the new values and the same plan
    ctrl2 = NmpcController(model, config_from_dict({'tau_max': [10.0]}))
    ctrl2.step(0.0, q, qd, R)
    ctrl2.reconfigure(config_from_dict({'tau_max': [2.0], 'Q': 2.0e6}))
    fresh2 = NmpcController(model, config_from_dict({'tau_max': [2.0], 'Q': 2.0e6}))
    fresh2._u_prev, fresh2._dU, fresh2._plan_valid = ctrl2._u_prev.copy(), ctrl2._dU.copy(), ctrl2._plan_valid  # noqa: SLF001
    fresh2._plan_U, fresh2._plan_shift = ctrl2._plan_U, ctrl2._plan_shift     # noqa: SLF001
    fresh2._safe_steps = ctrl2._safe_steps                                     # noqa: SLF001
    a, b = ctrl2.step(0.01, q, qd, R), fresh2.step(0.01, q, qd, R)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-9)


def test_reconfigure_refuses_what_is_read_at_start_naming_it():
    ctrl = NmpcController(fm.default_model())
    with pytest.raises(ConfigError) as e:
        ctrl.reconfigure(config_from_dict({'Np': 30}))
    assert e.value.name == 'Np'
    with pytest.raises(ConfigError) as e:
        ctrl.reconfigure(config_from_dict({'qp_solver': 'osqp'}))
    assert e.value.name == 'qp_solver'
    assert ctrl.config == NmpcConfig()                   # nothing applied


def test_tracker_switches_predictor_and_keeps_the_history():
    tr = ReferenceTracker(config_from_dict({'predictor': 'poly'}))
    t = np.arange(0, 2.0, 0.01)
    for ti in t:
        tr.on_pose(ti, [math.cos(ti), math.sin(ti)])
    n_before = len(tr._t)                                # noqa: SLF001
    tr.reconfigure(config_from_dict({'predictor': 'circle', 'cf_timeout': 0.2}))
    assert tr.config.predictor == 'circle' and tr.config.cf_timeout == 0.2
    assert len(tr._t) == n_before and tr._t.maxlen >= n_before   # noqa: SLF001
    # a circle predictor on a circle is exact: 0.5 s into an outage
    times = t[-1] + 0.5 + 0.01 * np.arange(1, 21)
    R, _, info = tr.horizon(t[-1] + 0.5, times)
    assert info.cf
    np.testing.assert_allclose(R, np.c_[np.cos(times), np.sin(times)], atol=1e-6)


def test_param_tool_parses_values_to_the_declared_type():
    from ffsm_graph.param_tool import parse_value
    assert parse_value('3e6', 3) == 3.0e6 and isinstance(parse_value('2000000', 3), float)
    assert parse_value('[8, 8]', 8) == [8.0, 8.0] and all(isinstance(x, float) for x in parse_value('[8, 8]', 8))
    assert parse_value('inf', 3) == math.inf
    assert parse_value('circle', 4) == 'circle' and parse_value('true', 1) is True
    assert parse_value('12', 2) == 12 and isinstance(parse_value('12', 2), int)
    for bad in ('{a: 1}', '', '[1, 2'):
        with pytest.raises(ValueError):
            parse_value(bad, 3)


def test_describe_text_is_ros2_param_describe():
    from ffsm_graph.param_tool import describe_text
    from ffsm_interfaces.rosparams import descriptor
    spec = {s.name: s for s in NMPC_PARAMS}['Np']
    text = describe_text(descriptor(spec))
    assert text.splitlines()[:3] == ['Parameter name: Np', '  Type: integer',
                                     '  Description: prediction horizon [steps]']
    assert '    Read only: true' in text and '    Min value: 1' in text and '    Max value: 200' in text


def test_parameter_changes_are_read_back_from_a_bag(tmp_path):
    """A bag holding ``/parameter_events`` (as the recorder writes it) gives ``parameter_changes``;
    declarations (``new_parameters``) are not changes."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from ffsm_eval.evaluation import load_run
    ts = get_typestore(Stores.ROS2_JAZZY)
    M = ts.types
    Time = M['builtin_interfaces/msg/Time']
    PV, P, PE = M['rcl_interfaces/msg/ParameterValue'], M['rcl_interfaces/msg/Parameter'], M['rcl_interfaces/msg/ParameterEvent']

    def value(**kw):
        base = dict(type=0, bool_value=False, integer_value=0, double_value=0.0, string_value='',
                    byte_array_value=np.zeros(0, np.uint8), bool_array_value=np.zeros(0, bool),
                    integer_array_value=np.zeros(0, np.int64), double_array_value=np.zeros(0),
                    string_array_value=[])
        base.update(kw)
        return PV(**base)
    events = [
        (1.0, PE(stamp=Time(sec=1, nanosec=0), node='/ffsm_nmpc',
                 new_parameters=[P(name='Q', value=value(type=3, double_value=1e6))],
                 changed_parameters=[], deleted_parameters=[])),
        (5.5, PE(stamp=Time(sec=5, nanosec=500_000_000), node='/ffsm_nmpc', new_parameters=[],
                 changed_parameters=[P(name='tau_max', value=value(type=8, double_array_value=np.array([4.0, 4.0]))),
                                     P(name='predictor', value=value(type=4, string_value='circle'))],
                 deleted_parameters=[])),
    ]
    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/parameter_events', 'rcl_interfaces/msg/ParameterEvent', typestore=ts)
        for t, msg in events:
            w.write(conn, int(t * 1e9), ts.serialize_cdr(msg, 'rcl_interfaces/msg/ParameterEvent'))
    run = load_run(bag)
    assert run.parameter_changes == [
        {'t_s': 5.5, 'node': '/ffsm_nmpc', 'name': 'tau_max', 'value': [4.0, 4.0]},
        {'t_s': 5.5, 'node': '/ffsm_nmpc', 'name': 'predictor', 'value': 'circle'}]


# ------------------------------------------------------------------------------------------- ROS
def _start(*params: str, params_file: Path | None = None) -> subprocess.Popen:
    args = [str(BIN / 'ffsm_nmpc_node'), '--ros-args']
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=dict(os.environ))


@pytest.mark.ros
def test_a_misspelt_key_stops_the_node_naming_it(ros_domain, tmp_path):
    from rosnode import exit_output
    bad_file = tmp_path / 'p.yaml'
    bad_file.write_text(PARAMS_FILE.read_text().replace('    Q_terminal:', '    Q_terminl:', 1))
    assert 'Q_terminl' in bad_file.read_text()
    for proc, key in ((_start('dampr_margin:=0.02'), 'dampr_margin'), (_start(params_file=bad_file), 'Q_terminl')):
        out = exit_output(proc)
        assert proc.returncode == 2, out
        assert f'invalid parameter {key}: unknown parameter of node ffsm_nmpc' in out
        assert 'Traceback' not in out


def _param(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'ffsm_graph.cli', 'param', *args, '--timeout', '15'],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)


@pytest.mark.ros
def test_ffsm_param_describes_sets_and_refuses_on_a_running_controller(ros_domain):
    from rosnode import stop_node
    proc = _start('Q:=2000000', params_file=PARAMS_FILE)        # an int override of a double: accepted
    try:
        d = _param('describe', 'ffsm_nmpc', 'Np')
        assert d.returncode == 0, d.stderr
        assert 'Read only: true' in d.stdout and 'Min value: 1' in d.stdout and 'Max value: 200' in d.stdout
        g = _param('get', '/ffsm_nmpc', 'Q')
        assert g.stdout.strip() == 'Double value is: 2000000.0', (g.stdout, g.stderr)
        s = _param('set', 'ffsm_nmpc', 'Q', '3e6')
        assert s.returncode == 0 and 'Set parameter successful' in s.stdout, s.stderr
        assert _param('get', 'ffsm_nmpc', 'Q').stdout.strip() == 'Double value is: 3000000.0'
        s = _param('set', 'ffsm_nmpc', 'tau_max', '[3, 3]')
        assert s.returncode == 0, s.stderr
        refused = {('Np', '30'): 'read-only parameter: Np',
                   ('d_uf', '0.2'): 'd_sr: must be > d_uf',            # cross-check, named
                   ('xi', '-1'): 'out of range',                        # rclpy's range check
                   ('predictor', 'oracle'): 'predictor: must be one of'}
        for (name, value), reason in refused.items():
            r = _param('set', 'ffsm_nmpc', name, value)
            assert r.returncode == 1 and reason in r.stderr, (name, r.stdout, r.stderr)
        assert _param('get', 'ffsm_nmpc', 'd_uf').stdout.strip() == 'Double value is: 0.05'
        assert 'error: /ffsm_nope' in _param('get', 'ffsm_nope', 'Q').stderr.replace('node /', '/')
    finally:
        out = stop_node(proc)
    assert 'Traceback' not in out, out


@pytest.mark.ros
def test_a_set_is_applied_at_the_next_step_in_the_node(ros_domain):
    """In-process: ``set_parameters`` on the node queues the validated configuration; the next
    control step runs with it (torque within the new limit) and counts ``parameter_changes``."""
    import rclpy
    from rclpy.parameter import Parameter

    from ffsm_nmpc_node.node import NmpcNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = NmpcNode(context=ctx, diagnostics_timer=False,
                    parameter_overrides=[Parameter('allow_foreign_publishers', value=True)])
    try:
        model = node.cfg.model
        q, qd, R = _far_state(model)
        node.ref.on_pose(0.0, R[0])
        node.ref.on_preview(0.01 * np.arange(1, 21), R)
        res = node.set_parameters([Parameter('tau_max', value=[1.5]), Parameter('Q', value=3.0e6)])
        assert all(r.successful for r in res), [r.reason for r in res]
        assert node.ctrl.config.tau_max == (10.0,)           # not yet: applied at the next step
        bad = node.set_parameters([Parameter('d_if', value=0.08)])[0]
        assert not bad.successful and 'd_if' in bad.reason
        sent = []
        node._publish_command = lambda stamp, tau: sent.append(np.asarray(tau)) or np.asarray(tau)   # noqa: SLF001
        node._step(10_000_000, q[3:], qd[3:], (0, q[:3], qd[:3]))                                    # noqa: SLF001
        assert node.ctrl.config.tau_max == (1.5,) and node.ctrl.config.Q == 3.0e6
        assert node.ctrl.config.d_if == NmpcConfig().d_if
        assert node.counters['parameter_changes'] == 1
        assert np.all(np.abs(sent[0]) <= 1.5 + 1e-9) and np.max(np.abs(sent[0])) > 1.0
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


@pytest.mark.parametrize('exe, param', [('virtual_leader_node', 'preview_n'), ('ffsm_nmpc_node', 'predictor'),
                                        ('ffsm_sim_node', 'tau_max'), ('obstacle_node', 'obstacles_yaml')])
def test_node_help_prints_the_parameters_and_does_not_start_the_node(exe, param):
    env = dict(os.environ, ROS_DOMAIN_ID='232', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    r = subprocess.run([str(BIN / exe), '--help'], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f'usage: {exe} [--ros-args')
    row = [ln for ln in r.stdout.splitlines() if ln.split()[:1] == [param]]
    assert row, r.stdout
    assert '[INFO]' not in r.stdout + r.stderr          # no node was started


@pytest.mark.ros
def test_a_live_change_is_recorded_in_the_bag_and_evaluated(ros_domain, tmp_path):
    """Controller + recorder: ``./ffsm param set`` -> /parameter_events in the bag -> ``parameter_changes``."""
    from rosnode import stop_node

    from ffsm_eval.evaluation import load_run
    node = _start('allow_foreign_publishers:=true')
    rec = subprocess.Popen([str(BIN / 'ffsm_recorder'), '--out', str(tmp_path / 'bag')], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, start_new_session=True, env=dict(os.environ))
    try:
        assert _param('get', 'ffsm_nmpc', 'xi').returncode == 0        # node up
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:                             # recorder subscribed to it
            info = subprocess.run([sys.executable, '-m', 'ffsm_graph.cli', 'topic', 'info', '/parameter_events'],
                                  capture_output=True, text=True, timeout=60, cwd=ROOT).stdout
            if 'Subscription count: 0' not in info and 'Subscription count' in info:
                break
            time.sleep(0.5)
        assert _param('set', 'ffsm_nmpc', 'xi', '0.8').returncode == 0
        time.sleep(1.0)
    finally:
        rec_out = stop_node(rec)
        stop_node(node)
    changes = load_run(tmp_path / 'bag').parameter_changes
    assert [(c['node'], c['name'], c['value']) for c in changes] == [('/ffsm_nmpc', 'xi', 0.8)], rec_out
