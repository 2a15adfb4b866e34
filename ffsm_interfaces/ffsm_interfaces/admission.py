"""Admission of input messages: who may publish them, and what their stamps may say (pure: no rclpy).

Two rules every node of the graph applies before a message can change anything (docs/ARCHITECTURE.md,
"Admission", and the README's threat model):

1. **Publisher identity** (:class:`PublisherGate`). Each input topic of a node has one entitled
   publishing node (``entitled_publishers``: the graph's, from ``ffsm_interfaces.topics.TOPICS``, or
   the ``input_publishers`` parameter the launcher sets). A message's publisher GID (taken with the
   message, ``ffsm_interfaces.gidtake``) is looked up in the ROS graph (``get_publishers_info_by_topic``:
   GID -> node name) and cached; a message from any other node is dropped and counted
   (``foreign_publisher``), as is one whose GID the graph does not name yet (``unknown_publisher``:
   a publisher discovered at the DDS level before its node's ROS discovery data arrived; the lockstep
   resends make up for it). ``allow_foreign_publishers`` (parameter) turns the check off, for users
   who drive the graph from their own nodes.
2. **Stamps against the node's own clock** (:func:`judge_stamp`). A stamp later than the receiving
   node's clock (sim time, or wall time) by more than the tolerance is ``future_stamp``, also before
   the first ``/clock`` (the sim clock is 0 then); ordering checks compare only with messages that
   were admitted. A message that fails any check is dropped and counted and changes nothing else: no
   tick consumed, no watermark moved.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping, Sequence

from ffsm_interfaces import topics as T
from ffsm_model.paramspec import ParamSpec
from ffsm_model.errors import ConfigError

__all__ = ['PUBLISHER_SPECS', 'PUBLISHER_REASONS', 'PublisherGate', 'GateConfig', 'gate_config',
           'default_publishers', 'judge_stamp', 'parse_input_publishers', 'format_input_publishers',
           'STANDARD_EXECUTABLES', 'graph_publishers']

#: the reasons a message is refused by the publisher check
PUBLISHER_REASONS = ('foreign_publisher', 'unknown_publisher')

#: the node that publishes the start signal of a lockstep run (``./ffsm run``'s monitor)
RUN_MONITOR = 'ffsm_run_monitor'


def default_publishers() -> dict[str, str]:
    """topic -> entitled node of the standard graph (``ffsm_interfaces.topics.TOPICS``)."""
    out = {}
    for info in T.TOPICS:
        if info.name in (T.TOPIC_START, T.TOPIC_START_AT):
            out[info.name] = RUN_MONITOR
        elif info.name != T.TOPIC_DIAGNOSTICS:
            out[info.name] = info.publisher
    return out


#: console script -> the node name its topics are listed under in ``ffsm_interfaces.topics.TOPICS``
STANDARD_EXECUTABLES = {'ffsm_sim_node': 'ffsm_sim', 'ffsm_nmpc_node': 'ffsm_nmpc',
                        'virtual_leader_node': 'virtual_leader', 'obstacle_node': 'obstacle_node'}


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def graph_publishers(nodes: Iterable[tuple[str, str | None, Mapping[str, str]]]) -> dict[str, str]:
    """The entitled publisher of each topic in a graph being launched: ``nodes`` are
    ``(node name, console script, remaps {from: to})``. A node started from one of the
    ``STANDARD_EXECUTABLES`` publishes that node's topics (``ffsm_interfaces.topics.TOPICS``), under
    their remapped names; it is the entitled publisher of them whatever it is named. Topics no
    node of the graph publishes are not in the result (their default stays:
    :func:`default_publishers`). ConfigError if two nodes of the graph publish the same topic
    (the entitled one cannot be told: give ``input_publishers`` explicitly)."""
    by_node: dict[str, list[str]] = {}
    for topic, node in default_publishers().items():
        by_node.setdefault(node, []).append(topic)
    out: dict[str, str] = {}
    for name, executable, remaps in nodes:
        std = STANDARD_EXECUTABLES.get(executable or '')
        if std is None:
            continue
        remap = {_absolute(k): _absolute(v) for k, v in dict(remaps or {}).items()}
        for topic in by_node.get(std, ()):
            actual = remap.get(topic, topic)
            if actual in out and out[actual] != name:
                raise ConfigError('input_publishers', f'{actual} is published by two nodes of the graph '
                                  f'({out[actual]}, {name}): set input_publishers explicitly', actual)
            out[actual] = name
    return out


def format_input_publishers(mapping: Mapping[str, str]) -> list[str]:
    return [f'{topic}={node}' for topic, node in sorted(mapping.items())]


def parse_input_publishers(items: Sequence[str], name: str = 'input_publishers') -> dict[str, str]:
    """``['/topic=node', ...]`` -> ``{topic: node}`` (ConfigError naming ``name[i]`` when malformed)."""
    out: dict[str, str] = {}
    for i, item in enumerate(items):
        topic, sep, node = str(item).partition('=')
        topic, node = topic.strip(), node.strip()
        if not sep or not topic.startswith('/') or not node or '/' in node.strip('/'):
            raise ConfigError(f'{name}[{i}]', "must be '/topic=node_name' (an absolute topic, a node name)", item)
        out[topic] = node.strip('/')
    return out


PUBLISHER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('allow_foreign_publishers', 'bool', False,
              'accept input messages from any publisher (default: only from the node entitled to each '
              'input topic, input_publishers; others are dropped and counted foreign_publisher)'),
    ParamSpec('input_publishers', 'str_list', format_input_publishers(default_publishers()),
              "entitled publisher of each input topic, '/topic=node_name' (default: the graph's nodes)"),
)


@dataclass(frozen=True)
class GateConfig:
    allow_foreign: bool
    publishers: dict[str, str]


def gate_config(values: Mapping[str, object]) -> GateConfig:
    """From validated parameter values (``PUBLISHER_SPECS`` names; missing keys: defaults)."""
    pubs = dict(default_publishers())
    if 'input_publishers' in values:
        pubs.update(parse_input_publishers(list(values['input_publishers'])))  # type: ignore[arg-type]
    return GateConfig(bool(values.get('allow_foreign_publishers', False)), pubs)


#: publishers of a topic as the graph lists them: [(gid bytes, node name), ...]
Lookup = Callable[[str], Iterable[tuple[bytes, str]]]


class PublisherGate:
    """Decides, per message, whether its publisher is entitled to the topic.

    ``lookup(topic)`` lists the topic's publishers from the ROS graph as ``(gid, node_name)`` (the
    node adapter wraps ``get_publishers_info_by_topic``). Verdicts are cached per GID; an unknown GID
    (not in the graph, or without a node name yet) is looked up again at most every
    ``retry_s`` (a flood of messages from one unknown writer costs one graph query per ``retry_s``).
    ``check`` returns None (admit) or the reason, and counts it in ``counts[(topic, reason)]``.
    """

    UNKNOWN_NAMES = ('', '_NODE_NAME_UNKNOWN_')

    def __init__(self, entitled: Mapping[str, str], lookup: Lookup, *, allow_foreign: bool = False,
                 retry_s: float = 0.05, clock: Callable[[], float] = time.monotonic) -> None:
        self.entitled = {t: n.strip('/') for t, n in entitled.items()}
        self.allow_foreign = bool(allow_foreign)
        self._lookup = lookup
        self._retry_s = float(retry_s)
        self._clock = clock
        self._verdict: dict[tuple[str, bytes], str | None] = {}
        self._unknown_at: dict[tuple[str, bytes], float] = {}
        self.counts: dict[tuple[str, str], int] = {}
        self.lookups = 0

    def guards(self, topic: str) -> bool:
        """True if messages on ``topic`` are checked (it has an entitled publisher, checks are on)."""
        return not self.allow_foreign and topic in self.entitled

    def _classify(self, topic: str, gid: bytes) -> str | None:
        self.lookups += 1
        want = self.entitled[topic]
        found = None
        for g, node in self._lookup(topic):
            if bytes(g)[:len(gid)] == gid:
                found = node.strip('/')
                break
        if found is None or found in self.UNKNOWN_NAMES:
            return 'unknown_publisher'
        return None if found == want else 'foreign_publisher'

    def check(self, topic: str, gid: bytes | None) -> str | None:
        if not self.guards(topic):
            return None
        reason = self._admit(topic, gid)
        if reason is not None:
            key = (topic, reason)
            self.counts[key] = self.counts.get(key, 0) + 1
        return reason

    def _admit(self, topic: str, gid: bytes | None) -> str | None:
        if gid is None:
            return 'unknown_publisher'
        key = (topic, gid)
        if key in self._verdict:
            return self._verdict[key]
        now = self._clock()
        last = self._unknown_at.get(key)
        if last is not None and now - last < self._retry_s:
            return 'unknown_publisher'
        verdict = self._classify(topic, gid)
        if verdict == 'unknown_publisher':
            self._unknown_at[key] = now
        else:
            self._unknown_at.pop(key, None)
            self._verdict[key] = verdict
        return verdict

    def count(self, topic: str, reason: str) -> int:
        return self.counts.get((topic, reason), 0)


def judge_stamp(stamp_ns: int, now_ns: int, tolerance_ns: int) -> str | None:
    """``future_stamp`` if ``stamp_ns`` is later than the receiving node's clock ``now_ns`` by more
    than ``tolerance_ns``, else None. ``now_ns`` is the node's own clock (sim time: 0 before the
    first ``/clock``), never the newest stamp received."""
    return 'future_stamp' if stamp_ns > now_ns + tolerance_ns else None
