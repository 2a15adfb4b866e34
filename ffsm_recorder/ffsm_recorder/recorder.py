"""Record the graph's topics into a rosbag2 bag with MCAP storage (through ``rosbags``).

    ffsm_recorder --out DIR [--topics /a /b ...] [--exclude ...] [--compression zstd|none] [--duration S]

Design (see docs/recording_evaluation.md):

- The rclpy side is thin: a node discovers topics every ``discovery_period_s`` (so topics that
  appear later are recorded too), subscribes with ``raw=True`` (no deserialization) using a QoS
  matched to the publishers (reliable only if every publisher is reliable, transient_local only if
  every publisher is), and hands ``(topic, receive time [ns], CDR bytes)`` to a :class:`BagSink`.
- :class:`BagSink` (pure, no rclpy) owns the ``rosbags`` writer and a writer thread fed by a queue,
  so a burst never blocks the DDS callbacks. Every ``flush_period_s`` it closes the pending MCAP
  chunk and flushes the file, so a recorder killed with SIGKILL loses at most that much data
  (``./ffsm bag reindex`` recovers the rest), and it rewrites the ``recorder_counts.json`` sidecar.
- Timestamps are the receive time (system clock, made strictly increasing per topic); the message's
  own ``header.stamp`` stays in the message and is what evaluation uses.
- Publishers (issue 15): every message is kept. With the default loop (``executor: take``) each one
  is taken with its publisher's GID, named from the ROS graph; the sidecar lists per topic the
  publishers seen (node, entitled or not, message count) and, under ``not_entitled``, the bag
  timestamps of the messages whose publisher is not the topic's entitled node
  (``input_publishers``, which the launcher sets from its graph; other topics:
  ``ffsm_interfaces.admission.default_publishers``) or was never named. Evaluation skips those.
- ``/tf`` (``tf2_msgs/msg/TFMessage``, world -> base_link -> link_i -> ee; ``ffsm_recorder.tf_tree``) is
  written for every simulator state: the recorder pairs ``/ffsm/joint_states`` and ``/ffsm/base_odom``
  of the same stamp and computes the chain with the model of its ``model_*`` / ``link_*`` parameters
  (the plant's, from the scenario), stamped with the state's time. ``tf: false`` (or a ``topics``
  selection without ``/tf``) turns it off; a ``/tf`` published by someone else is then recorded as any
  topic.
- SIGINT / SIGTERM (and ``--duration``) close the bag cleanly: metadata.yaml, the MCAP summary, and
  a final sidecar with ``complete: true`` and the per-topic received/written counts. A gap
  (received != written) is reported and gives exit code 1; an unusable output directory gives a
  clear error and exit code 2 before anything starts.

Only :func:`main` / :func:`run` import rclpy, so the sink, the specs and the checks are usable (and
tested) without ROS.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from ffsm_model.model_params import MODEL_SPECS, model_from_params
from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_interfaces.entry import split_ros_args
from ffsm_model.errors import ConfigError
from ffsm_model.model import FfsmModel

__all__ = ['RECORDER_SPECS', 'RecorderConfig', 'RecorderError', 'BagSink', 'PublisherLedger', 'TopicCount', 'SIDECAR_NAME',
           'check_output_dir', 'config_from_values', 'run', 'main']

SIDECAR_NAME = 'recorder_counts.json'
ROS_DISTRO = 'jazzy'


def as_rosbag2_jazzy(writer: Any) -> Any:
    """Make an opened ``rosbags`` MCAP writer (0.11.9, pinned) write what rosbag2 Jazzy writes where
    rosbags differs: every channel's metadata holds ``topic_type_hash`` (the RIHS01 type hash) next to
    ``offered_qos_profiles``, and the bag's ``ros_distro`` is ``jazzy``, not ``rosbags`` (in
    metadata.yaml, fixed by :func:`fix_metadata_yaml` after ``close``, and in the MCAP file's
    ``rosbag2`` metadata record). Returns ``writer``."""
    from io import BytesIO

    from rosbags.rosbag2 import storage_mcap
    storage = writer.storage
    add_connection, close = storage.add_connection, storage.close

    def add_connection_with_hash(connection: Any, offered_qos_profiles: str) -> None:
        bio = storage.chunk.bio
        pos = bio.tell()
        add_connection(connection, offered_qos_profiles)      # writes the channel record at pos
        meta = BytesIO()
        for key, value in (('offered_qos_profiles', offered_qos_profiles), ('topic_type_hash', connection.digest)):
            storage_mcap.write_string(meta, key)
            storage_mcap.write_string(meta, value)
        storage.channels[-1] = storage.channels[-1]._replace(metadata=meta.getvalue())
        bio.seek(pos)
        bio.truncate()
        storage_mcap.write_channel(bio, storage.channels[-1], storage.schemas)

    def close_as_jazzy(version: int, metadata: str) -> None:
        close(version, metadata.replace('ros_distro: rosbags', f'ros_distro: {ROS_DISTRO}'))

    storage.add_connection = add_connection_with_hash
    storage.close = close_as_jazzy
    return writer


def fix_metadata_yaml(bag_dir: Path) -> None:
    """After ``Writer.close``: ``ros_distro: rosbags`` -> ``ros_distro: jazzy`` in metadata.yaml."""
    meta = Path(bag_dir) / 'metadata.yaml'
    if meta.is_file():
        text = meta.read_text()
        fixed = text.replace('\n  ros_distro: rosbags\n', f'\n  ros_distro: {ROS_DISTRO}\n')
        if fixed != text:
            tmp = meta.with_suffix('.yaml.tmp')
            tmp.write_text(fixed)
            tmp.replace(meta)

RECORDER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('out', 'str', None, 'bag directory to create (may exist if it holds no bag yet) [path]'),
    ParamSpec('topics', 'str_list', [], 'topics to record; empty = every topic of the graph [names]'),
    ParamSpec('exclude', 'str_list', [], 'topics never recorded [names] (/parameter_events is recorded: '
              'the run-time parameter changes of the nodes)'),
    ParamSpec('compression', 'str', 'zstd', 'MCAP chunk compression', choices=('zstd', 'none')),
    ParamSpec('discovery_period_s', 'float', 0.25, 'period of the topic discovery [s]',
              min=0.0, exclusive_min=True),
    ParamSpec('flush_period_s', 'float', 1.0,
              'close the MCAP chunk and flush the file this often: the most a SIGKILL can lose [s]',
              min=0.0, exclusive_min=True),
    ParamSpec('depth', 'int', 1000, 'subscription history depth (keep_last), absorbs bursts [messages]', min=1),
    ParamSpec('min_free_mb', 'float', 100.0, 'refuse to start with less free space on the output disk [MB]',
              min=0.0),
    ParamSpec('duration_s', 'float', 0.0, 'stop after this long; 0 = until SIGINT/SIGTERM [s]', min=0.0),
    ParamSpec('executor', 'str', 'take', 'loop: take (messages taken with their publisher GID: the sidecar '
              'lists the messages of publishers not entitled to their topic) or the rclpy executors events / '
              'single (no publisher record)', choices=('take', 'events', 'single')),
    ParamSpec('input_publishers', 'str_list', [],
              "entitled publisher of a topic, '/topic=node_name' (the launcher sets those of its graph); "
              'topics not listed: the standard graph (ffsm_interfaces.admission.default_publishers)'),
    ParamSpec('tf', 'bool', True, 'write /tf (tf2_msgs/msg/TFMessage) from /ffsm/joint_states + /ffsm/base_odom '
              'with the model_* / link_* parameters [on/off]'),
) + MODEL_SPECS


class RecorderError(RuntimeError):
    """The recorder cannot start or could not write (message says why and what to do)."""


@dataclass(frozen=True)
class RecorderConfig:
    """Validated recorder settings (see ``RECORDER_SPECS`` for meanings and units)."""
    out: Path
    topics: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    compression: str = 'zstd'
    discovery_period_s: float = 0.25
    flush_period_s: float = 1.0
    depth: int = 1000
    min_free_mb: float = 100.0
    duration_s: float = 0.0
    executor: str = 'take'
    input_publishers: tuple[tuple[str, str], ...] = ()    # (topic, entitled node) beyond the defaults
    tf: bool = True
    model: FfsmModel | None = None       # the TF chain's model (None: the default model)


def config_from_values(values: dict[str, Any]) -> RecorderConfig:
    """Validate ``values`` against ``RECORDER_SPECS`` (ConfigError naming the key) and build the config."""
    from ffsm_interfaces.admission import parse_input_publishers
    v = validate_params(RECORDER_SPECS, values)
    for key in ('topics', 'exclude'):
        for i, name in enumerate(v[key]):
            if not name.startswith('/'):
                raise ConfigError(f'{key}[{i}]', 'topic names must be absolute (start with /)', name)
    return RecorderConfig(out=Path(v['out']), topics=tuple(v['topics']), exclude=tuple(v['exclude']),
                          compression=v['compression'], discovery_period_s=v['discovery_period_s'],
                          flush_period_s=v['flush_period_s'], depth=v['depth'], min_free_mb=v['min_free_mb'],
                          duration_s=v['duration_s'], executor=v['executor'],
                          input_publishers=tuple(sorted(parse_input_publishers(v['input_publishers']).items())),
                          tf=v['tf'], model=model_from_params(v))


def check_output_dir(out: Path, min_free_mb: float) -> None:
    """Fail early (``RecorderError``) unless a bag can be written to ``out``.

    ``out`` may not exist yet (its nearest existing parent must then be writable) or may be a
    directory that holds no bag (no ``metadata.yaml``, no ``*.mcap``). The disk must have at least
    ``min_free_mb`` [MB] free.
    """
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise RecorderError(f'output {out} exists and is not a directory')
        if (out / 'metadata.yaml').exists() or any(out.glob('*.mcap')):
            raise RecorderError(f'output {out} already holds a bag; choose a new directory')
        probe_dir = out
    else:
        probe_dir = out.parent
        while not probe_dir.exists():
            probe_dir = probe_dir.parent
        if not probe_dir.is_dir():
            raise RecorderError(f'cannot create {out}: {probe_dir} is not a directory')
    try:
        fd = os.open(probe_dir / f'.ffsm_recorder_probe_{os.getpid()}', os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        os.close(fd)
        os.unlink(probe_dir / f'.ffsm_recorder_probe_{os.getpid()}')
    except OSError as exc:
        raise RecorderError(f'output directory {probe_dir} is not writable ({exc.strerror}); '
                            f'choose another --out') from None
    free_mb = shutil.disk_usage(probe_dir).free / 1e6
    if free_mb < min_free_mb:
        raise RecorderError(f'only {free_mb:.0f} MB free on the disk of {probe_dir} '
                            f'(need min_free_mb = {min_free_mb:.0f} MB); free space or choose another --out')


@dataclass
class TopicCount:
    """Per-topic bookkeeping: ``received`` counted in the DDS callback, ``written`` by the writer thread."""
    msgtype: str
    received: int = 0
    written: int = 0
    qos: list[dict[str, Any]] = field(default_factory=list)

    @property
    def lost(self) -> int:
        return self.received - self.written


_STOP = object()


class PublisherLedger:
    """Who published each recorded message (pure; fed by the recorder's take loop).

    ``note(topic, gid, stamp_ns)`` per message; ``resolve(lookup)`` names GIDs from the graph
    (``lookup(topic) -> [(gid, node_name)]``), called every discovery period. Messages of a GID whose
    node is the topic's entitled one are only counted; the bag timestamps of the others (and of
    GIDs not named yet) are kept for :meth:`summary`'s ``not_entitled``.
    """

    UNKNOWN_NAMES = ('', '_NODE_NAME_UNKNOWN_')

    def __init__(self, entitled: dict[str, str] | None = None) -> None:
        from ffsm_interfaces.admission import default_publishers
        self.entitled = dict(default_publishers() if entitled is None else entitled)
        self._names: dict[tuple[str, bytes], str] = {}
        self._counts: dict[tuple[str, bytes], int] = {}
        self._stamps: dict[tuple[str, bytes], list[int]] = {}
        self._lock = threading.Lock()

    def _ok(self, topic: str, node: str | None) -> bool:
        want = self.entitled.get(topic)
        return want is None or node == want

    def note(self, topic: str, gid: bytes, stamp_ns: int) -> None:
        key = (topic, bytes(gid))
        with self._lock:
            self._counts[key] = self._counts.get(key, 0) + 1
            if not self._ok(topic, self._names.get(key)):
                self._stamps.setdefault(key, []).append(int(stamp_ns))

    def resolve(self, lookup) -> None:
        with self._lock:
            todo = sorted({t for (t, g) in self._counts if (t, g) not in self._names})
        for topic in todo:
            try:
                found = [(bytes(bytearray(g)), str(nm).strip('/')) for g, nm in lookup(topic)]
            except Exception:  # noqa: BLE001 - graph query during shutdown
                continue
            with self._lock:
                for g, nm in found:
                    for (t, gid) in list(self._counts):
                        if t == topic and (t, gid) not in self._names and g[:len(gid)] == gid \
                                and nm not in self.UNKNOWN_NAMES:
                            self._names[(t, gid)] = nm
                            if self._ok(t, nm):
                                self._stamps.pop((t, gid), None)

    def summary(self) -> dict[str, Any]:
        with self._lock:
            pubs: dict[str, list[dict[str, Any]]] = {}
            for (t, g), c in sorted(self._counts.items()):
                nm = self._names.get((t, g))
                pubs.setdefault(t, []).append({'gid': g.hex(), 'node': nm, 'entitled': self._ok(t, nm),
                                               'messages': c})
            bad: dict[str, list[int]] = {}
            for (t, _g), st in self._stamps.items():
                bad.setdefault(t, []).extend(st)
        return {'publishers': pubs, 'not_entitled': {t: sorted(v) for t, v in sorted(bad.items())}}


class BagSink:
    """A rosbag2/MCAP bag fed from any thread; a single writer thread does all the writing.

    Parameters
    ----------
    path : bag directory (created; may exist if it holds no bag).
    compression : ``'zstd'`` (MCAP chunk compression, rosbag2 "storage" mode) or ``'none'``.
    flush_period_s : close the pending chunk + flush the file at least this often [s].
    typestore : rosbags typestore for message definitions (default: ROS 2 Jazzy).

    ``add_topic`` and ``put`` are thread-safe and never block on the disk. ``close`` drains the
    queue, writes metadata.yaml and the MCAP summary, and the sidecar; it returns the counts.
    """

    def __init__(self, path: Path | str, *, compression: str = 'zstd', flush_period_s: float = 1.0,
                 typestore: Any = None) -> None:
        self.path = Path(path)
        self.compression = compression
        self.flush_period_s = float(flush_period_s)
        self._typestore = typestore
        self.counts: dict[str, TopicCount] = {}
        self.error: str | None = None
        self.started_ns = 0
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._writer: Any = None
        self._conns: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._closed = False
        self.publishers = PublisherLedger()

    # -- producer side (any thread) ------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, *, qos: Sequence[Any] = (), rihs01: str | None = None) -> None:
        """Register ``topic`` of ROS type ``msgtype`` (``pkg/msg/Name``) with the offered QoS profiles
        (``rosbags.interfaces.Qos``). Must be called before the first ``put`` for that topic."""
        from rosbags.rosbag2.metadata import dump_qos_v9
        with self._lock:
            if topic in self.counts:
                return
            self.counts[topic] = TopicCount(msgtype, qos=dump_qos_v9(list(qos)))
        self._queue.put(('topic', topic, msgtype, tuple(qos), rihs01))

    def put(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """Queue one serialized message (CDR bytes) received at ``timestamp_ns`` [ns]."""
        self.counts[topic].received += 1
        self._queue.put((topic, timestamp_ns, data))

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
        if self._typestore is None:
            from rosbags.typesys import Stores, get_typestore
            self._typestore = get_typestore(Stores.ROS2_JAZZY)
        if self.path.exists():
            # rosbags' Writer refuses an existing directory; the launcher may have created it (and put
            # scenario.yaml in it). Open the storage ourselves (what Writer.open does minus the mkdir);
            # check_output_dir has made sure no bag is there. Relies on rosbags 0.11.9 (pinned).
            writer = Writer(self.path.with_name(self.path.name + '.__absent__'), version=9,
                            storage_plugin=StoragePlugin.MCAP)
            writer.path = self.path
            writer.metapath = self.path / 'metadata.yaml'
            if self.compression == 'zstd':
                writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            writer.storage = writer.STORAGE_PLUGINS[StoragePlugin.MCAP](self.path, writer.compression_mode)
        else:
            writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            if self.compression == 'zstd':
                writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            writer.open()
        self._writer = as_rosbag2_jazzy(writer)
        self.started_ns = time.time_ns()
        self._thread = threading.Thread(target=self._run, name='bag-writer', daemon=True)
        self._thread.start()

    def close(self, timeout: float | None = None) -> dict[str, TopicCount]:
        """Drain, close the bag cleanly, write the final sidecar; returns the per-topic counts."""
        if self._closed:
            return self.counts
        self._closed = True
        self._queue.put(_STOP)
        if self._thread is not None:
            self._thread.join(timeout)
        if self._writer is not None and self._writer.storage is not None:
            try:
                self._writer.close()
                fix_metadata_yaml(self.path)
            except Exception as exc:  # noqa: BLE001 - report, keep the counts
                self.error = self.error or f'closing the bag failed: {exc}'
        self.write_sidecar(complete=True)
        return self.counts

    @property
    def queued(self) -> int:
        """Messages waiting for the writer thread (approximate)."""
        return self._queue.qsize()

    def sidecar(self, complete: bool) -> dict[str, Any]:
        topics = {t: {'type': c.msgtype, 'received': c.received, 'written': c.written, 'lost': c.lost}
                  for t, c in sorted(self.counts.items())}
        return {
            'complete': complete,
            'started_ns': self.started_ns,
            'updated_ns': time.time_ns(),
            'received': sum(c.received for c in self.counts.values()),
            'written': sum(c.written for c in self.counts.values()),
            'lost': sum(c.lost for c in self.counts.values()),
            'error': self.error,
            'topics': topics,
            **self.publishers.summary(),
        }

    def write_sidecar(self, complete: bool) -> None:
        if not self.path.is_dir():
            return
        tmp = self.path / (SIDECAR_NAME + '.tmp')
        try:
            tmp.write_text(json.dumps(self.sidecar(complete), indent=1) + '\n')
            tmp.replace(self.path / SIDECAR_NAME)
        except OSError:
            pass

    # -- writer thread ---------------------------------------------------------------------------
    def _add_connection(self, topic: str, msgtype: str, qos: tuple, rihs01: str | None) -> None:
        ts = self._typestore
        if msgtype not in ts.fielddefs:
            raise RecorderError(f'{topic}: message type {msgtype} is not in the rosbags typestore')
        msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
        digest = rihs01 if rihs01 and rihs01.startswith('RIHS01_') else ts.hash_rihs01(msgtype)
        self._conns[topic] = self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=digest,
                                                         offered_qos_profiles=list(qos))

    def _flush(self) -> None:
        storage = self._writer.storage
        chunk = getattr(storage, 'chunk', None)
        if chunk is not None and chunk.msgs:
            storage.close_chunk()
        bio = getattr(storage, 'bio', None)
        if bio is not None:
            bio.flush()
        self.write_sidecar(complete=False)

    def _run(self) -> None:
        q = self._queue
        next_flush = time.monotonic() + self.flush_period_s
        while True:
            timeout = max(0.0, next_flush - time.monotonic())
            try:
                item = q.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            if item is not None and self.error is None:
                try:
                    if item[0] == 'topic':
                        self._add_connection(*item[1:])
                    else:
                        topic, stamp, data = item
                        conn = self._conns.get(topic)
                        if conn is not None:
                            self._writer.write(conn, stamp, data)
                            self.counts[topic].written += 1
                except Exception as exc:  # noqa: BLE001 - disk full, bad type: stop writing, report
                    self.error = f'{type(exc).__name__}: {exc}'
            if time.monotonic() >= next_flush:
                if self.error is None:
                    try:
                        self._flush()
                    except Exception as exc:  # noqa: BLE001
                        self.error = f'{type(exc).__name__}: {exc}'
                next_flush = time.monotonic() + self.flush_period_s


# ---------------------------------------------------------------------------------------------
# rclpy side
# ---------------------------------------------------------------------------------------------

def _duration_ns(d: Any) -> int:
    ns = getattr(d, 'nanoseconds', None)
    return int(ns) if ns is not None else 0


def _rosbags_qos(profile: Any) -> Any:
    """rclpy ``QoSProfile`` -> ``rosbags.interfaces.Qos`` (for the bag's offered_qos_profiles)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def t(d: Any) -> QosTime:
        s, n = divmod(_duration_ns(d), 1_000_000_000)
        return QosTime(int(s), int(n))

    def enum(cls: Any, value: Any) -> Any:
        try:
            return cls(int(value))
        except (ValueError, TypeError):
            return cls.UNKNOWN

    return Qos(history=enum(QosHistory, profile.history), depth=int(profile.depth),
               reliability=enum(QosReliability, profile.reliability),
               durability=enum(QosDurability, profile.durability),
               deadline=t(profile.deadline), lifespan=t(profile.lifespan),
               liveliness=enum(QosLiveliness, profile.liveliness),
               liveliness_lease_duration=t(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def _message_class(msgtype: str) -> Any:
    import importlib
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def _print_report(counts: dict[str, TopicCount], error: str | None, out: Path, stream: Any) -> int:
    lost = sum(c.lost for c in counts.values())
    print(f'ffsm_recorder: closed {out}', file=stream)
    width = max([len(t) for t in counts] + [5])
    print(f'  {"topic":<{width}}  {"received":>9}  {"written":>9}  {"lost":>5}', file=stream)
    for topic, c in sorted(counts.items()):
        print(f'  {topic:<{width}}  {c.received:>9}  {c.written:>9}  {c.lost:>5}', file=stream)
    total_r = sum(c.received for c in counts.values())
    total_w = sum(c.written for c in counts.values())
    print(f'  {"total":<{width}}  {total_r:>9}  {total_w:>9}  {lost:>5}', file=stream)
    if error:
        print(f'ffsm_recorder: ERROR while writing: {error}', file=stream)
    if lost:
        print(f'ffsm_recorder: GAP: {lost} message(s) received but not written', file=stream)
    return 1 if (lost or error) else 0


def _ros_values(node: Any, cli: dict[str, Any]) -> dict[str, Any]:
    """Declare ``RECORDER_SPECS`` as ROS parameters (defaults: the command-line values, else the spec's)
    and return their values: a params file (the launcher's) overrides the command line."""
    import dataclasses

    from ffsm_interfaces.rosparams import declare_and_get, reject_unknown_overrides
    specs = []
    for sp in RECORDER_SPECS:
        default = cli.get(sp.name, sp.default)
        if sp.name == 'out' and default is None:
            default = ''
        specs.append(dataclasses.replace(sp, default=default))
    values = declare_and_get(node, specs)
    reject_unknown_overrides(node)
    if not values.get('out'):
        raise ConfigError('out', 'is required (--out DIR or the ROS parameter out)')
    return values


def _tf_feeds(cfg: RecorderConfig, sink: BagSink, exclude: set[str]) -> dict[str, Any]:
    """topic -> callback(receive_ns, CDR) that writes /tf when a state is complete: with ``cfg.tf``, if
    every topic is recorded or ``/tf`` is among ``cfg.topics``. The /tf connection (and
    /robot_description, the URDF, written once) is added with the first transform (a bag of a graph
    without the simulator has no empty /tf)."""
    from ffsm_interfaces import topics as T
    from ffsm_recorder.tf_tree import DESCRIPTION_TOPIC, TF_TOPIC, TF_TYPE, TfFromStates, typestore, urdf
    if not cfg.tf or (cfg.topics and TF_TOPIC not in cfg.topics):
        return {}
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    from ffsm_model.model import default_model
    tf = TfFromStates(cfg.model or default_model())
    zero = QosTime(0, 0)
    # as tf2_ros' TransformBroadcaster offers it: reliable, volatile, keep last 100
    qos = Qos(history=QosHistory.KEEP_LAST, depth=100, reliability=QosReliability.RELIABLE,
              durability=QosDurability.VOLATILE, deadline=zero, lifespan=zero, liveliness=QosLiveliness.AUTOMATIC,
              liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)
    exclude.update((TF_TOPIC, DESCRIPTION_TOPIC))   # ours; a foreign /tf is not mixed into it
    lock = threading.Lock()

    def feed(method: Any) -> Any:
        def on(now: int, data: bytes) -> None:
            with lock:
                out = method(data)
                if out is not None and tf.published == 1:
                    sink.add_topic(TF_TOPIC, TF_TYPE, qos=[qos])
                    # the URDF of the same model, once (latched, as robot_state_publisher's): tools
                    # (Foxglove's URDF layer) show the arm from the bag alone
                    sink.add_topic(DESCRIPTION_TOPIC, 'std_msgs/msg/String',
                                   qos=[qos._replace(depth=1, durability=QosDurability.TRANSIENT_LOCAL)])
                    ts = typestore()
                    msg = ts.types['std_msgs/msg/String'](data=urdf(tf.model))
                    sink.put(DESCRIPTION_TOPIC, now, bytes(ts.serialize_cdr(msg, 'std_msgs/msg/String')))
            if out is not None:
                sink.put(TF_TOPIC, now, out)
        return on

    return {T.TOPIC_JOINT_STATES: feed(tf.joint_states), T.TOPIC_BASE_ODOM: feed(tf.odometry)}


def run(cfg: RecorderConfig | None = None, ros_args: Sequence[str] | None = None,
        cli: dict[str, Any] | None = None) -> int:
    """Record until SIGINT/SIGTERM or ``cfg.duration_s``; returns the exit code (0 ok, 1 gap/error,
    2 bad parameters or output directory). With ``cfg`` None the settings are read from the ROS
    parameters (``RECORDER_SPECS`` names; the command-line values ``cli`` are their defaults)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    from ffsm_interfaces import stopsignal
    # the process's stop flag (already installed by ffsm_interfaces.entry before the imports): a signal
    # that came at any moment before this point is a stop here too, not lost with a new handler
    stopsignal.install()

    rclpy.init(args=['ffsm_recorder', *(ros_args or [])], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('ffsm_recorder', start_parameter_services=False)
    try:
        if cfg is None:
            cfg = config_from_values(_ros_values(node, dict(cli or {})))
        check_output_dir(cfg.out, cfg.min_free_mb)
        sink = BagSink(cfg.out, compression=cfg.compression, flush_period_s=cfg.flush_period_s)
        if cfg.input_publishers:
            sink.publishers.entitled.update(dict(cfg.input_publishers))
        sink.open()
    except (ConfigError, RecorderError) as exc:
        print(f'ffsm_recorder: error: {exc}', file=sys.stderr)
        node.destroy_node()
        rclpy.shutdown()
        return 2
    log = node.get_logger()
    take_loop = None
    if cfg.executor == 'take':
        from ffsm_interfaces.spin import TakeLoop
        node.ffsm_gid_info = True                # messages come with their publisher's GID
        executor = None
    elif cfg.executor == 'events':
        from rclpy.experimental import EventsExecutor
        executor: Any = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    if executor is not None:
        executor.add_node(node)
    subs: dict[str, Any] = {}
    last_ns: dict[str, int] = {}
    take_loop_mode = cfg.executor == 'take'

    def lookup(topic: str):
        return [(i.endpoint_gid, i.node_name) for i in node.get_publishers_info_by_topic(topic)]
    warned: set[str] = set()
    wanted = set(cfg.topics)
    exclude = set(cfg.exclude)
    feeds = _tf_feeds(cfg, sink, exclude)

    def discover() -> None:
        for topic, types in node.get_topic_names_and_types():
            if topic in subs or topic in exclude or (wanted and topic not in wanted):
                continue
            if len(types) != 1:
                if topic not in warned:
                    log.warning(f'{topic}: several types {types}; not recorded')
                    warned.add(topic)
                continue
            pubs = node.get_publishers_info_by_topic(topic)
            if not pubs:
                continue          # only subscribers so far: wait for a publisher to match its QoS
            msgtype = types[0]
            try:
                msg_class = _message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                if topic not in warned:
                    log.warning(f'{topic}: type {msgtype} not importable; not recorded')
                    warned.add(topic)
                continue
            profiles = [p.qos_profile for p in pubs]
            reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
            latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=cfg.depth,
                             reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            rihs = str(pubs[0].topic_type_hash) if getattr(pubs[0], 'topic_type_hash', None) else None
            sink.add_topic(topic, msgtype, qos=[_rosbags_qos(p) for p in profiles], rihs01=rihs)

            def callback(data: bytes, info: Any = None, topic: str = topic, feed: Any = feeds.get(topic)) -> None:
                t = max(time.time_ns(), last_ns.get(topic, 0) + 1)   # unique per topic: the ledger's key
                last_ns[topic] = t
                gid = info.get('publisher_gid') if isinstance(info, dict) else None
                if gid is not None:
                    sink.publishers.note(topic, gid, t)
                sink.put(topic, t, data)
                if feed is not None:
                    feed(t, data)

            subs[topic] = node.create_subscription(msg_class, topic, callback, qos, raw=True)
            if take_loop_mode:
                from ffsm_interfaces.spin import _taken_here_group
                subs[topic].callback_group = _taken_here_group()   # only the take loop serves it
            log.info(f'recording {topic} [{msgtype}] {"reliable" if reliable else "best_effort"}'
                     f'{" transient_local" if latched else ""}')

    def discover_and_resolve() -> None:
        discover()
        sink.publishers.resolve(lookup)

    node.create_timer(cfg.discovery_period_s, discover_and_resolve)
    discover()
    t_end = time.monotonic() + cfg.duration_s if cfg.duration_s > 0 else None
    log.info(f'recording to {cfg.out} ({"all topics" if not wanted else ", ".join(sorted(wanted))})')
    try:
        if cfg.executor == 'take':
            take_loop = TakeLoop(node, timers=True)
        from ffsm_interfaces.spin import freeze_heap
        freeze_heap()
        while not stopsignal.requested() and sink.error is None:
            if t_end is not None and time.monotonic() >= t_end:
                break
            if take_loop is not None:
                now = time.monotonic()
                take_loop.housekeeping(now)
                ready = take_loop.wait(min(0.05, take_loop.time_to_housekeeping(now)))
                take_loop.serve_timers()
                if ready:
                    take_loop.take_pending()
            else:
                executor.spin_once(timeout_sec=0.05)
        # take what is still in the DDS queues before closing (non-blocking rounds)
        if take_loop is not None:
            take_loop.take_pending()
            sink.publishers.resolve(lookup)
        else:
            for _ in range(50):
                executor.spin_once(timeout_sec=0.0)
    finally:
        if take_loop is not None:
            take_loop.shutdown()
        for sub in subs.values():
            node.destroy_subscription(sub)
        counts = sink.close()
        if executor is not None:
            executor.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return _print_report(counts, sink.error, cfg.out, sys.stderr)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='ffsm_recorder', description=__doc__.split('\n')[0])
    by = {s.name: s for s in RECORDER_SPECS}
    p.add_argument('--out', '-o', help=by['out'].description + '; or the ROS parameter out')
    p.add_argument('--topics', nargs='*', default=None, help=by['topics'].description)
    p.add_argument('--exclude', nargs='*', default=None, help=by['exclude'].description)
    for name in ('compression', 'discovery_period_s', 'flush_period_s', 'depth', 'min_free_mb',
                 'duration_s', 'executor'):
        s = by[name]
        flag = '--' + (name[:-2] if name.endswith('_s') else name).replace('_', '-')
        kind = {'float': float, 'int': int, 'str': str}[s.type]
        p.add_argument(flag, dest=name, type=kind, default=None,
                       help=f'{s.description} (default {s.default})')
    return p


def main(args: Sequence[str] | None = None) -> int:
    argv, ros_args = split_ros_args(list(sys.argv[1:] if args is None else args))
    ns = _parser().parse_args(argv)
    values = {k: v for k, v in vars(ns).items() if v is not None}
    cfg = None
    if not ros_args:
        # no ROS arguments: validate and check the output before any DDS participant exists
        try:
            cfg = config_from_values(values)
            check_output_dir(cfg.out, cfg.min_free_mb)
        except (ConfigError, RecorderError) as exc:
            print(f'ffsm_recorder: error: {exc}', file=sys.stderr)
            return 2
    try:
        return run(cfg, ros_args, cli=values)
    except RecorderError as exc:
        print(f'ffsm_recorder: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
