"""``./ffsm bench [--json FILE] [--quick] [--no-peer] [--no-graph] [--markdown FILE]``.

Runs :func:`ffsm_bench.bench.run_benchmarks`, prints the tables, writes the JSON and regenerates
BENCHMARKS.md from that JSON. The process re-executes itself once with the BLAS/OpenMP thread
counts pinned to 1 so every figure is single-threaded (numpy reads them only at import).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_THREAD_VARS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')
_MARK = 'FFSM_BENCH_PINNED'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--json', metavar='FILE', default=None,
                   help='where to write the JSON figures (default: BENCHMARKS.json at the repository root, '
                        'or bench-quick.json in the current directory with --quick)')
    p.add_argument('--quick', action='store_true', help='short variant, under a minute (fewer steps, short peer run)')
    p.add_argument('--no-peer', action='store_true', help='skip the CasADi + IPOPT peer')
    p.add_argument('--no-graph', action='store_true', help='skip the node-graph figures (lockstep, realtime)')
    p.add_argument('--no-profile', action='store_true', help='skip the cProfile of the controller step')
    p.add_argument('--markdown', metavar='FILE', default=None,
                   help='BENCHMARKS.md to regenerate (default: BENCHMARKS.md at the repository root for a full '
                        'run; not written for --quick unless given)')
    p.add_argument('--from-json', metavar='FILE', default=None,
                   help='do not measure: re-render the tables and the markdown from an existing JSON')


def _pin_threads(argv: list[str]) -> None:
    """Re-exec with single-threaded BLAS/OpenMP (numpy may already be imported in this process)."""
    if os.environ.get(_MARK) == '1':
        return
    env = dict(os.environ)
    for k in _THREAD_VARS:
        env.setdefault(k, '1')
    env[_MARK] = '1'
    os.execve(sys.executable, [sys.executable, '-m', 'ffsm_graph.cli', 'bench', *argv], env)


def _argv_of(args: argparse.Namespace) -> list[str]:
    out = []
    if args.json:
        out += ['--json', args.json]
    if args.quick:
        out.append('--quick')
    if args.no_peer:
        out.append('--no-peer')
    if args.no_graph:
        out.append('--no-graph')
    if args.no_profile:
        out.append('--no-profile')
    if args.markdown:
        out += ['--markdown', args.markdown]
    return out


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    from ffsm_bench import bench
    if args.from_json:
        res = json.loads(Path(args.from_json).read_text())
        print(bench.format_report(res))
        if args.markdown:
            Path(args.markdown).write_text(bench.render_markdown(res, args.from_json))
            _log(f'ffsm bench: wrote {args.markdown}')
        return 0
    argv = _argv_of(args)
    if not getattr(args, 'no_exec', False):
        _pin_threads(argv)
    command = './ffsm bench' + (' ' + ' '.join(argv) if argv else '')
    opts = bench.BenchOptions.for_mode(args.quick, peer=not args.no_peer, graph=not args.no_graph,
                                       profile=not args.no_profile)
    _log(f'ffsm bench: {"quick" if args.quick else "full"} run'
         + ('' if args.quick else ' (several minutes: the IPOPT peer runs two laps at ~65 ms per step)'))
    res = bench.run_benchmarks(opts, log=_log, command=command)
    json_path = Path(args.json or ('bench-quick.json' if args.quick else ROOT / 'BENCHMARKS.json'))
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(res, indent=1, allow_nan=False) + '\n')
    print(bench.format_report(res))
    _log(f'ffsm bench: wrote {json_path}')
    md = args.markdown or (None if args.quick else str(ROOT / 'BENCHMARKS.md'))
    if md:
        try:
            shown = str(json_path.resolve().relative_to(ROOT))
        except ValueError:
            shown = str(json_path)
        Path(md).write_text(bench.render_markdown(res, shown))
        _log(f'ffsm bench: wrote {md}')
    failed = [k for k in ('plant', 'controller', 'closed_loop', 'peer')
              if str(res.get(k, {}).get('reason', '')).startswith('error')]
    return 1 if failed else 0
