"""Bag tools: a ``ros2 bag info``-shaped summary and ``reindex`` of a bag whose recorder died.

Pure (no rclpy): ``rosbags`` for reading/writing bags, the ``mcap`` library's non-seeking
``StreamReader`` for recovering a truncated file.

Why reindex is needed: ``rosbags`` (like rosbag2) writes metadata.yaml and the MCAP summary/footer
only when the bag is closed. A recorder killed with SIGKILL (or a power loss) leaves an MCAP file
that ends in the middle of a record, without footer, and usually no metadata.yaml; no reader opens
it. :func:`reindex` reads the file front to back, keeps every complete chunk (a chunk whose bytes
are all there and decompress to the advertised size), drops the truncated tail, and rewrites a
fresh, fully indexed bag (same topics, types, offered QoS, compression, log times) plus
metadata.yaml. The original file is kept next to it as ``<name>.mcap.bak`` unless ``backup=False``.
"""
from __future__ import annotations

import datetime as _dt
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ['BagError', 'TopicSummary', 'BagInfo', 'ReindexReport', 'bag_info', 'format_info', 'reindex',
           'format_reindex', 'mcap_files']


class BagError(RuntimeError):
    """The bag cannot be read (the message says what to do, e.g. run ``./ffsm bag reindex``)."""


@dataclass(frozen=True)
class TopicSummary:
    name: str
    type: str
    count: int
    serialization_format: str
    offered_qos: tuple[str, ...] = ()    # "reliable/volatile" per offered profile


@dataclass(frozen=True)
class BagInfo:
    """What ``ros2 bag info`` shows. Times in [ns] since the epoch (log/receive time)."""
    path: Path
    files: tuple[str, ...]
    size_bytes: int
    storage_id: str
    ros_distro: str
    duration_ns: int
    start_ns: int
    end_ns: int
    messages: int
    compression: str
    topics: tuple[TopicSummary, ...]
    recorder: dict[str, Any] | None = None      # the recorder's sidecar (recorder_counts.json), if present


def mcap_files(bag_dir: Path) -> list[Path]:
    """The bag's MCAP files: from metadata.yaml if readable, else every ``*.mcap`` in the directory."""
    bag_dir = Path(bag_dir)
    meta = bag_dir / 'metadata.yaml'
    if meta.exists():
        try:
            import yaml
            info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
            files = [bag_dir / p for p in info.get('relative_file_paths', [])]
            if files and all(f.exists() for f in files):
                return files
        except Exception:  # noqa: BLE001 - fall back to globbing
            pass
    return sorted(bag_dir.glob('*.mcap'))


def _fmt_size(n: int) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024
    return f'{n} B'


def _fmt_time(ns: int) -> str:
    t = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.timezone.utc)
    return f'{t.strftime("%b %d %Y %H:%M:%S")}.{ns % 1_000_000_000:09d} UTC ({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})'


def _read_sidecar(bag_dir: Path) -> dict[str, Any] | None:
    from ffsm_recorder.recorder import SIDECAR_NAME     # pure part of the recorder module
    p = Path(bag_dir) / SIDECAR_NAME
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def bag_info(bag_dir: Path | str) -> BagInfo:
    """Summarise a bag directory. Raises ``BagError`` (suggesting reindex) if it cannot be opened."""
    from rosbags.rosbag2 import Reader
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f'{bag_dir}: not a directory')
    try:
        reader = Reader(bag_dir)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several types
        files = mcap_files(bag_dir)
        hint = (f'; if its recorder was killed, run: ./ffsm bag reindex {bag_dir}' if files else '')
        raise BagError(f'{bag_dir}: cannot open the bag ({exc}){hint}') from None
    try:
        per_topic: dict[str, list[Any]] = {}
        for c in reader.connections:
            qos = tuple(f'{q.reliability.name.lower()}/{q.durability.name.lower()}'
                        for q in c.ext.offered_qos_profiles)
            entry = per_topic.setdefault(c.topic, [c.msgtype, 0, c.ext.serialization_format, qos])
            entry[1] += c.msgcount
        topics = tuple(TopicSummary(name, t, n, fmt, q) for name, (t, n, fmt, q) in sorted(per_topic.items()))
        paths = mcap_files(bag_dir)
        files = tuple(p.name for p in paths)
        size = sum(p.stat().st_size for p in paths)
        compression = reader.compression_format or ''
        if not compression:
            compression = _chunk_compression(paths[0]) if paths else ''
        count = reader.message_count
        # as ros2 bag info: Start = starting_time, Duration = the metadata's (last - first log time),
        # End = Start + Duration. rosbags' reader end_time is exclusive (last + 1 ns): not used.
        start = reader.start_time if count else 0
        duration = max(0, reader.end_time - 1 - reader.start_time) if count else 0
        return BagInfo(bag_dir, files, size, 'mcap' if files and files[0].endswith('.mcap') else 'sqlite3',
                       reader.ros_distro or '', duration, start, start + duration, count,
                       compression, topics, _read_sidecar(bag_dir))
    finally:
        reader.close()


def _chunk_compression(path: Path) -> str:
    """Compression of the first chunk of an MCAP file ('' for none, or if it cannot be told)."""
    try:
        from mcap.reader import make_reader
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
        if summary and summary.chunk_indexes:
            return summary.chunk_indexes[0].compression + ' (chunks)' if summary.chunk_indexes[0].compression else ''
    except Exception:  # noqa: BLE001
        pass
    return ''


def format_info(info: BagInfo, verbose: bool = False) -> str:
    """The text of ``./ffsm bag info``: the lines of ``ros2 bag info`` (rosbag2_py format_bag_metadata:
    Files, Bag size, Storage id, ROS Distro, Duration, Start, End, Messages, Topic information), with
    times to the nanosecond and in UTC. ``verbose`` adds what ros2 bag info does not show: the chunk
    compression, the offered QoS per topic and the recorder's received / written / lost counts."""
    lines = [
        f'Files:             {", ".join(info.files)}',
        f'Bag size:          {_fmt_size(info.size_bytes)}',
        f'Storage id:        {info.storage_id}',
        f'ROS Distro:        {info.ros_distro or "unknown"}',
    ]
    if verbose:
        lines.append(f'Compression:       {info.compression or "none"}')
    lines += [
        f'Duration:          {info.duration_ns / 1e9:.9f}s',
        f'Start:             {_fmt_time(info.start_ns) if info.messages else "-"}',
        f'End:               {_fmt_time(info.end_ns) if info.messages else "-"}',
        f'Messages:          {info.messages}',
    ]
    prefix = 'Topic information: '
    for i, t in enumerate(info.topics):
        qos = f' | QoS: {", ".join(t.offered_qos)}' if t.offered_qos and verbose else ''
        lines.append(f'{prefix if i == 0 else " " * len(prefix)}Topic: {t.name} | Type: {t.type} | '
                     f'Count: {t.count} | Serialization Format: {t.serialization_format}{qos}')
    if not info.topics:
        lines.append(prefix.rstrip())
    rec = info.recorder
    if rec is not None and verbose:
        state = 'closed cleanly' if rec.get('complete') else 'NOT closed (killed?): counts are from its last flush'
        lines.append(f'Recorder:          {state}; received {rec.get("received")}, written {rec.get("written")}, '
                     f'lost {rec.get("lost")}' + (f'; error: {rec["error"]}' if rec.get('error') else ''))
        bag_counts = {t.name: t.count for t in info.topics}
        diffs = [f'{name} (recorder wrote {v.get("written")}, bag has {bag_counts.get(name, 0)})'
                 for name, v in sorted(rec.get('topics', {}).items())
                 if rec.get('complete') and v.get('written') != bag_counts.get(name, 0)]
        if diffs:
            lines.append('                   MISMATCH: ' + '; '.join(diffs))
    return '\n'.join(lines)


# ---------------------------------------------------------------------------------------------
# reindex
# ---------------------------------------------------------------------------------------------

@dataclass
class ReindexReport:
    """Outcome of :func:`reindex`: what was recovered and what was dropped."""
    bag_dir: Path
    source_files: list[str]
    complete_source: bool              # the source ended with a valid footer (nothing was truncated)
    chunks_recovered: int = 0
    chunks_dropped: int = 0            # incomplete (truncated or corrupt) chunks at the tail
    bytes_dropped: int = 0             # bytes after the last complete record
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    backups: list[str] = field(default_factory=list)
    note: str = ''


def _chunk_records(chunk: Any) -> list[Any]:
    """Decode a chunk, or raise ValueError if it is incomplete (truncated data, wrong size)."""
    from mcap.stream_reader import breakup_chunk
    if chunk.compression == '':
        if len(chunk.data) != chunk.uncompressed_size:
            raise ValueError('chunk data truncated')
    try:
        records = breakup_chunk(chunk, validate_crc=True)
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors on a truncated frame, struct errors
        raise ValueError(f'chunk does not decode: {exc}') from None
    return records


def _scan(path: Path, sink: Any, report: ReindexReport) -> None:
    """Stream ``path`` record by record into ``sink`` (schemas, channels, messages) until the end or
    the first incomplete record."""
    from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader
    size = path.stat().st_size
    with open(path, 'rb') as f:
        reader = StreamReader(f, emit_chunks=True, record_size_limit=size + 1)
        records = reader.records
        good_offset = 0
        while True:
            try:
                rec = next(records)
            except StopIteration:
                report.complete_source = True
                break
            except Exception:  # noqa: BLE001 - EndOfFile, struct.error, InvalidMagic: truncated tail
                break
            if isinstance(rec, Chunk):
                try:
                    inner = _chunk_records(rec)
                except ValueError:
                    report.chunks_dropped += 1
                    break
                for r in inner:
                    sink(r)
                report.chunks_recovered += 1
            elif isinstance(rec, (Schema, Channel, Message)):
                sink(rec)
            elif isinstance(rec, (DataEnd, Footer)):
                pass
            good_offset = f.tell()
        report.bytes_dropped += max(0, size - good_offset) if not report.complete_source else 0


def reindex(bag_dir: Path | str, *, backup: bool = True) -> ReindexReport:
    """Recover every complete chunk of the bag's MCAP file(s) into a fresh, valid bag in place.

    Parameters
    ----------
    bag_dir : the bag directory (holds ``*.mcap``, maybe metadata.yaml).
    backup : keep the original files as ``*.bak`` (default) instead of deleting them.

    Returns a :class:`ReindexReport`. Raises ``BagError`` if the directory holds no MCAP file.
    """
    from mcap.records import Channel, Message, Schema
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.rosbag2.metadata import parse_qos
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    bag_dir = Path(bag_dir)
    sources = [p for p in sorted(bag_dir.glob('*.mcap'))]
    if not sources:
        raise BagError(f'{bag_dir}: no .mcap file to reindex')
    stem = sources[0].stem
    work = bag_dir / '.reindex'
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    out_dir = work / stem
    report = ReindexReport(bag_dir, [p.name for p in sources], complete_source=False)

    compression = ''
    for p in sources:      # peek at the first chunk's compression to keep it
        compression = _first_chunk_compression(p)
        if compression:
            break
    writer = Writer(out_dir, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression == 'zstd':
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    from ffsm_recorder.recorder import as_rosbag2_jazzy, fix_metadata_yaml
    as_rosbag2_jazzy(writer)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    schemas: dict[int, Any] = {}       # per source file: MCAP ids are file-local
    channels: dict[int, Any] = {}
    conns: dict[int, Any] = {}
    by_topic: dict[tuple[str, str], Any] = {}   # across files: one connection per topic and type
    all_complete = True

    def connection_for(channel_id: int) -> Any:
        ch = channels.get(channel_id)
        if ch is None or ch.schema_id not in schemas:
            return None
        schema = schemas[ch.schema_id]
        msgtype = schema.name
        if (ch.topic, msgtype) in by_topic:
            return by_topic[(ch.topic, msgtype)]
        msgdef = schema.data.decode()
        if msgtype not in typestore.fielddefs and schema.encoding == 'ros2msg':
            typestore.register(get_types_from_msg(msgdef, msgtype))
        qos_text = ch.metadata.get('offered_qos_profiles', '')
        try:
            qos = parse_qos(qos_text) if qos_text else []
        except Exception:  # noqa: BLE001 - keep the data even if the QoS text is unreadable
            qos = []
        rihs01 = ch.metadata.get('topic_type_hash') or typestore.hash_rihs01(msgtype)   # keep the recorded hash
        conn = writer.add_connection(ch.topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                                     serialization_format=ch.message_encoding, offered_qos_profiles=qos)
        by_topic[(ch.topic, msgtype)] = conn
        return conn

    def sink(rec: Any) -> None:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            conn = conns.get(rec.channel_id)
            if conn is None:
                conn = connection_for(rec.channel_id)
                if conn is None:
                    report.note = 'messages of an undeclared channel were skipped'
                    return
                conns[rec.channel_id] = conn
            writer.write(conn, rec.log_time, rec.data)
            report.messages += 1
            report.per_topic[conn.topic] = report.per_topic.get(conn.topic, 0) + 1

    try:
        for p in sources:
            schemas.clear()
            channels.clear()
            conns.clear()
            report.complete_source = False
            _scan(p, sink, report)
            all_complete = all_complete and report.complete_source
        writer.close()
        fix_metadata_yaml(out_dir)
    except BaseException:
        writer.abort()
        shutil.rmtree(work, ignore_errors=True)
        raise
    report.complete_source = all_complete

    # swap in the new files
    for p in sources:
        if backup:
            bak = p.with_name(p.name + '.bak')
            p.replace(bak)
            report.backups.append(bak.name)
        else:
            p.unlink()
    meta = bag_dir / 'metadata.yaml'
    if meta.exists():
        if backup:
            meta.replace(bag_dir / 'metadata.yaml.bak')
            report.backups.append('metadata.yaml.bak')
        else:
            meta.unlink()
    for f in out_dir.iterdir():
        f.replace(bag_dir / f.name)
    shutil.rmtree(work, ignore_errors=True)
    return report


def _first_chunk_compression(path: Path) -> str:
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    try:
        with open(path, 'rb') as f:
            for rec in StreamReader(f, emit_chunks=True, record_size_limit=path.stat().st_size + 1).records:
                if isinstance(rec, Chunk):
                    return rec.compression
    except Exception:  # noqa: BLE001
        pass
    return ''


def format_reindex(r: ReindexReport) -> str:
    lines = [f'reindexed {r.bag_dir}: {r.messages} messages in {r.chunks_recovered} complete chunk(s) from '
             f'{", ".join(r.source_files)}']
    if r.complete_source:
        lines.append('  source was complete (had its footer); nothing dropped')
    else:
        lines.append(f'  source was truncated: dropped the incomplete tail, {r.bytes_dropped} byte(s)'
                     + (f' ({r.chunks_dropped} chunk that does not decode)' if r.chunks_dropped else ''))
    for topic, n in sorted(r.per_topic.items()):
        lines.append(f'  {topic}: {n}')
    if r.backups:
        lines.append(f'  originals kept as: {", ".join(r.backups)}')
    if r.note:
        lines.append(f'  note: {r.note}')
    return '\n'.join(lines)
