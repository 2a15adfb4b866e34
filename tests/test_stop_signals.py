"""A stop signal at any moment is a clean stop: exit 0, no traceback, every node (issue 15).

The graph of a lockstep paper run (simulator, leader, obstacle node, controller, recorder: the specs
``./ffsm run`` builds, ``cmd_run.build_graph``) is started by the launcher exactly as a run starts
it (same argv, params file, environment, stop signals blocked until the node's handlers are in),
without waiting for discovery. Each node then gets SIGINT or SIGTERM at its own random moment
0 - 2.5 s after the start: during the interpreter's start-up, the imports, the node's construction,
discovery, or its spin loop. Every node must exit 0 without a traceback.

ROUNDS graphs are started, SIGNAL_EVERY of the rounds with SIGTERM and the others with SIGINT
(each node gets ``N_SIGINT`` SIGINTs and ``N_SIGTERM`` SIGTERMs); up to CONCURRENT graphs run at
once, each on its own leased domain (they never see each other), which keeps the wall time of the
test well below that of one graph after the other.

A node that has not exited HANG_S after its signal is a failure (hung stop), named with its
output; this is a hang detector, not a speed requirement.
"""
from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from ffsm_graph import domains

# no reruns: a rare unclean stop is what this test is for; the pytest timeout covers 150 process
# starts on a loaded machine (measured 94 s at load average 12 on 2 cores)
pytestmark = [pytest.mark.ros, pytest.mark.flaky(reruns=0), pytest.mark.timeout(1200)]

N_SIGINT = 20               # per node (issue 15)
N_SIGTERM = 10              # per node
WINDOW_S = 2.5              # the signal comes at U(0, WINDOW_S) after the start
CONCURRENT = int(os.environ.get('FFSM_STOP_TEST_CONCURRENT', '4'))
HANG_S = 60.0
SEED = int(os.environ.get('FFSM_STOP_TEST_SEED', '15'))


@dataclass
class Round:
    index: int
    sig: int
    graph: object
    lease: object
    due: list = field(default_factory=list)       # [(t_monotonic, node)] not yet signalled
    sent: dict = field(default_factory=dict)      # node -> (t_monotonic, offset_s)


def _exits(graph) -> dict[str, int]:
    """node -> exit code, from the launcher's events (a node that exited: 'died' or 'finished')."""
    return {e.node: e.code for e in list(graph.events) if e.kind in ('died', 'finished', 'gave_up')}


def _signals() -> list[int]:
    n = N_SIGINT + N_SIGTERM
    sigs = [signal.SIGINT] * n
    every = n // N_SIGTERM if N_SIGTERM else 0
    k = 0
    for i in range(n):
        if every and i % every == every - 1 and k < N_SIGTERM:
            sigs[i] = signal.SIGTERM
            k += 1
    assert sigs.count(signal.SIGINT) == N_SIGINT and sigs.count(signal.SIGTERM) == N_SIGTERM
    return sigs


def test_stop_signal_at_random_moments_every_node_exits_0(tmp_path):
    from ffsm_graph.cmd_run import build_graph
    from ffsm_graph.launcher import Launcher
    from ffsm_graph.scenario import load_scenario, resolve_scenario

    scn = load_scenario(resolve_scenario('paper')).with_overrides(mode='lockstep', duration_s=5.0)
    rng = np.random.default_rng(SEED)
    todo = list(enumerate(_signals()))
    live: list[Round] = []
    results: list[tuple[int, str, int, float, int | None, list[str]]] = []   # round, node, sig, offset, code, out
    names: list[str] = []
    try:
        while todo or live:
            while todo and len(live) < CONCURRENT:
                i, sig = todo.pop(0)
                spec, recorder = build_graph(scn, tmp_path / f'bag{i}')
                spec = spec.with_node(recorder)
                names = [n.name for n in spec.nodes]
                lease = domains.acquire_domain(timeout=60.0)
                graph = Launcher(spec, domain=lease.id, wait_for_discovery=False, echo=False,
                                 grace_int=10.0, grace_term=5.0)
                try:
                    graph.start()
                except BaseException:
                    lease.release()
                    raise
                t0 = time.monotonic()
                r = Round(i, sig, graph, lease)
                r.due = sorted((t0 + float(rng.uniform(0.0, WINDOW_S)), n) for n in names)
                r.t0 = t0
                live.append(r)
            now = time.monotonic()
            for r in list(live):
                while r.due and r.due[0][0] <= now:
                    _, name = r.due.pop(0)
                    r.sent[name] = (now, now - r.t0)
                    r.graph.send_signal(name, r.sig)
                exits = _exits(r.graph)
                hung = [n for n, (ts, _) in r.sent.items() if n not in exits and now - ts > HANG_S]
                if (not r.due and all(n in exits for n in names)) or hung:
                    r.graph.stop()
                    r.lease.release()
                    exits = _exits(r.graph)
                    for n in names:
                        results.append((r.index, n, r.sig, r.sent.get(n, (0, -1))[1],
                                        exits.get(n) if n not in hung else None, r.graph.output(n)))
                    live.remove(r)
            time.sleep(0.01)
    finally:
        for r in live:
            r.graph.stop()
            r.lease.release()

    bad = []
    for i, n, sig, offset, code, out in results:
        tb = [ln for ln in out if 'Traceback' in ln]
        if code != 0 or tb:
            what = 'hung (no exit)' if code is None else f'exit {code}'
            bad.append(f'round {i} {n}: {signal.Signals(sig).name} {offset:.2f} s after start -> {what}'
                       + (' with a traceback' if tb else '') + '\n    ' + '\n    '.join(out[-15:]))
    per_node = {n: {s.name: sum(1 for _, m, sig, _, _, _ in results if m == n and sig == s)
                    for s in (signal.SIGINT, signal.SIGTERM)} for n in names}
    assert not bad, f'{len(bad)} unclean stop(s) of {len(results)}:\n' + '\n'.join(bad)
    for n in names:
        assert per_node[n] == {'SIGINT': N_SIGINT, 'SIGTERM': N_SIGTERM}, (n, per_node[n])
    offsets = [o for _, _, _, o, _, _ in results]
    # the moments cover the window (early start-up to a spinning node), not one instant
    assert min(offsets) < 0.3 * WINDOW_S and max(offsets) > 0.7 * WINDOW_S, (min(offsets), max(offsets))
