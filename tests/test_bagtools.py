"""Bag tools: info, and reindex of a bag whose recorder was killed (real SIGKILL and exact truncations)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from ffsm_recorder.bagtools import BagError, bag_info, format_info, reindex


def _chunked_bag(path: Path, n_chunks: int, per_chunk: int):
    """Write a bag whose chunk boundaries we control (writer used directly, zstd chunks)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    Msg = store.types['std_msgs/msg/String']
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.open()
    ca = w.add_connection('/a', 'std_msgs/msg/String', typestore=store)
    cb = w.add_connection('/b', 'std_msgs/msg/String', typestore=store)
    k = 0
    for _ in range(n_chunks):
        for _ in range(per_chunk):
            w.write(ca, 10**9 + k, store.serialize_cdr(Msg(data=f'a{k}'), 'std_msgs/msg/String'))
            if k % 3 == 0:
                w.write(cb, 10**9 + k, store.serialize_cdr(Msg(data=f'b{k}'), 'std_msgs/msg/String'))
            k += 1
        w.storage.close_chunk()
    w.close()
    return k


def _count(path: Path) -> dict[str, int]:
    from rosbags.rosbag2 import Reader
    with Reader(path) as r:
        return {c.topic: c.msgcount for c in r.connections}


def test_reindex_keeps_exactly_the_complete_chunks(tmp_path):
    src = tmp_path / 'src'
    _chunked_bag(src, n_chunks=6, per_chunk=40)
    mcap = src / 'src.mcap'
    data = mcap.read_bytes()
    # independent answer: the chunk index of the complete file says where each chunk ends and what it holds
    from mcap.reader import make_reader
    with open(mcap, 'rb') as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ends = [c.chunk_start_offset + c.chunk_length for c in chunks]
    cuts = [40, ends[0] - 1, ends[0] + 3, (ends[1] + ends[2]) // 2, ends[3], ends[-1] + 5, len(data) - 10]
    for cut in cuts:
        bag = tmp_path / f'cut{cut}'
        bag.mkdir()
        (bag / f'cut{cut}.mcap').write_bytes(data[:cut])         # killed: no metadata.yaml, no footer
        with pytest.raises(BagError, match='reindex'):
            bag_info(bag)
        report = reindex(bag)
        # messages of the chunks that end before the cut, read from the complete file
        expected: dict[str, int] = {}
        with open(mcap, 'rb') as f:
            reader = make_reader(f)
            for c, end in zip(chunks, ends):
                if end > cut:
                    break
                for _, ch, _ in reader.iter_messages(starting_at=c.message_start_time,
                                                     ending_at=c.message_end_time):
                    expected[ch.topic] = expected.get(ch.topic, 0) + 1
        got = _count(bag) if report.messages else {}
        assert {t: n for t, n in got.items() if n} == expected, cut
        assert report.messages == sum(expected.values())
        assert (bag / f'cut{cut}.mcap.bak').exists()
        assert (bag / f'cut{cut}.mcap.bak').read_bytes() == data[:cut]


def test_reindex_of_a_complete_bag_keeps_everything(tmp_path):
    bag = tmp_path / 'full'
    total = _chunked_bag(bag, n_chunks=3, per_chunk=10)
    before = _count(bag)
    report = reindex(bag, backup=False)
    assert report.complete_source
    assert _count(bag) == before == {'/a': total, '/b': len(range(0, total, 3))}
    assert not list(bag.glob('*.bak'))
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as r:
        a = [store.deserialize_cdr(raw, c.msgtype).data for c, _, raw in r.messages() if c.topic == '/a']
        assert a == [f'a{i}' for i in range(total)]


def test_info_text(tmp_path):
    bag = tmp_path / 'info'
    _chunked_bag(bag, n_chunks=2, per_chunk=5)
    info = bag_info(bag)
    assert info.messages == 10 + 4
    # as ros2 bag info: Duration is the metadata's (last - first = 9 ns), End = Start + Duration
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info.duration_ns == meta['duration']['nanoseconds'] == 9
    assert info.start_ns == meta['starting_time']['nanoseconds_since_epoch'] == 10**9
    assert info.end_ns == 10**9 + 9
    text = format_info(info)
    # exactly the fields of ros2 bag info (rosbag2_py format_bag_metadata), in its order
    fields = [line.split(':')[0] for line in text.splitlines() if not line.startswith(' ')]
    assert fields == ['Files', 'Bag size', 'Storage id', 'ROS Distro', 'Duration', 'Start', 'End', 'Messages',
                      'Topic information']
    assert 'Topic: /a | Type: std_msgs/msg/String | Count: 10 | Serialization Format: cdr' in text
    assert 'End:               Jan 01 1970 00:00:01.000000009 UTC (1.000000009)' in text
    assert 'Duration:          0.000000009s' in text
    assert 'zstd' not in text and 'zstd' in format_info(info, verbose=True)


def test_recorded_bag_is_jazzy_shaped(tmp_path):
    """ros_distro jazzy (metadata.yaml and the MCAP rosbag2 record) and topic_type_hash per channel, as
    rosbag2 Jazzy writes them; kept by reindex."""
    from mcap.reader import make_reader

    from ffsm_recorder.recorder import BagSink
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / 'jz'
    sink = BagSink(bag)
    sink.open()
    sink.add_topic('/a', 'std_msgs/msg/String')
    sink.add_topic('/js', 'sensor_msgs/msg/JointState')
    for i in range(3):
        sink.put('/a', 10**9 + i, bytes(store.serialize_cdr(store.types['std_msgs/msg/String'](data=str(i)),
                                                            'std_msgs/msg/String')))
    js = store.types['sensor_msgs/msg/JointState']
    hdr = store.types['std_msgs/msg/Header'](stamp=store.types['builtin_interfaces/msg/Time'](sec=1, nanosec=0),
                                             frame_id='')
    import numpy as np
    sink.put('/js', 10**9 + 5, bytes(store.serialize_cdr(js(header=hdr, name=['j'], position=np.zeros(1),
                                                             velocity=np.zeros(1), effort=np.zeros(1)),
                                                          'sensor_msgs/msg/JointState')))
    sink.close()

    def check(bag_dir):
        meta = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        assert meta['ros_distro'] == 'jazzy'
        assert bag_info(bag_dir).ros_distro == 'jazzy'
        hashes = {t['topic_metadata']['name']: t['topic_metadata']['type_description_hash']
                  for t in meta['topics_with_message_count']}
        with open(next(bag_dir.glob('*.mcap')), 'rb') as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            channels = {c.topic: c.metadata for c in summary.channels.values()}
            record = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        assert set(channels) == {'/a', '/js'}
        for topic, md in channels.items():
            assert set(md) == {'offered_qos_profiles', 'topic_type_hash'}, md
            assert md['topic_type_hash'] == hashes[topic] == store.hash_rihs01(
                {'/a': 'std_msgs/msg/String', '/js': 'sensor_msgs/msg/JointState'}[topic])
        assert len(record) == 1 and 'ros_distro: jazzy' in record[0].metadata['serialized_metadata']
        assert _count(bag_dir) == {'/a': 3, '/js': 1}

    check(bag)
    reindex(bag, backup=False)
    check(bag)


@pytest.mark.ros
def test_sigkill_recorder_then_reindex(ros_domain, tmp_path):
    """A recorder process killed with SIGKILL mid-run: reindex restores every flushed message."""
    import rclpy
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    from std_msgs.msg import Int64
    out = tmp_path / 'killed'
    proc = subprocess.Popen([sys.executable, '-m', 'ffsm_recorder.recorder', '--out', str(out),
                             '--flush-period', '0.2'], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('kill_test_pub', context=context)
    try:
        from ffsm_interfaces import topics as T
        pubs = [node.create_publisher(Int64, f'/kill/t{i}', T.qos(T.QOS_STATE)) for i in range(3)]
        deadline = time.monotonic() + 15
        while any(p.get_subscription_count() == 0 for p in pubs):
            assert time.monotonic() < deadline, 'recorder did not subscribe'
            time.sleep(0.05)
        n = 400
        for k in range(n):
            for p in pubs:
                p.publish(Int64(data=k))
            time.sleep(0.002)
        # wait until the recorder's sidecar (rewritten at every chunk flush) reports every message
        # written, however loaded the machine is; then everything is in closed chunks
        sidecar = out / 'recorder_counts.json'
        deadline = time.monotonic() + 30
        written = 0
        while written < 3 * n and time.monotonic() < deadline:
            time.sleep(0.1)
            try:
                topics = json.loads(sidecar.read_text())['topics']
                written = sum(v['written'] for k, v in topics.items() if k.startswith('/kill/'))
            except (OSError, ValueError, KeyError):
                pass
        assert written == 3 * n, f'the recorder reported {written} of {3 * n} written'
        time.sleep(0.5)                       # > 2 flush periods: the chunk holding the last ones is closed
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert not (out / 'metadata.yaml').exists()
    with pytest.raises(Exception):
        Reader(out).open()
    report = reindex(out)
    assert not report.complete_source
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(out) as r:
        values: dict[str, list[int]] = {}
        for c, _, raw in r.messages():
            if c.topic.startswith('/kill/'):
                values.setdefault(c.topic, []).append(store.deserialize_cdr(raw, c.msgtype).data)
    assert values == {f'/kill/t{i}': list(range(n)) for i in range(3)}
    # the independent reader opens the recovered bag too
    from mcap.reader import make_reader
    with open(next(out.glob('*.mcap')), 'rb') as f:
        assert sum(1 for _ in make_reader(f).iter_messages(topics=['/kill/t0'])) == n
