"""Graph launcher: every node its own OS process, one ROS domain per run, nothing left behind.

    spec = GraphSpec(nodes=(
        NodeSpec('ffsm_sim', executable='ffsm_sim_node', parameters={'use_sim_time': True}),
        NodeSpec('ffsm_nmpc', executable='ffsm_nmpc_node', restart=RestartPolicy('on-failure', 3, 1.0)),
    ))
    with Launcher(spec) as graph:        # domain leased, nodes started, all discovered (or an error)
        code = graph.run(duration=30.0)  # 0, or non-zero when a node died (named, with exit code)
    # every process of the graph is stopped here (SIGINT -> SIGTERM -> SIGKILL)

What it does (docs/launcher.md has the user's view):

- **Domain**: ``domain=None`` leases a free ROS_DOMAIN_ID (``ffsm_graph.domains``: machine-wide lock
  files) and checks that no ROS node is on it yet; an explicit ``domain`` (``--domain``, or the
  ``ros_domain`` test fixture, which already holds the lease) is used as given.
- **Discovery range**: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless ``discovery_range`` says
  ``SUBNET`` (cross-host runs; ``static_peers`` sets ROS_STATIC_PEERS).
- **Start**: each node runs ``<command> [args] --ros-args -r __node:=<name> --params-file <yaml>
  [-r from:=to ...] [ros_args ...]`` in its own session / process group (so Ctrl-C in the terminal
  reaches only the launcher, which then stops the groups), with a parent-death signal so that even a
  launcher killed with SIGKILL takes its nodes down. Every process carries ``FFSM_LAUNCH_ID`` in its
  environment, which is how ``procs.processes_with_env`` counts the graph's processes.
- **Publishers**: the project's nodes and the recorder get ``input_publishers``: for each standard
  topic, the node of this graph that publishes it (by its name in the spec, remaps applied), so a
  graph with other node names checks the right publishers (``Launcher.parameters``).
- **Discovery wait**: a hidden observer node (own rclpy context, in this process) waits until every
  ROS node of the spec is on the graph; a timeout raises ``DiscoveryTimeout`` naming the missing
  nodes; a node dying meanwhile raises ``NodeDied`` at once.
- **Output**: each line of a node's stdout/stderr is re-emitted prefixed with ``[<name>]`` (and kept,
  ``graph.output(name)``; written to ``log_dir/<name>.log`` if given).
- **Deaths**: an unexpected exit is reported (name, exit code or signal). ``RestartPolicy('on-failure')``
  restarts a node that failed (non-zero or by signal), up to ``max_restarts`` times after ``delay_s``;
  otherwise a ``required`` node's death ends ``run()`` with exit 1 (a required node that exits 0
  ends the run normally: it finished). A non-required node's death is only reported.
- **Stop** (end of the ``with`` block, Ctrl-C, SIGTERM in ``run(handle_signals=True)``): SIGINT to
  every group, then SIGTERM after ``grace_int``, then SIGKILL after ``grace_term``; a second signal
  during the stop skips to SIGKILL.

Extra processes (the recorder, a fault injector, ...) are one more ``NodeSpec`` (``ros=False`` for a
process that is not a ROS node: no ``--ros-args``, not waited for), either in the spec or added to
a running graph with ``graph.add(spec)``.
"""
from __future__ import annotations

import argparse
import collections
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Mapping, TextIO

from ffsm_graph import domains, procs, share
from ffsm_model.errors import ConfigError

__all__ = ['RestartPolicy', 'NodeSpec', 'GraphSpec', 'graph_from_dict', 'Launcher', 'LaunchEvent',
           'LaunchError', 'DiscoveryTimeout', 'NodeDied', 'DomainBusy', 'LAUNCH_KEY', 'main']

LAUNCH_KEY = 'FFSM_LAUNCH_ID'
DISCOVERY_RANGES = ('LOCALHOST', 'SUBNET', 'SYSTEM_DEFAULT', 'OFF')
RESTART_MODES = ('never', 'on-failure')
#: console scripts that take the ``input_publishers`` parameter (publisher check, recorder's ledger)
ADMITTING = frozenset({'ffsm_sim_node', 'ffsm_nmpc_node', 'virtual_leader_node', 'obstacle_node', 'ffsm_recorder'})


# ---------------------------------------------------------------------------------------------- spec

@dataclass(frozen=True)
class RestartPolicy:
    """What to do when a node exits on its own.

    mode : 'never' | 'on-failure' (restart after a non-zero exit or a death by signal).
    max_restarts : restarts allowed over the run; one more failure ends the run.
    delay_s : [s] wait before each restart.
    """
    mode: str = 'never'
    max_restarts: int = 3
    delay_s: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in RESTART_MODES:
            raise ConfigError('restart.mode', f'must be one of {", ".join(RESTART_MODES)}', self.mode)
        if int(self.max_restarts) < 0:
            raise ConfigError('restart.max_restarts', 'must be >= 0', self.max_restarts)
        if not float(self.delay_s) >= 0.0:
            raise ConfigError('restart.delay_s', 'must be >= 0 [s]', self.delay_s)


@dataclass(frozen=True)
class NodeSpec:
    """One process of the graph.

    name : node name (``-r __node:=<name>``), also the log prefix. Unique in the graph.
    executable | module | command : exactly one. A console script (looked up next to the running
        Python, then on PATH), a module run as ``python -m``, or an explicit argv prefix.
    parameters : ROS parameters, written to a generated ``--params-file``.
    remaps : ``{from: to}`` passed as ``-r from:=to``.
    ros_args : more ``--ros-args`` arguments as given (e.g. ``('-p', 'rate:=5.0')``).
    args : arguments placed before ``--ros-args``.
    env : extra environment variables for this process.
    restart : RestartPolicy.
    required : if its death (after restarts) ends the run; False: reported only.
    ros : a ROS node (gets --ros-args, waited for in discovery). False for a plain process.
    nice : niceness added to the process before it starts (0..19; every thread it makes inherits
        it). Raising it needs no privilege: processes off the control path yield the CPU to the
        simulator and the controller (``run.background_nice``).
    """
    name: str
    executable: str | None = None
    module: str | None = None
    command: tuple[str, ...] = ()
    parameters: Mapping[str, Any] = field(default_factory=dict)
    remaps: Mapping[str, str] = field(default_factory=dict)
    ros_args: tuple[str, ...] = ()
    args: tuple[str, ...] = ()
    env: Mapping[str, str] = field(default_factory=dict)
    restart: RestartPolicy = RestartPolicy()
    required: bool = True
    ros: bool = True
    nice: int = 0

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c == '_' for c in self.name) or self.name[0].isdigit():
            raise ConfigError('node.name', 'must be a valid ROS node name (letters, digits, _)', self.name)
        given = [x for x in (self.executable, self.module, tuple(self.command) or None) if x]
        if len(given) != 1:
            raise ConfigError(f'{self.name}.executable', 'give exactly one of executable, module, command',
                              (self.executable, self.module, self.command))
        if isinstance(self.nice, bool) or not isinstance(self.nice, int) or not 0 <= self.nice <= 19:
            raise ConfigError(f'{self.name}.nice', 'must be an integer 0..19', self.nice)
        object.__setattr__(self, 'command', tuple(self.command))
        object.__setattr__(self, 'ros_args', tuple(self.ros_args))
        object.__setattr__(self, 'args', tuple(self.args))


@dataclass(frozen=True)
class GraphSpec:
    nodes: tuple[NodeSpec, ...]
    name: str = 'graph'

    def __post_init__(self) -> None:
        object.__setattr__(self, 'nodes', tuple(self.nodes))
        seen = set()
        for n in self.nodes:
            if n.name in seen:
                raise ConfigError('nodes', 'node names must be unique', n.name)
            seen.add(n.name)

    def with_node(self, node: NodeSpec) -> GraphSpec:
        return replace(self, nodes=self.nodes + (node,))


def graph_from_dict(d: Mapping[str, Any]) -> GraphSpec:
    """``{name?, nodes: [{name, executable|module|command, parameters, remaps, ros_args, args, env,
    restart: {mode, max_restarts, delay_s}, required, ros}]}`` -> GraphSpec (validated)."""
    if not isinstance(d, Mapping) or not isinstance(d.get('nodes'), list):
        raise ConfigError('nodes', 'a graph needs a list of nodes', d)
    nodes = []
    for item in d['nodes']:
        item = dict(item)
        restart = item.pop('restart', None)
        if isinstance(restart, str):
            restart = {'mode': restart}
        if restart is not None:
            item['restart'] = RestartPolicy(**restart)
        for key in ('command', 'ros_args', 'args'):
            if key in item:
                item[key] = tuple(str(x) for x in item[key])
        try:
            nodes.append(NodeSpec(**item))
        except TypeError as exc:
            raise ConfigError(f'{item.get("name", "?")}', str(exc), item) from None
    return GraphSpec(tuple(nodes), str(d.get('name', 'graph')))


# --------------------------------------------------------------------------------------- errors etc

class LaunchError(RuntimeError):
    """The graph could not be started."""


class DomainBusy(LaunchError):
    pass


class DiscoveryTimeout(LaunchError):
    def __init__(self, missing: list[str], domain_id: int, timeout: float):
        self.missing = missing
        super().__init__(f'node(s) not discovered on ROS_DOMAIN_ID {domain_id} within {timeout:g} s: '
                         + ', '.join(missing))


class NodeDied(LaunchError):
    def __init__(self, name: str, code: int):
        self.name, self.code = name, code
        super().__init__(f'node {name} {describe_exit(code)}')


def describe_exit(code: int | None) -> str:
    if code is None:
        return 'is running'
    if code < 0:
        try:
            return f'was killed by {signal.Signals(-code).name} (exit code {code})'
        except ValueError:
            return f'was killed by signal {-code} (exit code {code})'
    return f'exited with code {code}'


@dataclass(frozen=True)
class LaunchEvent:
    t: float            # [s] since the launcher started
    node: str
    kind: str           # started | died | finished | restarting | restarted | gave_up | escalated | stopped
    code: int | None = None
    text: str = ''


class _Proc:
    def __init__(self, spec: NodeSpec):
        self.spec = spec
        self.popen: subprocess.Popen | None = None
        self.restarts = 0
        self.restart_at: float | None = None
        self.done = False        # exited and handled (no restart pending)
        self.readers: list[threading.Thread] = []


# ------------------------------------------------------------------------------------------ launcher

class Launcher:
    """Start, watch and stop a graph (see the module docstring). Use as a context manager."""

    def __init__(self, spec: GraphSpec, *, domain: int | None = None, discovery_range: str = 'LOCALHOST',
                 static_peers: Iterable[str] = (), discovery_timeout: float = 20.0,
                 grace_int: float = 5.0, grace_term: float = 2.0, echo: bool = True,
                 log_dir: str | os.PathLike | None = None, env: Mapping[str, str] | None = None,
                 wait_for_discovery: bool = True, domain_range: tuple[int, int] | None = None):
        if discovery_range not in DISCOVERY_RANGES:
            raise ConfigError('discovery_range', f'must be one of {", ".join(DISCOVERY_RANGES)}', discovery_range)
        if domain is not None and not 0 <= int(domain) <= domains.MAX_DOMAIN_ID:
            raise ConfigError('domain', f'must be in 0..{domains.MAX_DOMAIN_ID}', domain)
        self.spec = spec
        self.domain_id: int | None = None if domain is None else int(domain)
        self.discovery_range = discovery_range
        self.static_peers = tuple(static_peers)
        self.discovery_timeout = float(discovery_timeout)
        self.grace_int, self.grace_term = float(grace_int), float(grace_term)
        self.echo = echo
        self.log_dir = None if log_dir is None else Path(log_dir)
        self._base_env = dict(os.environ if env is None else env)
        self._wait = wait_for_discovery
        self._domain_range = domain_range
        self.launch_id = uuid.uuid4().hex
        self.events: list[LaunchEvent] = []
        self.failure: LaunchEvent | None = None
        self._procs: dict[str, _Proc] = {}
        self._lock = threading.RLock()
        self._out_lock = threading.Lock()
        self._lines: dict[str, collections.deque] = {}
        self._lease: domains.DomainLease | None = None
        self._tmp: Path | None = None
        self._ctx = None
        self._observer = None
        self._monitor: threading.Thread | None = None
        self._stop_monitor = threading.Event()
        self._ended = threading.Event()
        self._stopping = False
        self._hurry = False
        self._signal: int | None = None
        self._t0 = time.monotonic()
        self.started = False

    # -- public -------------------------------------------------------------------------------------

    @property
    def env(self) -> dict[str, str]:
        """The environment every node gets (before its own ``env``): use it for tools run against
        this graph, e.g. ``subprocess.run(['./ffsm', 'topic', 'list'], env=graph.env)``."""
        env = dict(self._base_env)
        env.pop('ROS_LOCALHOST_ONLY', None)
        env['ROS_DOMAIN_ID'] = str(self.domain_id)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = self.discovery_range
        if self.static_peers:
            env['ROS_STATIC_PEERS'] = ';'.join(self.static_peers)
        env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
        env.update(domains.dds_env(env))
        env['PYTHONUNBUFFERED'] = '1'
        env[LAUNCH_KEY] = self.launch_id
        return env

    def __enter__(self) -> Launcher:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        """Lease the domain, start every node, wait for discovery. On any error, stops what started."""
        try:
            self._start()
        except BaseException:
            self.stop()
            raise

    def add(self, node: NodeSpec, wait: bool = True, timeout: float | None = None) -> None:
        """Add one more process (e.g. the recorder) to the spec, and start it if the graph runs
        (then, with ``wait``, wait up to ``timeout`` [s] for it to be discovered)."""
        with self._lock:
            if node.name in self._procs or any(n.name == node.name for n in self.spec.nodes):
                raise ConfigError('nodes', 'node names must be unique', node.name)
            self.spec = self.spec.with_node(node)
            if not self.started:
                return
            self._procs[node.name] = p = _Proc(node)
            self._spawn(p)
        if wait and node.ros:
            self.wait_for_nodes([node.name], timeout)

    def run(self, duration: float | None = None, handle_signals: bool = False) -> int:
        """Block until ``duration`` [s] passed (None: forever), a required node ended, or (with
        ``handle_signals``) SIGINT/SIGTERM arrived. Returns the run's exit code: 0, 1 when a node
        died, 128 + signal number on a signal."""
        old = {}
        if handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, self._on_signal)
        try:
            end = None if duration is None else time.monotonic() + float(duration)
            while self._signal is None:
                if self._ended.wait(0.05):
                    break
                if end is not None and time.monotonic() >= end:
                    break
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
        if self._signal is not None:
            self._say(f'received {signal.Signals(self._signal).name}: stopping the graph')
            return 128 + self._signal
        if self.failure is not None:
            return 0 if self.failure.kind == 'finished' else 1
        return 0

    def check(self) -> None:
        """Raise NodeDied if a required node died (after its restarts)."""
        f = self.failure
        if f is not None and f.kind != 'finished':
            raise NodeDied(f.node, f.code if f.code is not None else 1)

    def pid(self, name: str) -> int | None:
        p = self._procs[name].popen
        return None if p is None or p.poll() is not None else p.pid

    def send_signal(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Signal one node's process group (fault injection)."""
        with self._lock:
            p = self._procs[name].popen
            if p is not None and p.poll() is None:
                procs.kill_group(p.pid, sig)

    def output(self, name: str) -> list[str]:
        """The lines the node printed so far (stdout and stderr, without the prefix; last 5000)."""
        return list(self._lines.get(name, ()))

    def processes(self) -> list[procs.ProcInfo]:
        """Every living process of this graph (wherever re-parented)."""
        return procs.processes_with_env(LAUNCH_KEY, self.launch_id)

    def wait_for_nodes(self, names: Iterable[str], timeout: float | None = None) -> None:
        names = list(names)
        timeout = self.discovery_timeout if timeout is None else float(timeout)
        deadline = time.monotonic() + timeout
        missing = names
        while True:
            for n in list(names):
                f = self.failure
                if f is not None and f.node == n and f.kind != 'finished':
                    raise NodeDied(n, f.code if f.code is not None else 1)
                p = self._procs[n]
                if p.done and p.popen is not None and p.popen.returncode is not None:
                    if not p.spec.required:      # reported by the monitor; nothing to wait for
                        names.remove(n)
                        continue
                    raise NodeDied(n, p.popen.returncode)
            seen = self.node_names()
            missing = [n for n in names if n not in seen]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise DiscoveryTimeout(missing, self.domain_id, timeout)
            time.sleep(0.05)

    def node_names(self) -> set[str]:
        """Names of the ROS nodes currently on the graph (seen by the launcher's observer)."""
        return {n for n, _ns in self._observer.get_node_names_and_namespaces()}

    def stop(self) -> None:
        """Stop every process of the graph (idempotent)."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
        old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, self._on_signal_while_stopping)
        try:
            self._stop_all()
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
            # the monitor thread started the restarted nodes: it must outlive them (parent-death signal)
            self._stop_monitor.set()
            if self._monitor is not None and self._monitor is not threading.current_thread():
                self._monitor.join(timeout=5.0)
            self._teardown()

    # -- internals ----------------------------------------------------------------------------------

    def _say(self, text: str) -> None:
        if self.echo:
            with self._out_lock:
                print(f'[launcher] {text}', file=sys.stderr, flush=True)

    def _event(self, node: str, kind: str, code: int | None = None, text: str = '') -> LaunchEvent:
        ev = LaunchEvent(time.monotonic() - self._t0, node, kind, code, text)
        self.events.append(ev)
        if text:
            self._say(text)
        return ev

    def _on_signal(self, signum, _frame) -> None:
        self._signal = signum

    def _on_signal_while_stopping(self, signum, _frame) -> None:
        self._hurry = True

    def _start(self) -> None:
        import rclpy
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        self._t0 = time.monotonic()
        self._tmp = Path(tempfile.mkdtemp(prefix='ffsm-launch-'))
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        # rcl reads the discovery range from the environment when the context is created.
        dds = self.env
        saved = {k: os.environ.get(k) for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS',
                                                 'ROS_LOCALHOST_ONLY', 'RMW_IMPLEMENTATION',
                                                 'FASTRTPS_DEFAULT_PROFILES_FILE')}

        def observe(domain_id: int) -> None:
            for k in saved:
                os.environ.pop(k, None)
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = self.discovery_range
            os.environ['RMW_IMPLEMENTATION'] = dds['RMW_IMPLEMENTATION']
            if dds.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
                os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = dds['FASTRTPS_DEFAULT_PROFILES_FILE']
            if self.static_peers:
                os.environ['ROS_STATIC_PEERS'] = ';'.join(self.static_peers)
            try:
                self._ctx = rclpy.Context()
                rclpy.init(context=self._ctx, domain_id=domain_id,
                           signal_handler_options=SignalHandlerOptions.NO)
                self._observer = Node(f'_ffsm_launcher_{self.launch_id[:8]}', context=self._ctx,
                                      enable_rosout=False, start_parameter_services=False)
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v

        if self.domain_id is None:
            def is_free(domain_id: int) -> bool:
                observe(domain_id)
                time.sleep(0.6)          # existing participants answer the observer's announcement
                others = [n for n, _ in self._observer.get_node_names_and_namespaces()
                          if n != self._observer.get_name()]
                if others:
                    self._shutdown_observer()
                    self._say(f'ROS_DOMAIN_ID {domain_id} is in use by {", ".join(sorted(others)[:5])}; '
                              'trying another')
                    return False
                return True
            try:
                self._lease = domains.acquire_domain(self._domain_range, is_free=is_free)
            except domains.NoFreeDomain as exc:
                raise DomainBusy(str(exc)) from None
            self.domain_id = self._lease.id
        else:
            observe(self.domain_id)
        self._say(f'graph "{self.spec.name}": {len(self.spec.nodes)} process(es) on ROS_DOMAIN_ID '
                  f'{self.domain_id}, discovery {self.discovery_range}')
        with self._lock:
            for node in self.spec.nodes:
                self._procs[node.name] = p = _Proc(node)
                self._spawn(p)
            self.started = True
        self._monitor = threading.Thread(target=self._watch, name='ffsm-launcher-monitor', daemon=True)
        self._monitor.start()
        if self._wait:
            names = [n.name for n in self.spec.nodes if n.ros]
            t = time.monotonic()
            self.wait_for_nodes(names)
            self._say(f'all {len(names)} node(s) discovered in {time.monotonic() - t:.1f} s')

    def _argv(self, spec: NodeSpec) -> list[str]:
        if spec.executable:
            exe = Path(sys.executable).parent / spec.executable
            # an installed ffsm_graph (colcon) runs the installed nodes: lib/<package>/ first
            found = None if share.in_source_tree() else _ament_executable(spec.executable)
            found = found or (str(exe) if exe.exists() else shutil.which(spec.executable)
                              or _ament_executable(spec.executable))
            if found is None:
                raise LaunchError(f'node {spec.name}: executable {spec.executable!r} not found '
                                  f'(neither in {exe.parent}, on PATH, nor in lib/<package>/ of AMENT_PREFIX_PATH)')
            argv = [found]
        elif spec.module:
            argv = [sys.executable, '-m', spec.module]
        else:
            argv = list(spec.command)
        argv += list(spec.args)
        if spec.ros:
            argv += ['--ros-args', '-r', f'__node:={spec.name}']
            params = self.parameters(spec)
            if params:
                argv += ['--params-file', str(self._params_file(spec, params))]
            for src, dst in spec.remaps.items():
                argv += ['-r', f'{src}:={dst}']
            argv += list(spec.ros_args)
        return argv

    def parameters(self, spec: NodeSpec) -> dict[str, Any]:
        """The ROS parameters ``spec``'s process is started with: its own, and for the project's
        nodes and the recorder (``ADMITTING``) ``input_publishers`` derived from the graph: the node
        of this graph that publishes each of the standard topics (under its name in the spec, its
        remaps applied; ``admission.graph_publishers``), entries the spec gives itself win."""
        params = dict(spec.parameters)
        if spec.ros and spec.executable in ADMITTING:
            from ffsm_interfaces.admission import format_input_publishers, graph_publishers, parse_input_publishers
            entitled = graph_publishers((n.name, n.executable, n.remaps) for n in self.spec.nodes)
            entitled.update(parse_input_publishers(list(params.get('input_publishers', ())),
                                                   f'{spec.name}.input_publishers'))
            if entitled:
                params['input_publishers'] = format_input_publishers(entitled)
        return params

    def _params_file(self, spec: NodeSpec, params: Mapping[str, Any]) -> Path:
        import yaml
        path = self._tmp / f'{spec.name}.params.yaml'
        params = {k: _plain(v) for k, v in params.items()}
        path.write_text(f'# generated by ffsm_graph.launcher for node {spec.name}\n'
                        + yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=True))
        return path

    def _spawn(self, p: _Proc) -> None:
        spec = p.spec
        argv = self._argv(spec)
        env = self.env
        env.update({str(k): str(v) for k, v in spec.env.items()})
        env['FFSM_NODE_NAME'] = spec.name
        p.popen = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, start_new_session=True,
                                   preexec_fn=procs.preexec(stop_aware=spec.executable in procs.STOP_AWARE,
                                                            nice=spec.nice))
        p.done = False
        p.restart_at = None
        self._lines.setdefault(spec.name, collections.deque(maxlen=5000))
        log = None
        if self.log_dir is not None:
            log = open(self.log_dir / f'{spec.name}.log', 'a', encoding='utf-8')
        p.readers = [threading.Thread(target=self._pump, args=(spec.name, stream, err, log),
                                      daemon=True, name=f'ffsm-log-{spec.name}')
                     for stream, err in ((p.popen.stdout, False), (p.popen.stderr, True))]
        for t in p.readers:
            t.start()
        kind = 'restarted' if p.restarts else 'started'
        self._event(spec.name, kind, None, f'{spec.name} {kind} (pid {p.popen.pid})' if p.restarts else '')

    def _pump(self, name: str, stream, is_err: bool, log) -> None:
        lines = self._lines[name]
        for raw in iter(stream.readline, b''):
            line = raw.decode(errors='replace').rstrip('\n')
            lines.append(line)
            if log is not None:
                with self._out_lock:
                    log.write(line + '\n')
                    log.flush()
            if self.echo:
                with self._out_lock:
                    out = sys.stderr if is_err else sys.stdout
                    try:
                        out.write(f'[{name}] {line}\n')
                        out.flush()
                    except (ValueError, OSError):   # stream closed (e.g. pytest capture swapped)
                        pass
        stream.close()
        if log is not None and is_err:
            log.close()

    def _watch(self) -> None:
        while not self._stop_monitor.wait(0.05):
            with self._lock:
                if self._stopping:
                    continue
                now = time.monotonic()
                for p in list(self._procs.values()):
                    if p.done or p.popen is None:
                        continue
                    if p.restart_at is not None:
                        if now >= p.restart_at:
                            try:
                                self._spawn(p)
                            except Exception as exc:     # e.g. executable vanished
                                self._fail(p, 1, f'{p.spec.name}: restart failed: {exc}')
                        continue
                    code = p.popen.poll()
                    if code is not None:
                        self._handle_exit(p, code)

    def _handle_exit(self, p: _Proc, code: int) -> None:
        spec = p.spec
        pol = spec.restart
        if code != 0 and pol.mode == 'on-failure' and p.restarts < pol.max_restarts:
            p.restarts += 1
            p.restart_at = time.monotonic() + pol.delay_s
            self._event(spec.name, 'restarting', code,
                        f'node {spec.name} {describe_exit(code)}; restarting in {pol.delay_s:g} s '
                        f'(restart {p.restarts} of {pol.max_restarts})')
            return
        p.done = True
        if code != 0 and pol.mode == 'on-failure':
            text = f'node {spec.name} {describe_exit(code)}; no restarts left ({pol.max_restarts} used)'
        else:
            text = f'node {spec.name} {describe_exit(code)}'
        if not spec.required:
            self._event(spec.name, 'died' if code else 'finished', code, text + ' (not required: graph continues)')
            return
        if code == 0:
            ev = self._event(spec.name, 'finished', 0, text + '; ending the run')
            if self.failure is None:
                self.failure = ev
            self._ended.set()
        else:
            self._fail(p, code, text + '; ending the run')

    def _fail(self, p: _Proc, code: int, text: str) -> None:
        p.done = True
        ev = self._event(p.spec.name, 'died', code, text)
        if self.failure is None or self.failure.kind == 'finished':
            self.failure = ev
        self._ended.set()

    def _stop_all(self) -> None:
        with self._lock:
            running = [p for p in self._procs.values() if p.popen is not None]
        phases = ((signal.SIGINT, self.grace_int), (signal.SIGTERM, self.grace_term), (signal.SIGKILL, 5.0))
        for sig, grace in phases:
            if self._hurry and sig != signal.SIGKILL:
                continue
            alive = [p for p in running if self._group_alive(p)]
            if not alive:
                break
            for p in alive:
                procs.kill_group(p.popen.pid, sig)
                if sig != signal.SIGINT:
                    self._event(p.spec.name, 'escalated', None, f'{p.spec.name} still running: sent {sig.name}')
            deadline = time.monotonic() + grace
            while time.monotonic() < deadline and not (self._hurry and sig != signal.SIGKILL):
                if not any(self._group_alive(p) for p in alive):
                    break
                time.sleep(0.02)
        for p in running:
            try:
                p.popen.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                pass
            for t in p.readers:
                t.join(timeout=2.0)
        for info in self.processes():     # e.g. a grandchild that left its process group
            try:
                os.kill(info.pid, signal.SIGKILL)
            except OSError:
                pass
            self._event('launcher', 'escalated', None, f'killed stray process {info.pid}: {info.cmdline[:120]}')

    @staticmethod
    def _group_alive(p: _Proc) -> bool:
        if p.popen.poll() is None:
            return True
        return any(i.pgid == p.popen.pid and not i.zombie for i in procs.list_processes())

    def _shutdown_observer(self) -> None:
        if self._observer is not None:
            try:
                self._observer.destroy_node()
            except Exception:
                pass
            self._observer = None
        if self._ctx is not None:
            try:
                self._ctx.try_shutdown()
            except Exception:
                pass
            self._ctx = None

    def _teardown(self) -> None:
        self._shutdown_observer()
        if self._lease is not None:
            self._lease.release()
            self._lease = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


def _ament_executable(name: str) -> str | None:
    """``<prefix>/lib/<package>/<name>`` of a sourced colcon / ROS install (where ``ros2 run`` looks)."""
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            for cand in sorted(Path(prefix, 'lib').glob(f'*/{name}')):
                if cand.is_file() and os.access(cand, os.X_OK):
                    return str(cand)
    return None


def _plain(v: Any) -> Any:
    """numpy scalars/arrays and tuples -> plain YAML-able Python values."""
    if hasattr(v, 'tolist'):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    return v


# ----------------------------------------------------------------------------------------------- CLI

def main(argv: list[str] | None = None) -> int:
    """``python -m ffsm_graph.launcher GRAPH.yaml [--domain N] [--duration S] [--discovery-range R]``:
    run a graph spec file (the format of ``graph_from_dict``) until the duration, Ctrl-C or SIGTERM."""
    import yaml
    ap = argparse.ArgumentParser(prog='python -m ffsm_graph.launcher', description=main.__doc__)
    ap.add_argument('spec', help='graph YAML: {name, nodes: [{name, executable|module|command, ...}]}')
    ap.add_argument('--domain', type=int, default=None, help='ROS_DOMAIN_ID (default: a free one)')
    ap.add_argument('--duration', type=float, default=None, help='[s] stop after this long (default: run until Ctrl-C)')
    ap.add_argument('--discovery-range', default='LOCALHOST', choices=DISCOVERY_RANGES,
                    help='ROS_AUTOMATIC_DISCOVERY_RANGE of the graph; SUBNET to reach other hosts')
    ap.add_argument('--static-peers', default='', help='semicolon-separated ROS_STATIC_PEERS (cross-host)')
    ap.add_argument('--discovery-timeout', type=float, default=20.0)
    ap.add_argument('--log-dir', default=None)
    ap.add_argument('--grace-int', type=float, default=5.0, help='[s] after SIGINT, before SIGTERM')
    ap.add_argument('--grace-term', type=float, default=2.0, help='[s] after SIGTERM, before SIGKILL')
    a = ap.parse_args(argv)
    # SIGTERM during start-up behaves like Ctrl-C: KeyboardInterrupt unwinds and the graph is stopped.
    def _raise(signum, _frame):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, _raise)
    try:
        spec = graph_from_dict(yaml.safe_load(Path(a.spec).read_text()))
        with Launcher(spec, domain=a.domain, discovery_range=a.discovery_range,
                      static_peers=[s for s in a.static_peers.split(';') if s],
                      discovery_timeout=a.discovery_timeout, log_dir=a.log_dir,
                      grace_int=a.grace_int, grace_term=a.grace_term) as graph:
            code = graph.run(a.duration, handle_signals=True)
    except KeyboardInterrupt:
        print('[launcher] interrupted during start-up; graph stopped', file=sys.stderr)
        return 130
    except ConfigError as exc:
        print(f'[launcher] error: {exc}', file=sys.stderr)
        return 2
    except LaunchError as exc:
        print(f'[launcher] error: {exc}', file=sys.stderr)
        return 1
    return code


if __name__ == '__main__':
    sys.exit(main())
