"""``./ffsm topic``: inspect any live ROS 2 graph on this machine (ros2cli is not available as wheels).

    ./ffsm topic list [-t]                     topics (with their types)
    ./ffsm topic info TOPIC [-v]               type, publisher/subscription counts (-v: nodes and QoS)
    ./ffsm topic echo TOPIC [--once] [--field a.b]   messages as YAML, QoS matched to the publishers
    ./ffsm topic hz TOPIC [--window N]         receive rate: average, min, max, std dev of the period

``--domain N`` selects the ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 0). Discovery stays on this
host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) unless $ROS_AUTOMATIC_DISCOVERY_RANGE or
``--discovery-range`` say otherwise. Message types are resolved from the graph and imported as
``<pkg>.msg`` (any message package installed in this Python works, not only ours).
"""
from __future__ import annotations

import argparse
import array
import importlib
import math
import os
import statistics
import sys
import time
from collections import deque
from typing import Any

__all__ = ['add_arguments', 'main', 'verb_parsers', 'message_to_plain', 'resolve_type', 'matched_qos', 'format_message']

DEFAULT_TRUNCATE = 128


def _common(parser: argparse.ArgumentParser, default) -> None:
    def d(value):
        return value if default is None else default
    parser.add_argument('--domain', type=int, default=d(None), help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 0)')
    parser.add_argument('--discovery-range', default=d(None), choices=('LOCALHOST', 'SUBNET', 'SYSTEM_DEFAULT'),
                        help='default: $ROS_AUTOMATIC_DISCOVERY_RANGE, else LOCALHOST')
    parser.add_argument('--spin-time', type=float, default=d(3.0),
                        help='[s] longest wait for discovery (list/info stop earlier once the graph is stable)')


def verb_parsers(parser: argparse.ArgumentParser, dest: str, extra=None) -> Any:
    """Sub-parsers for the verbs of a graph tool (``topic``, ``param``): the common options
    (``--domain`` ...) on the tool and after the verb too (``topic list --domain 5``); ``extra(p)``
    adds more options to every verb."""
    _common(parser, None)
    sub = parser.add_subparsers(dest=dest, metavar='VERB')
    sub_add = sub.add_parser

    def add_parser(name, **kw):
        p = sub_add(name, **kw)
        _common(p, argparse.SUPPRESS)
        if extra is not None:
            extra(p)
        return p
    sub.add_parser = add_parser
    return sub


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = verb_parsers(parser, 'topic_command')
    p = sub.add_parser('list', help='list topics')
    p.add_argument('-t', '--show-types', action='store_true', help='show each topic\'s type')
    p = sub.add_parser('info', help='type, publishers and subscriptions of a topic')
    p.add_argument('topic')
    p.add_argument('-v', '--verbose', action='store_true', help='node names, GIDs and QoS of every endpoint')
    p = sub.add_parser('echo', help='print the messages of a topic (YAML)')
    p.add_argument('topic')
    p.add_argument('--once', action='store_true', help='print one message and exit')
    p.add_argument('--count', type=int, default=None, help='exit after this many messages')
    p.add_argument('--field', default=None, help='print only this field, e.g. header.stamp')
    p.add_argument('--timeout', type=float, default=None, help='[s] exit 1 if no message arrives in time')
    p.add_argument('--truncate-length', type=int, default=DEFAULT_TRUNCATE,
                   help='longest array/string printed in full (default 128; 0: no limit)')
    _qos_args(p)
    p = sub.add_parser('hz', help='receive rate of a topic')
    p.add_argument('topic')
    p.add_argument('--window', type=int, default=10000, help='number of periods in the statistics')
    p.add_argument('--duration', type=float, default=None, help='[s] print the final figures and exit')
    _qos_args(p)


def _qos_args(p: argparse.ArgumentParser) -> None:
    p.add_argument('--qos-reliability', choices=('reliable', 'best_effort'), default=None,
                   help='override (default: compatible with every publisher)')
    p.add_argument('--qos-durability', choices=('volatile', 'transient_local'), default=None,
                   help='override (default: compatible with every publisher)')
    p.add_argument('--qos-depth', type=int, default=10)
    p.add_argument('--wait', type=float, default=5.0, help='[s] wait this long for the topic to appear')


# ------------------------------------------------------------------------------------- pure helpers

def resolve_type(type_name: str):
    """'pkg/msg/Type' (or 'pkg/Type') -> the Python message class, by importing ``pkg.msg``."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'not a ROS message type name: {type_name!r}')
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
    except ImportError:
        raise ValueError(f'message package {pkg!r} is not installed in this Python ({sys.executable}); '
                         f'cannot decode {type_name}') from None
    try:
        return getattr(module, name)
    except AttributeError:
        raise ValueError(f'{pkg}.{kind} has no type {name!r}') from None


def message_to_plain(value: Any, truncate: int = 0) -> Any:
    """A ROS message (or field value) -> dicts / lists / scalars, in field order.

    Arrays and strings longer than ``truncate`` (> 0) keep their first ``truncate`` items followed
    by ``'...'``, like ``ros2 topic echo``.
    """
    if hasattr(value, 'get_fields_and_field_types'):
        return {f: message_to_plain(getattr(value, f), truncate) for f in value.get_fields_and_field_types()}
    if isinstance(value, (bytes, bytearray)):
        value = list(value)
    if hasattr(value, 'tolist') and not isinstance(value, (int, float)):      # numpy arrays / scalars
        value = value.tolist()
    if isinstance(value, (list, tuple, array.array)):
        items = list(value)
        cut = truncate > 0 and len(items) > truncate
        out = [message_to_plain(x, truncate) for x in (items[:truncate] if cut else items)]
        return out + ['...'] if cut else out
    if isinstance(value, str) and truncate > 0 and len(value) > truncate:
        return value[:truncate] + '...'
    return value


def get_field(msg: Any, path: str) -> Any:
    """``msg.a.b`` (list items by index: ``poses.0.pose``); ValueError naming the missing field."""
    value = msg
    for part in path.split('.'):
        if isinstance(value, (list, tuple, array.array)) or hasattr(value, '__len__') and part.isdigit():
            try:
                value = value[int(part)]
                continue
            except (ValueError, IndexError, TypeError):
                raise ValueError(f'field {path!r}: no item {part!r}') from None
        fields = list(value.get_fields_and_field_types()) if hasattr(value, 'get_fields_and_field_types') else []
        if part not in fields:
            raise ValueError(f'field {path!r}: {part!r} is not a field (fields: {", ".join(fields) or "none"})')
        value = getattr(value, part)
    return value


def format_message(msg: Any, field: str | None = None, truncate: int = DEFAULT_TRUNCATE) -> str:
    """YAML-like text of a message (or one of its fields), as ``ros2 topic echo`` prints it."""
    import yaml
    value = get_field(msg, field) if field else msg
    plain = message_to_plain(value, truncate)
    if isinstance(plain, (dict, list)):
        return yaml.safe_dump(plain, sort_keys=False, default_flow_style=False, width=1 << 16).rstrip('\n')
    if isinstance(plain, float) and not math.isfinite(plain):
        return str(plain)
    return str(plain) if not isinstance(plain, str) else plain


def matched_qos(publisher_qos: list, depth: int = 10, reliability: str | None = None,
                durability: str | None = None):
    """A subscription QoS compatible with every publisher (``ros2 topic echo``'s rule): reliable only
    if all publishers are reliable, transient_local only if all are transient_local."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    prof = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth)
    rel = ReliabilityPolicy.RELIABLE
    dur = DurabilityPolicy.VOLATILE
    if publisher_qos:
        if any(q.reliability != ReliabilityPolicy.RELIABLE for q in publisher_qos):
            rel = ReliabilityPolicy.BEST_EFFORT
        if all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in publisher_qos):
            dur = DurabilityPolicy.TRANSIENT_LOCAL
    if reliability:
        rel = ReliabilityPolicy.RELIABLE if reliability == 'reliable' else ReliabilityPolicy.BEST_EFFORT
    if durability:
        dur = DurabilityPolicy.TRANSIENT_LOCAL if durability == 'transient_local' else DurabilityPolicy.VOLATILE
    prof.reliability, prof.durability = rel, dur
    return prof


def rate_stats(stamps: list[float]) -> tuple[float, float, float, float, int] | None:
    """Receive times [s] -> (average rate [Hz], min, max, std dev of the period [s], window)."""
    if len(stamps) < 2:
        return None
    periods = [b - a for a, b in zip(stamps, stamps[1:])]
    mean = sum(periods) / len(periods)
    std = statistics.pstdev(periods) if len(periods) > 1 else 0.0
    return (1.0 / mean if mean > 0 else math.inf), min(periods), max(periods), std, len(periods)


# ------------------------------------------------------------------------------------------ graph

class _Graph:
    def __init__(self, args):
        from ffsm_graph import domains
        import rclpy
        from rclpy.node import Node
        env_range = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = args.discovery_range or env_range or 'LOCALHOST'
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        os.environ.update(domains.dds_env())
        self.domain = args.domain if args.domain is not None else int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
        self.rclpy = rclpy
        rclpy.init(args=[], domain_id=self.domain)
        self.node = Node(f'_ffsm_topic_{os.getpid()}', enable_rosout=False, start_parameter_services=False)
        self.me = self.node.get_name()
        self.spin_time = args.spin_time

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown()

    def endpoints(self, topic: str):
        pubs = [e for e in self.node.get_publishers_info_by_topic(topic) if e.node_name != self.me]
        subs = [e for e in self.node.get_subscriptions_info_by_topic(topic) if e.node_name != self.me]
        return pubs, subs

    def topics(self) -> dict[str, list[str]]:
        """Topic -> types, leaving out topics that only this tool's own node has."""
        out = {}
        for name, types in self.node.get_topic_names_and_types():
            pubs, subs = self.endpoints(name)
            if pubs or subs:
                out[name] = list(types)
        return out

    def others(self) -> int:
        return sum(1 for n, _ in self.node.get_node_names_and_namespaces() if n != self.me)

    def settle(self, snapshot, ready=lambda s: True, quiet: float = 0.7) -> Any:
        """Poll ``snapshot()`` until it is ``ready`` and unchanged for ``quiet`` [s] (or spin_time)."""
        deadline = time.monotonic() + self.spin_time
        last, since = None, time.monotonic()
        while True:
            cur = snapshot()
            if cur != last:
                last, since = cur, time.monotonic()
            now = time.monotonic()
            if (ready(cur) and now - since >= quiet) or now >= deadline:
                return cur
            time.sleep(0.05)

    def wait_type(self, topic: str, wait: float) -> str:
        deadline = time.monotonic() + wait
        while True:
            types = dict(self.node.get_topic_names_and_types()).get(topic)
            if types:
                if len(types) > 1:
                    raise ValueError(f'{topic} has more than one type on the graph: {", ".join(types)}')
                return types[0]
            if time.monotonic() >= deadline:
                raise LookupError(f'topic {topic} not found on ROS_DOMAIN_ID {self.domain} within {wait:g} s')
            time.sleep(0.05)


def _qos_text(q) -> list[str]:
    def dur(d):
        ns = getattr(d, 'nanoseconds', None)
        if ns is None or ns >= 0x7FFFFFFFFFFFFFFF or ns == 0x7FFFFFFF * 1_000_000_000 + 0x7FFFFFFF or ns <= 0:
            return 'Infinite'
        return f'{ns} nanoseconds'
    history = q.history.name if q.history.name != 'UNKNOWN' else 'UNKNOWN'
    return [f'  Reliability: {q.reliability.name}',
            f'  History (Depth): {history}' + (f' ({q.depth})' if q.history.name == 'KEEP_LAST' else ''),
            f'  Durability: {q.durability.name}',
            f'  Lifespan: {dur(q.lifespan)}',
            f'  Deadline: {dur(q.deadline)}',
            f'  Liveliness: {q.liveliness.name}',
            f'  Liveliness lease duration: {dur(q.liveliness_lease_duration)}']


def _endpoint_text(e) -> list[str]:
    gid = '.'.join(f'{b:02x}' for b in e.endpoint_gid)
    return ['', f'Node name: {e.node_name}', f'Node namespace: {e.node_namespace}',
            f'Topic type: {e.topic_type}', f'Topic type hash: {e.topic_type_hash}',
            f'Endpoint type: {e.endpoint_type.name}', f'GID: {gid}', 'QoS profile:', *_qos_text(e.qos_profile)]


def _cmd_list(g: _Graph, args) -> int:
    topics = g.settle(lambda: tuple(sorted((k, tuple(v)) for k, v in g.topics().items())),
                      ready=lambda s: g.others() > 0)
    for name, types in topics:
        print(f'{name} [{", ".join(types)}]' if args.show_types else name)
    return 0


def _cmd_info(g: _Graph, args) -> int:
    def snap():
        pubs, subs = g.endpoints(args.topic)
        return (len(pubs), len(subs))
    g.settle(snap, ready=lambda s: s != (0, 0))
    types = dict(g.node.get_topic_names_and_types()).get(args.topic)
    pubs, subs = g.endpoints(args.topic)
    if not types or not (pubs or subs):
        print(f'Unknown topic {args.topic} on ROS_DOMAIN_ID {g.domain}', file=sys.stderr)
        return 1
    lines = [f'Type: {", ".join(types)}', '' if args.verbose else None, f'Publisher count: {len(pubs)}']
    if args.verbose:
        for e in pubs:
            lines += _endpoint_text(e)
    lines += ['', f'Subscription count: {len(subs)}']
    if args.verbose:
        for e in subs:
            lines += _endpoint_text(e)
    print('\n'.join(x for x in lines if x is not None))
    return 0


def _subscribe(g: _Graph, args, callback, raw: bool):
    type_name = g.wait_type(args.topic, args.wait)
    msg_type = resolve_type(type_name)
    t_end = time.monotonic() + min(args.wait, 1.0)
    pubs, _ = g.endpoints(args.topic)
    while not pubs and time.monotonic() < t_end:       # known from a subscriber only: wait a little
        time.sleep(0.05)
        pubs, _ = g.endpoints(args.topic)
    if not pubs:
        print(f'WARNING: topic [{args.topic}] does not appear to be published yet', file=sys.stderr)
    qos = matched_qos([e.qos_profile for e in pubs], args.qos_depth, args.qos_reliability, args.qos_durability)
    return g.node.create_subscription(msg_type, args.topic, callback, qos, raw=raw), msg_type


def _spin(g: _Graph, until) -> None:
    from rclpy.executors import ExternalShutdownException
    try:
        while g.rclpy.ok() and not until():
            g.rclpy.spin_once(g.node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def _cmd_echo(g: _Graph, args) -> int:
    limit = 1 if args.once else args.count
    state = {'n': 0, 'error': None}

    def on_msg(msg):
        if limit is not None and state['n'] >= limit:
            return
        try:
            text = format_message(msg, args.field, args.truncate_length)
        except ValueError as exc:
            state['error'] = str(exc)
            return
        print(text + '\n---', flush=True)
        state['n'] += 1

    _subscribe(g, args, on_msg, raw=False)
    t_end = None if args.timeout is None else time.monotonic() + args.timeout
    _spin(g, lambda: state['error'] is not None or (limit is not None and state['n'] >= limit)
          or (t_end is not None and time.monotonic() >= t_end))
    if state['error']:
        print(f'error: {state["error"]}', file=sys.stderr)
        return 2
    if state['n'] == 0 and t_end is not None:
        print(f'no message on {args.topic} within {args.timeout:g} s', file=sys.stderr)
        return 1
    return 0


def _cmd_hz(g: _Graph, args) -> int:
    if args.window < 1:
        print('error: --window must be >= 1', file=sys.stderr)
        return 2
    stamps: deque[float] = deque(maxlen=args.window + 1)
    _subscribe(g, args, lambda _raw: stamps.append(time.monotonic()), raw=True)
    t_start = time.monotonic()
    t_end = None if args.duration is None else t_start + args.duration
    state = {'next': t_start + 1.0, 'printed': False}

    def report() -> None:
        stats = rate_stats(list(stamps))
        if stats is None:
            print('no new messages', flush=True)
            return
        rate, lo, hi, std, n = stats
        print(f'average rate: {rate:.3f}\n\tmin: {lo:.3f}s max: {hi:.3f}s std dev: {std:.5f}s window: {n}',
              flush=True)
        state['printed'] = True

    def tick() -> bool:
        now = time.monotonic()
        if now >= state['next']:
            state['next'] += 1.0
            report()
        return t_end is not None and now >= t_end

    _spin(g, tick)
    if t_end is not None:
        report()
    return 0 if state['printed'] else 1


def main(args) -> int:
    verb = getattr(args, 'topic_command', None)
    if verb is None:
        print('usage: ffsm topic {list,info,echo,hz} ... (see ./ffsm topic --help)', file=sys.stderr)
        return 2
    g = _Graph(args)
    try:
        return {'list': _cmd_list, 'info': _cmd_info, 'echo': _cmd_echo, 'hz': _cmd_hz}[verb](g, args)
    except (LookupError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        g.close()
