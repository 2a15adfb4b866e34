"""``./ffsm demo``: the paper scenario in lockstep, recorded, evaluated; prints the headline figures.

    ./ffsm demo [--scenario paper] [--out bags/demo] [--duration S]

Writes the bag, ``metrics.json``, ``report.md`` and ``plots/`` under ``--out`` (default
``bags/demo-<scenario>``; an existing demo output there is replaced) and prints where they are.
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from ffsm_model.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--scenario', default='paper', help='shipped scenario name or YAML path (default: paper)')
    p.add_argument('--out', help='output directory (default: bags/demo-<scenario>)')
    p.add_argument('--duration', type=float, help='override run.duration_s [s]')
    p.add_argument('--domain', type=int, help='ROS_DOMAIN_ID (default: a free one)')
    p.add_argument('--verbose', action='store_true', help="echo the nodes' log lines")


def headline(metrics: dict) -> list[str]:
    """The few figures a user looks at first."""
    def mm(v):
        return 'n/a' if v is None else f'{v * 1000:.3f} mm'
    lines = [f'tracking error RMS {mm(metrics.get("rms_error_m"))}, max {mm(metrics.get("max_error_m"))}',
             f'second lap RMS {mm(metrics.get("second_lap_rms_error_m"))}, '
             f'settled RMS {mm(metrics.get("settled_rms_error_m"))}']
    for i, ev in enumerate(metrics.get('cf_events') or []):
        lines.append(f'CF {i + 1}: {ev["start_s"]:.2f}-{ev["end_s"]:.2f} s, max error {mm(ev.get("max_error_m"))}')
    mc = metrics.get('min_clearance_m')
    lines.append(f'min clearance {"n/a (no obstacle)" if mc is None else f"{mc * 1000:.1f} mm"}, '
                 f'collisions {metrics.get("collisions")}, torque at limit '
                 f'{100 * (metrics.get("torque_saturation_fraction") or 0):.1f} % of the time')
    s = metrics.get('solve_ms') or {}
    if s:
        lines.append(f'solve time median {s.get("median", float("nan")):.3f} ms, p99 {s.get("p99", float("nan")):.3f} ms, '
                     f'max {s.get("max", float("nan")):.3f} ms; fallbacks {metrics.get("fallbacks")}, '
                     f'missed periods {metrics.get("missed_periods")}')
    return lines


def main(args: argparse.Namespace) -> int:
    from ffsm_graph.cmd_run import run_scenario
    from ffsm_graph.scenario import load_scenario, resolve_scenario
    try:
        scn = load_scenario(resolve_scenario(args.scenario)).with_overrides(mode='lockstep',
                                                                          duration_s=args.duration)
    except ConfigError as exc:
        print(f'ffsm demo: error: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else ROOT / 'bags' / f'demo-{scn.name}'
    if out.exists() and (out / 'scenario.yaml').exists():
        shutil.rmtree(out)          # a previous demo's output
    try:
        res = run_scenario(scn, out, domain=args.domain, echo=args.verbose)
    except ConfigError as exc:
        print(f'ffsm demo: error: {exc}', file=sys.stderr)
        return 2
    m = res.get('metrics')
    print()
    print(f'ffsm demo: {scn.name}: simulated {res["sim_time_s"]:.2f} s in {res["wall_s"]:.1f} s wall')
    if m:
        for line in headline(m):
            print('  ' + line)
    print(f'  bag:     {res["bag_dir"]}')
    if m:
        print(f'  metrics: {out / "metrics.json"}')
        print(f'  report:  {out / "report.md"}  (plots in {out / "plots"})')
    return int(res['code'])
