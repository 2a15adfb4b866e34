"""Nothing lost: the recorder under a 10x burst on every topic of the graph for 10 s, and output
directories that cannot hold a run are refused before the run starts.

(The SIGKILL + ``./ffsm bag reindex`` case is tests/test_bagtools.py::test_sigkill_recorder_then_reindex.)
"""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ffsm_interfaces import topics as T
from ffsm_recorder.recorder import SIDECAR_NAME

ROOT = Path(__file__).resolve().parents[1]
WARMUP_S = 1.0
RECORDER_ARGS = os.environ.get('FFSM_BURST_RECORDER_ARGS', '').split()


def _writer_qos(spec):
    import dataclasses
    depth = int(os.environ.get('FFSM_BURST_WRITER_DEPTH', '0'))
    return dataclasses.replace(spec, depth=depth) if depth else spec


def _message_class(type_name: str):
    import importlib
    pkg, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


@pytest.mark.ros
@pytest.mark.slow
def test_burst_on_every_topic_for_10_s(ros_domain, tmp_path):
    """Every topic of ``ffsm_interfaces.topics.TOPICS`` at 500 Hz (5x the 100 Hz control rate; 8000
    messages/s, 7x what a run of the graph sends) for 10 s: the recorder writes exactly what it
    receives (received == written == in the bag, per topic), and published == recorded within 1 %.
    Load-sensitive: with the recorder starved of CPU (load average ~10 on 2 cores) DDS dropped
    0.03-0.8 % at 1 kHz before the recorder received them (docs/reliability.md). The rate was 1 kHz
    until 2026-12-18, when this machine's speed varied 2x from second to second (a fixed Python loop
    0.5-0.97 s, with nothing else running): at 1 kHz the transport then dropped 0.3-30 % with the code
    of 4951037 and of its successor alike (six runs each), at 500 Hz 0-0.6 % (four runs). The recorder itself
    lost nothing in any of them. Knobs: FFSM_BURST_RATE (Hz; 1000 = the former test),
    FFSM_BURST_WRITER_DEPTH (publisher history), FFSM_BURST_RECORDER_ARGS (e.g. --depth N).
    """
    import rclpy
    from rosbags.rosbag2 import Reader
    out = tmp_path / 'burst'
    proc = subprocess.Popen([sys.executable, '-m', 'ffsm_recorder.recorder', '--out', str(out), *RECORDER_ARGS],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('burst_publisher', context=ctx)
    published = {t.name: 0 for t in T.TOPICS}
    try:
        pubs = {t.name: node.create_publisher(_message_class(t.type), t.name, T.qos(_writer_qos(t.qos))) for t in T.TOPICS}
        msgs = {t.name: _message_class(t.type)() for t in T.TOPICS}
        deadline = time.monotonic() + 20
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            assert time.monotonic() < deadline, 'recorder did not subscribe to every topic'
            time.sleep(0.05)
        # matched on our side is not yet matched on the recorder's (reliable volatile: what is sent
        # before the reader has matched the writer is not for it); the launcher starts the recorder
        # first for this reason
        time.sleep(WARMUP_S)
        rate, duration = float(os.environ.get('FFSM_BURST_RATE', '500')), 10.0
        t0 = time.perf_counter()
        k = 0
        while time.perf_counter() - t0 < duration:
            while time.perf_counter() < t0 + k / rate:
                pass
            for name, p in pubs.items():
                p.publish(msgs[name])
                published[name] += 1
            k += 1
        wall = time.perf_counter() - t0
        time.sleep(2.0)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, err
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    recorded = {t: counts.get(t, 0) for t in published}
    lost = {t: published[t] - recorded[t] for t in published}
    side = json.loads((out / SIDECAR_NAME).read_text())
    print(f'\n[nothing lost] {len(published)} topics x {published[T.TOPIC_CLOCK]} messages in {wall:.1f} s '
          f'({sum(published.values()) / wall:.0f} msg/s): lost {sum(lost.values())} '
          f'(recorder: received {sum(v["received"] for v in side["topics"].values())}, lost {side["lost"]})')
    # the recorder writes every message it receives (its own accounting, exact) ...
    assert side['complete'] is True and side['lost'] == 0
    for t in published:
        assert side['topics'][t]['received'] == side['topics'][t]['written'] == recorded[t]
    # ... and receives every message published, unless the machine starves it of CPU: then the DDS
    # transport drops some before they reach it (measured 0.03-0.8 % at load average ~10 on 2 cores;
    # 0 on an idle machine). Bounded here, reported above and in docs/reliability.md.
    assert all(v >= 0 for v in lost.values()), lost
    assert sum(lost.values()) <= 0.01 * sum(published.values()), lost
    assert min(published.values()) >= 0.9 * rate * duration


def _ffsm_run(out: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(ROOT / 'ffsm'), 'run', 'paper', '--out', out, '--no-eval', '--quiet'],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


def test_unwritable_output_dir_is_refused_before_the_run(tmp_path):
    ro = tmp_path / 'readonly'
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    a_file = tmp_path / 'file'
    a_file.write_text('x')
    full = tmp_path / 'full'
    full.mkdir()
    (full / 'something').write_text('x')
    try:
        cases = [('/proc/x', 'not writable'), (str(ro / 'run'), 'not writable'),
                 (str(a_file), 'not a directory'), (str(full), 'not empty')]
        if os.geteuid() == 0:               # root writes anywhere: the read-only case cannot fail
            cases = [c for c in cases if c[0] != str(ro / 'run')]
        for out, why in cases:
            t0 = time.monotonic()
            r = _ffsm_run(out)
            assert r.returncode == 2, (out, r.returncode, r.stderr[-2000:])
            assert '--out' in r.stderr and why in r.stderr, (out, r.stderr[-2000:])
            assert 'Traceback' not in r.stderr
            assert 'graph up' not in r.stderr              # refused before any node started
            assert time.monotonic() - t0 < 60
    finally:
        ro.chmod(stat.S_IRWXU)


def test_full_disk_is_refused_before_the_run(tmp_path, monkeypatch):
    """A file system with less than 50 MiB free: ConfigError naming --out (statvfs faked)."""
    import shutil
    from collections import namedtuple
    from ffsm_graph.cmd_run import check_output_dir
    from ffsm_model.errors import ConfigError
    usage = namedtuple('usage', 'total used free')
    monkeypatch.setattr(shutil, 'disk_usage', lambda p: usage(10 ** 9, 10 ** 9 - 10 ** 6, 10 ** 6))
    with pytest.raises(ConfigError) as ei:
        check_output_dir(tmp_path / 'run')
    assert ei.value.name == '--out' and 'MiB free' in str(ei.value)
