"""``./ffsm eval DIR [--json FILE] [--plots DIR] [--report FILE]``: metrics table, JSON, PNGs, report.

DIR is a bag directory (holds metadata.yaml) or a run directory of ``./ffsm run`` (holds ``bag/``
and ``scenario.yaml``). The scenario next to the bag (``scenario.yaml`` in DIR, or in the bag's
parent) supplies the model, the torque limits, d_uf / d_if, the settling time and the lap period;
command-line options override it; without a scenario the defaults are ``default_model()``, no torque
limit, no damper distances, settle 2 s and a 2 pi s lap.

``--plots DIR`` writes the PNGs and, unless ``--report`` says otherwise, ``DIR/report.md``.
No rclpy is imported.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ['add_arguments', 'main', 'resolve_bag', 'eval_kwargs_from_scenario', 'evaluate_run', 'write_outputs']


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('dir', help='bag directory, or a run directory holding bag/')
    parser.add_argument('--json', metavar='FILE', help='write the metrics as JSON')
    parser.add_argument('--plots', metavar='DIR', help='write the PNG figures (and report.md) here')
    parser.add_argument('--report', metavar='FILE', help='write the Markdown report here')
    parser.add_argument('--settle', type=float, help='settling time excluded from the settled RMS [s]')
    parser.add_argument('--period', type=float, help='reference period for the second-lap RMS [s]; 0 = none')
    parser.add_argument('--tau-max', type=float, nargs='+', help='torque limit(s) [N m]')
    parser.add_argument('--d-uf', type=float, help='unsafe distance d_uf [m]')
    parser.add_argument('--d-if', type=float, help='influence distance d_if [m]')


def resolve_bag(path: Path) -> tuple[Path, Path | None]:
    """(bag directory, scenario.yaml or None) for a bag or run directory."""
    path = Path(path)
    if (path / 'bag').is_dir() and not (path / 'metadata.yaml').exists():
        bag = path / 'bag'
    else:
        bag = path
    for cand in (bag / 'scenario.yaml', bag.parent / 'scenario.yaml'):
        if cand.exists():
            return bag, cand
    return bag, None


def eval_kwargs_from_scenario(scn: Any) -> dict[str, Any]:
    """evaluate()/analyse() keyword arguments from a ``ffsm_graph.scenario.Scenario``."""
    from ffsm_model.model import model_from_dict
    kw: dict[str, Any] = {}
    model = model_from_dict(scn.plant_model) if scn.model else None   # the true (plant) geometry
    kw['model'] = model
    ctl = scn.controller or {}
    if ctl.get('tau_max') is not None:
        tau = list(ctl['tau_max']) if isinstance(ctl['tau_max'], (list, tuple)) else [ctl['tau_max']]
        n = model.n if model is not None else 2
        kw['tau_max'] = tau * n if len(tau) == 1 else tau
    for key in ('d_uf', 'd_if'):
        if ctl.get(key) is not None:
            kw[key] = float(ctl[key])
    ev = scn.evaluation or {}
    if ev.get('settle_s') is not None:
        kw['settle_s'] = float(ev['settle_s'])
    try:
        period = float(scn.lap_period_s())
        kw['period_s'] = period if period > 0 else None
    except Exception:  # noqa: BLE001 - keep the default
        pass
    return kw


def _scenario_kwargs(path: Path | None) -> tuple[dict[str, Any], str]:
    if path is None:
        return {}, 'no scenario.yaml: default model and evaluation settings'
    try:
        from ffsm_graph.scenario import load_scenario
        return eval_kwargs_from_scenario(load_scenario(path)), f'settings from {path}'
    except Exception as exc:  # noqa: BLE001 - evaluate anyway, say why the scenario was not used
        return {}, f'could not use {path} ({exc}); default model and settings'


def write_outputs(analysis: Any, *, json_path: Path | None = None, plots_dir: Path | None = None,
                  report_path: Path | None = None, bag: str | None = None, title: str | None = None) -> dict:
    """Write the JSON, the PNGs and the report as requested; returns {'json','plots','report'} paths."""
    from ffsm_eval.report import write_report
    out: dict[str, Any] = {}
    if json_path is not None:
        json_path = Path(json_path)
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(analysis.metrics, indent=2) + '\n')
        out['json'] = json_path
    plots: dict[str, Path] = {}
    if plots_dir is not None:
        from ffsm_eval.plots import make_plots
        plots = make_plots(analysis, plots_dir)
        out['plots'] = plots
        if report_path is None:
            report_path = Path(plots_dir) / 'report.md'
    if report_path is not None:
        out['report'] = write_report(analysis.metrics, plots, report_path, bag=bag,
                                     title=title or 'ffsm-nmpc run report')
    return out


def evaluate_run(out_dir: Path | str, scn: Any = None, *, echo: bool = True) -> dict[str, Any]:
    """Evaluate ``out_dir/bag`` of a ``./ffsm run`` and write ``metrics.json``, ``plots/*.png`` and
    ``report.md`` into ``out_dir``. ``scn`` (a Scenario) supplies the settings; None = read
    ``out_dir/scenario.yaml`` if present. Returns the metrics."""
    from ffsm_eval.evaluation import analyse, load_run
    from ffsm_eval.report import format_table
    out_dir = Path(out_dir)
    bag, scn_path = resolve_bag(out_dir)
    kw = eval_kwargs_from_scenario(scn) if scn is not None else _scenario_kwargs(scn_path)[0]
    model = kw.pop('model', None)
    analysis = analyse(load_run(bag, model=model), **kw)
    name = getattr(scn, 'name', None) or out_dir.name
    write_outputs(analysis, json_path=out_dir / 'metrics.json', plots_dir=out_dir / 'plots',
                  report_path=out_dir / 'report.md', bag=str(bag), title=f'ffsm-nmpc run report: {name}')
    if echo:
        print(format_table(analysis.metrics))
        print(f'metrics: {out_dir / "metrics.json"}\nreport:  {out_dir / "report.md"}')
    return analysis.metrics


def main(args: argparse.Namespace) -> int:
    from ffsm_eval.evaluation import analyse, load_run
    from ffsm_eval.report import format_table
    bag, scn_path = resolve_bag(Path(args.dir))
    if not (bag / 'metadata.yaml').exists():
        hint = f' (if its recorder was killed: ./ffsm bag reindex {bag})' if any(bag.glob('*.mcap')) else ''
        print(f'ffsm eval: error: {bag} is not a bag directory{hint}', file=sys.stderr)
        return 1
    kw, where = _scenario_kwargs(scn_path)
    if args.settle is not None:
        kw['settle_s'] = args.settle
    if args.period is not None:
        kw['period_s'] = args.period if args.period > 0 else None
    if args.tau_max is not None:
        kw['tau_max'] = args.tau_max
    if args.d_uf is not None:
        kw['d_uf'] = args.d_uf
    if args.d_if is not None:
        kw['d_if'] = args.d_if
    model = kw.pop('model', None)
    print(f'ffsm eval: {bag} ({where})', file=sys.stderr)
    try:
        analysis = analyse(load_run(bag, model=model), **kw)
    except Exception as exc:  # noqa: BLE001 - a broken bag is a user error, not a traceback
        print(f'ffsm eval: error: cannot evaluate {bag}: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    print(format_table(analysis.metrics))
    written = write_outputs(analysis, json_path=Path(args.json) if args.json else None,
                            plots_dir=Path(args.plots) if args.plots else None,
                            report_path=Path(args.report) if args.report else None, bag=str(bag))
    for key in ('json', 'report'):
        if key in written:
            print(f'{key}: {written[key]}', file=sys.stderr)
    if 'plots' in written:
        print(f'plots: {", ".join(str(p) for p in written["plots"].values())}', file=sys.stderr)
    return 0
