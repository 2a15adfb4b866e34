"""Graph launcher: parameters reach the nodes, deaths are reported, nothing is left behind.

The graph's processes are small rclpy nodes written here (the real nodes are tested elsewhere).
Processes are counted through their environment (``FFSM_LAUNCH_ID`` / ``ROS_DOMAIN_ID``), which
finds them wherever they were re-parented.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from ffsm_graph import domains, procs
from ffsm_graph.launcher import (DiscoveryTimeout, GraphSpec, Launcher, NodeDied, NodeSpec, RestartPolicy,
                                 graph_from_dict)
from ffsm_model.errors import ConfigError

pytestmark = pytest.mark.ros

# A talker that reports its parameters, can exit on its own, spawn a grandchild, or ignore SIGINT.
TALKER = textwrap.dedent('''
    import os, signal, subprocess, sys, time
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from std_msgs.msg import String

    rclpy.init(args=sys.argv)
    node = Node('talker')
    p = {k: node.declare_parameter(k, v).value for k, v in
         [('rate', 10.0), ('greeting', 'hello'), ('exit_after', 0.0), ('exit_code', 0),
          ('grandchild', False), ('ignore_sigint', False), ('gains', [0.0])]}
    pub = node.create_publisher(String, 'chatter', 10)
    n = [0]
    def tick():
        n[0] += 1
        pub.publish(String(data=f"{p['greeting']} {n[0]}"))
    node.create_timer(1.0 / p['rate'], tick)
    if p['exit_after'] > 0:
        def bye():
            print(f"exiting with {p['exit_code']}", flush=True)
            os._exit(p['exit_code'])
        node.create_timer(p['exit_after'], bye)
    if p['grandchild']:
        subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(300)'])
    if p['ignore_sigint']:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)   # only SIGKILL stops it
    print(f"params rate={p['rate']} greeting={p['greeting']} gains={list(p['gains'])} name={node.get_name()}",
          flush=True)
    print('to stderr', file=sys.stderr, flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
''')


@pytest.fixture
def talker(tmp_path) -> tuple[str, ...]:
    path = tmp_path / 'talker.py'
    path.write_text(TALKER)
    return (sys.executable, str(path))


def _count_domain_processes(domain: int) -> list[procs.ProcInfo]:
    return [p for p in procs.list_processes()
            if not p.zombie and p.pid != os.getpid() and procs._environ(p.pid).get('ROS_DOMAIN_ID') == str(domain)
            and 'FFSM_NODE_NAME' in procs._environ(p.pid)]


# ------------------------------------------------------------------------------------------- spec

def test_spec_validation_names_the_parameter():
    with pytest.raises(ConfigError, match='nodes'):
        GraphSpec((NodeSpec('a', module='x'), NodeSpec('a', module='y')))
    with pytest.raises(ConfigError, match='b.executable'):
        NodeSpec('b')
    with pytest.raises(ConfigError, match='b.executable'):
        NodeSpec('b', module='x', executable='y')
    with pytest.raises(ConfigError, match='restart.mode'):
        RestartPolicy('always')
    with pytest.raises(ConfigError, match='node.name'):
        NodeSpec('bad-name', module='x')
    for bad in (-1, 20, 2.5, True):
        with pytest.raises(ConfigError, match='c.nice'):
            NodeSpec('c', module='x', nice=bad)


def _niceness(tid: int) -> int:
    return int(Path(f'/proc/{tid}/stat').read_text().rsplit(')', 1)[1].split()[16])


def test_nice_reaches_every_thread_of_the_process(ros_domain, talker):
    """``NodeSpec.nice`` is applied before exec: the node's main thread and the threads its
    middleware starts later run at it; a node without it keeps the launcher's niceness."""
    base = os.nice(0)
    spec = GraphSpec((NodeSpec('bg', command=talker, nice=7), NodeSpec('fg', command=talker)))
    with Launcher(spec, domain=ros_domain, echo=False) as graph:
        bg, fg = graph.pid('bg'), graph.pid('fg')
        tids = sorted(int(t.name) for t in Path(f'/proc/{bg}/task').iterdir())
        assert len(tids) > 1                                   # DDS threads exist
        assert {_niceness(t) for t in tids} == {min(base + 7, 19)}
        assert _niceness(fg) == base


def test_run_graph_puts_only_the_off_path_nodes_in_the_background(tmp_path):
    from ffsm_graph.cmd_run import build_graph
    from ffsm_graph.scenario import load_scenario, resolve_scenario
    scn = load_scenario(resolve_scenario('paper'))
    assert scn.run['background_nice'] == 10
    graph, recorder = build_graph(scn, tmp_path / 'bag')
    nice = {n.name: n.nice for n in graph.nodes} | {recorder.name: recorder.nice}
    assert nice == {'ffsm_sim': 0, 'ffsm_nmpc': 0, 'virtual_leader': 10, 'obstacle_node': 10, 'ffsm_recorder': 10}
    graph, recorder = build_graph(scn.with_overrides(background_nice=0), tmp_path / 'bag')
    assert {n.nice for n in graph.nodes} | {recorder.nice} == {0}


def test_graph_from_dict():
    spec = graph_from_dict({'name': 'g', 'nodes': [
        {'name': 'sim', 'executable': 'ffsm_sim_node', 'parameters': {'a': 1},
         'restart': {'mode': 'on-failure', 'max_restarts': 2, 'delay_s': 0.5}},
        {'name': 'rec', 'command': ['rec', '--x'], 'ros': False, 'restart': 'never'}]})
    assert [n.name for n in spec.nodes] == ['sim', 'rec']
    assert spec.nodes[0].restart == RestartPolicy('on-failure', 2, 0.5)
    assert spec.nodes[1].command == ('rec', '--x') and not spec.nodes[1].ros
    with pytest.raises(ConfigError, match='unknown_key'):
        graph_from_dict({'nodes': [{'name': 'x', 'module': 'm', 'unknown_key': 1}]})


# ------------------------------------------------------------------------------------------ graph

def test_parameters_remaps_and_prefixed_output(ros_domain, talker, capfd):
    spec = GraphSpec((NodeSpec('tk', command=talker, remaps={'chatter': '/renamed'},
                               parameters={'rate': 7.5, 'greeting': 'hi', 'gains': [1.5, 2.5]},
                               ros_args=('-p', 'greeting:=override')),))
    with Launcher(spec, domain=ros_domain) as graph:
        assert 'tk' in graph.node_names()
        deadline = time.monotonic() + 10
        while not any(line.startswith('params') for line in graph.output('tk')) and time.monotonic() < deadline:
            time.sleep(0.05)
        topics = dict(graph._observer.get_topic_names_and_types())
        assert graph.run(0.2) == 0
    params = next(line for line in graph.output('tk') if line.startswith('params'))
    # -p after --params-file wins, like ros2 run
    assert params == 'params rate=7.5 greeting=override gains=[1.5, 2.5] name=tk'
    assert topics.get('/renamed') == ['std_msgs/msg/String'] and '/chatter' not in topics
    out, err = capfd.readouterr()
    assert '[tk] params rate=7.5' in out
    assert '[tk] to stderr' in err


def test_node_death_is_reported_with_name_and_exit_code(ros_domain, talker):
    spec = GraphSpec((NodeSpec('steady', command=talker),
                      NodeSpec('flaky', command=talker, parameters={'exit_after': 1.0, 'exit_code': 3})))
    with Launcher(spec, domain=ros_domain) as graph:
        code = graph.run(30.0)
        with pytest.raises(NodeDied, match='flaky exited with code 3'):
            graph.check()
    assert code == 1
    assert graph.failure.node == 'flaky' and graph.failure.code == 3
    assert not graph.processes()


def test_restart_on_failure_then_give_up(ros_domain, talker):
    spec = GraphSpec((NodeSpec('flaky', command=talker, parameters={'exit_after': 0.5, 'exit_code': 4},
                               restart=RestartPolicy('on-failure', max_restarts=2, delay_s=0.1)),))
    with Launcher(spec, domain=ros_domain, echo=False) as graph:
        code = graph.run(60.0)
    kinds = [(e.node, e.kind, e.code) for e in graph.events if e.kind != 'started']
    assert kinds == [('flaky', 'restarting', 4), ('flaky', 'restarted', None),
                     ('flaky', 'restarting', 4), ('flaky', 'restarted', None), ('flaky', 'died', 4)]
    assert code == 1
    assert sum(line == 'exiting with 4' for line in graph.output('flaky')) == 3


def test_killed_node_is_restarted_and_rediscovered(ros_domain, talker):
    spec = GraphSpec((NodeSpec('tk', command=talker, restart=RestartPolicy('on-failure', 1, 0.0)),))
    with Launcher(spec, domain=ros_domain, echo=False) as graph:
        first = graph.pid('tk')
        graph.send_signal('tk', signal.SIGKILL)
        deadline = time.monotonic() + 15
        while (graph.pid('tk') in (None, first)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert graph.pid('tk') not in (None, first)
        graph.wait_for_nodes(['tk'])
        assert graph.run(0.1) == 0
    assert [(e.kind, e.code) for e in graph.events if e.kind == 'restarting'] == [('restarting', -9)]
    assert 'killed by SIGKILL' in next(e.text for e in graph.events if e.kind == 'restarting')


def test_non_required_node_death_keeps_the_graph(ros_domain, talker):
    spec = GraphSpec((NodeSpec('main', command=talker),
                      NodeSpec('helper', command=talker, required=False,
                               parameters={'exit_after': 0.3, 'exit_code': 9})))
    with Launcher(spec, domain=ros_domain, echo=False) as graph:
        deadline = time.monotonic() + 15
        while not any(e.kind == 'died' for e in graph.events) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert graph.run(0.2) == 0
    assert [(e.node, e.code) for e in graph.events if e.kind == 'died'] == [('helper', 9)]


SILENT = (sys.executable, '-c', 'import time; time.sleep(120)')     # never becomes a ROS node


def test_discovery_timeout_names_the_missing_node(ros_domain, talker):
    with Launcher(GraphSpec((NodeSpec('tk', command=talker),)), domain=ros_domain, echo=False) as graph:
        with pytest.raises(DiscoveryTimeout) as info:
            graph.add(NodeSpec('silent', command=SILENT), timeout=3.0)
        assert info.value.missing == ['silent']
        assert str(info.value).endswith('within 3 s: silent')
        assert 'tk' in graph.node_names()
    assert graph.processes() == []


def test_discovery_timeout_at_start_stops_everything(ros_domain):
    launcher = Launcher(GraphSpec((NodeSpec('silent', command=SILENT),)), domain=ros_domain,
                        discovery_timeout=2.0, echo=False)
    with pytest.raises(DiscoveryTimeout, match='silent'):
        launcher.start()
    assert launcher.processes() == []


def test_node_dying_at_start_fails_fast(ros_domain, talker):
    spec = GraphSpec((NodeSpec('tk', command=talker),
                      NodeSpec('broken', command=(sys.executable, '-c', 'import sys; sys.exit(5)'))))
    launcher = Launcher(spec, domain=ros_domain, discovery_timeout=60.0, echo=False)
    t0 = time.monotonic()
    with pytest.raises(NodeDied, match='broken exited with code 5'):
        launcher.start()
    assert time.monotonic() - t0 < 30.0       # not the discovery timeout (60 s)
    assert launcher.processes() == []


def test_missing_executable_is_named(ros_domain):
    launcher = Launcher(GraphSpec((NodeSpec('x', executable='no_such_ffsm_exe'),)), domain=ros_domain, echo=False)
    with pytest.raises(Exception, match='no_such_ffsm_exe'):
        launcher.start()


def test_free_domain_is_chosen_and_released(talker):
    spec = GraphSpec((NodeSpec('tk', command=talker),))
    with Launcher(spec, echo=False) as graph:
        domain = graph.domain_id
        assert domain is not None and graph.env['ROS_DOMAIN_ID'] == str(domain)
        assert graph.env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
        assert domains.try_lock(domain) is None            # held for the run
    lease = domains.try_lock(domain)                       # free again afterwards
    assert lease is not None
    lease.release()


# ------------------------------------------------------------------------------ signals (CLI form)

def _start_cli(tmp_path: Path, talker, domain: int, extra_nodes=()) -> subprocess.Popen:
    spec = {'name': 'sigtest', 'nodes': [
        {'name': 'a', 'command': list(talker), 'parameters': {'grandchild': True}},
        {'name': 'b', 'command': list(talker)},
        *extra_nodes]}
    path = tmp_path / 'graph.yaml'
    path.write_text(yaml.safe_dump(spec))
    proc = subprocess.Popen([sys.executable, '-m', 'ffsm_graph.launcher', str(path), '--domain', str(domain),
                             '--grace-int', '1.5', '--grace-term', '0.5'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    names = [n['name'] for n in spec['nodes']]
    deadline = time.monotonic() + 30
    # ready: the graph is discovered and every node printed its parameters (signal setup done)
    wanted = ['discovered'] + [f'[{n}] params' for n in names]
    for line in proc.stdout:
        lines.append(line)
        if all(any(w in x for x in lines) for w in wanted) or time.monotonic() > deadline:
            break
    assert all(any(w in x for x in lines) for w in wanted), ''.join(lines)
    return proc


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_to_launcher_leaves_zero_processes(ros_domain, talker, tmp_path, sig):
    stubborn = {'name': 'stubborn', 'command': list(talker), 'parameters': {'ignore_sigint': True}}
    proc = _start_cli(tmp_path, talker, ros_domain, [stubborn])
    deadline = time.monotonic() + 20      # node 'a' starts its child after it joined the graph
    while len(before := _count_domain_processes(ros_domain)) < 4 and time.monotonic() < deadline:
        time.sleep(0.05)
    # a, its grandchild, b, stubborn (the launcher itself has no FFSM_NODE_NAME)
    assert len(before) == 4, before
    proc.send_signal(sig)
    rest, _ = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig
    assert 'stubborn still running: sent SIGTERM' in rest and 'stubborn still running: sent SIGKILL' in rest
    assert _count_domain_processes(ros_domain) == []


def test_sigkill_of_launcher_takes_nodes_down(ros_domain, talker, tmp_path):
    proc = _start_cli(tmp_path, talker, ros_domain)
    nodes = [p for p in _count_domain_processes(ros_domain) if p.ppid == proc.pid]
    assert len(nodes) == 2
    proc.kill()
    proc.wait(timeout=10)
    deadline = time.monotonic() + 15
    while any(procs.alive(p.pid) for p in nodes) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(procs.alive(p.pid) for p in nodes)    # parent-death signal
    # the node's own child is outside the launcher's reach once the launcher is SIGKILLed: clean up
    for p in _count_domain_processes(ros_domain):
        os.kill(p.pid, signal.SIGKILL)
