"""``report.md`` and ``plots/*.png`` of a campaign (pure; matplotlib with the Agg backend).

Plots: clearance histogram (with d_uf and 0 marked), success rate by obstacle count and by obstacle
speed band, detour vs needed deviation per encounter, CF max error vs outage length (marker per
noise level), and the distribution of per-scenario step-time p50 / p99.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ['write_report', 'num']


def num(x: Any) -> float:
    """A figure of a result JSON as a float: None / bool -> nan, 'inf' / '-inf' -> +-inf."""
    if isinstance(x, bool) or x is None:
        return math.nan
    if isinstance(x, (int, float)):
        return float(x)
    return {'inf': math.inf, '-inf': -math.inf}.get(x, math.nan)


def _fmt(x: Any, unit: str = '', scale: float = 1.0, nd: int = 3) -> str:
    v = num(x)
    if math.isnan(v):
        return 'n/a'
    if math.isinf(v):
        return 'never' if unit == ' s' else str(v)
    return f'{v * scale:.{nd}f}{unit}'


def _plots(out: Path, results: list[dict[str, Any]], d_uf: float) -> list[str]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    made = []
    rows = [r['row'] for r in results]
    ran = [r for r in rows if r['class'] in ('safe', 'below_d_uf', 'collision') and r.get('obstacles', 0) > 0]

    # clearance histogram
    cl = np.array([num(r['min_clearance_m']) for r in ran])
    cl = cl[np.isfinite(cl)]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if cl.size:
        ax.hist(cl, bins=30, color='tab:blue')
    ax.axvline(0.0, color='tab:red', lw=1, label='contact')
    ax.axvline(d_uf, color='tab:orange', lw=1, ls='--', label=f'd_uf = {d_uf} m')
    ax.set_xlabel('min clearance per scenario [m]')
    ax.set_ylabel('scenarios')
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / 'plots' / 'clearance_hist.png', dpi=100)
    plt.close(fig)
    made.append('clearance_hist.png')

    # success by obstacle count and speed band
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, key, bands, label in (
            (axs[0], 'obstacles', [(1, 1), (2, 2), (3, 3), (4, 20)], 'obstacles'),
            (axs[1], 'max_obstacle_speed', [(0.0, 0.2), (0.2, 0.35), (0.35, 0.6)], 'fastest obstacle [m/s]')):
        names, safe, below, coll = [], [], [], []
        for lo, hi in bands:
            sel = [r for r in ran if lo <= num(r.get(key)) <= hi] if key == 'obstacles' else \
                [r for r in ran if lo <= num(r.get(key)) < hi]
            names.append(f'{lo}' if lo == hi else f'{lo}-{hi}')
            k = max(1, len(sel))
            safe.append(sum(r['class'] == 'safe' for r in sel) / k)
            below.append(sum(r['class'] == 'below_d_uf' for r in sel) / k)
            coll.append(sum(r['class'] == 'collision' for r in sel) / k)
        x = np.arange(len(names))
        ax.bar(x, safe, color='tab:green', label='safe')
        ax.bar(x, below, bottom=safe, color='tab:orange', label='below d_uf')
        ax.bar(x, coll, bottom=np.add(safe, below), color='tab:red', label='collision')
        ax.set_xticks(x, names)
        ax.set_xlabel(label)
        ax.set_ylabel('share of scenarios')
    axs[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'plots' / 'success_by_obstacles.png', dpi=100)
    plt.close(fig)
    made.append('success_by_obstacles.png')

    # detour vs needed
    enc = [e for r in results if r['row'] in ran for e in r['detail'].get('encounters', []) if num(e['needed_m']) > 0]
    fig, ax = plt.subplots(figsize=(5, 4))
    if enc:
        nd = np.array([num(e['needed_m']) for e in enc])
        dt = np.array([num(e['detour_m']) for e in enc])
        ax.scatter(nd, dt, s=10)
        hi = float(max(nd.max(), 1e-3))
        ax.plot([0, hi], [0, hi], 'k--', lw=1, label='detour = needed')
        ax.plot([0, hi], [0, 1.5 * hi], 'k:', lw=1, label='1.5x')
        ax.legend(fontsize=8)
    ax.set_xlabel('needed deviation (twin arm inside r + d_uf) [m]')
    ax.set_ylabel('detour: max |EE - twin EE| [m]')
    fig.tight_layout()
    fig.savefig(out / 'plots' / 'detour_vs_needed.png', dpi=100)
    plt.close(fig)
    made.append('detour_vs_needed.png')

    # CF error vs outage length
    fig, ax = plt.subplots(figsize=(6, 3.5))
    positive = False
    for r in results:
        nz = num(r['row'].get('noise_std'))
        for o in r['detail'].get('outages', []):
            err = 1e3 * num(o['max_error_m'])
            positive |= bool(err > 0)
            ax.scatter(num(o['length_s']), err, s=10,
                       c='tab:blue' if not nz else 'tab:red', marker='o' if not nz else 'x')
    ax.scatter([], [], c='tab:blue', marker='o', label='no noise')
    ax.scatter([], [], c='tab:red', marker='x', label='pose noise')
    if positive:                        # a log axis needs a positive value (no outage: linear)
        ax.set_yscale('log')
    ax.set_xlabel('outage length [s]')
    ax.set_ylabel('max EE error during the outage [mm]')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'plots' / 'cf_error_vs_length.png', dpi=100)
    plt.close(fig)
    made.append('cf_error_vs_length.png')

    # step time distribution
    fig, ax = plt.subplots(figsize=(6, 3.5))
    p50 = np.array([num(r.get('step_ms_p50')) for r in rows])
    p99 = np.array([num(r.get('step_ms_p99')) for r in rows])
    for arr, lab in ((p50, 'p50'), (p99, 'p99')):
        arr = arr[np.isfinite(arr)]
        if arr.size:
            ax.hist(arr, bins=30, alpha=0.6, label=f'per-scenario {lab}')
    ax.axvline(10.0, color='tab:red', lw=1, label='period (10 ms)')
    ax.set_xlabel('controller step time [ms]')
    ax.set_ylabel('scenarios')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'plots' / 'step_time.png', dpi=100)
    plt.close(fig)
    made.append('step_time.png')
    return made


def write_report(out: Path, s: dict[str, Any], results: list[dict[str, Any]]) -> None:
    out = Path(out)
    (out / 'plots').mkdir(exist_ok=True)
    d_uf = 0.05
    plots = _plots(out, results, d_uf)
    L = [f'# Campaign {s.get("campaign", "")}', '',
         f'{s["scenarios"]} scenarios: ' + ', '.join(f'{k} {v}' for k, v in sorted(s['classes'].items())) + '.',
         '', '`unavoidable` = the feasibility screen (an obstacle starts within d_uf of a body, or passes within '
         'd_uf of the satellite base): reported, never in the success rate. `invalid` = the draw was refused by '
         'the scenario validation (reason in results.csv).', '',
         '## Safety', '',
         '| figure | value |', '|---|---|',
         f'| scenarios run (classes safe / below_d_uf / collision) | {s["ran"]} ({s["ran_with_obstacles"]} with obstacles) |',
         f'| collision scenarios | {s["collision_scenarios"]} |',
         f'| below d_uf (no contact) | {s["below_d_uf_scenarios"]} |',
         f'| collision rate, scenarios with obstacles | {_fmt(s["collision_rate_with_obstacles"], " %", 100, 1)} |',
         f'| worst clearance | {_fmt(s["worst_clearance_m"], " m")} |',
         f'| clearance p10 | {_fmt(s["clearance_p10_m"], " m")} |',
         f'| avoidability of the runs below d_uf | {", ".join(f"{k} {v}" for k, v in s["avoidability"].items()) or "none needed"} |',
         f'| max abs(tau) / limit | {_fmt(s["max_tau_ratio"])} |',
         f'| non-finite ticks | {s["non_finite_ticks"]} |', '',
         '## QP and time', '',
         '| figure | value |', '|---|---|',
         f'| steps | {s["steps"]} |',
         f'| QP status counts | {", ".join(f"{k} {v}" for k, v in sorted(s["qp_status"].items()))} |',
         f'| fallbacks by kind | {", ".join(f"{k} {v}" for k, v in sorted(s["fallbacks"].items())) or "none"} |',
         f'| scenarios with an iteration-cap stop | {s["scenarios_with_iteration_cap"]} |',
         f'| scenarios with a fallback | {s["scenarios_with_fallback"]} |',
         f'| step time p50 (median over scenarios) | {_fmt(s["step_ms_p50_median"], " ms", 1, 2)} |',
         f'| step time p99 (median / max over scenarios) | {_fmt(s["step_ms_p99_median"], " ms", 1, 2)} / '
         f'{_fmt(s["step_ms_p99_max"], " ms", 1, 2)} |',
         f'| scenarios with a median step over the 10 ms period | {s["scenarios_median_step_over_period"]} |', '',
         '## Tracking and detours', '',
         '| figure | value |', '|---|---|',
         f'| tracking RMS outside disturbances (median / p90 over scenarios) | {_fmt(s["tracking_rms_median_m"], " mm", 1e3)} / '
         f'{_fmt(s["tracking_rms_p90_m"], " mm", 1e3)} |',
         f'| encounters needing a deviation | {s["encounters_needing_deviation"]} |',
         f'| detour / needed (median / p90) | {_fmt(s["detour_ratio_median"], "", 1, 2)} / {_fmt(s["detour_ratio_p90"], "", 1, 2)} |',
         f'| detour, needed (medians) | {_fmt(s["detour_median_m"], " m")}, {_fmt(s["needed_median_m"], " m")} |',
         f'| back within 1 mm of the obstacle-free twin within 2 s after an encounter (of those with 2 s '
         f'before the next or the end, or back sooner) | {_fmt(s["avoid_recovery_within_2s"], " %", 100, 1)} of '
         f'{s.get("avoid_recovery_judged", "")} ({s.get("encounters", "")} encounters) |',
         f'| ... the error itself back under 1 mm within 2 s | {_fmt(s.get("avoid_recovery_within_2s_abs"), " %", 100, 1)} |']
    if s.get('yardstick_encounters'):
        L += [f'| run\'s max deviation / the optimiser\'s minimum over the same 3 s window (median / p90; '
              f'{s["yardstick_encounters"]} encounters, no motion found for {s["yardstick_none"]}) | '
              f'{_fmt(s["yardstick_ratio_median"], "", 1, 2)} / {_fmt(s["yardstick_ratio_p90"], "", 1, 2)} |',
              f'| ... the run\'s detour over the whole encounter and 2 s after / the same minimum (median / p90) | '
              f'{_fmt(s.get("yardstick_whole_ratio_median"), "", 1, 2)} / {_fmt(s.get("yardstick_whole_ratio_p90"), "", 1, 2)} |',
              f'| run\'s deviation, optimiser\'s minimum (medians) | {_fmt(s["detour_window_median_m"], " m")}, '
              f'{_fmt(s["yardstick_median_m"], " m")} |']
    L += ['',
         '## Communication failures', '',
         f'{s["cf_outages"]} detected outages ({s.get("cf_ongoing_at_end", 0)} still on when the run ended), '
         f'{s["cf_unrecovered"]} not back within 10 mm of the dropout-free twin run before the next outage or the '
         f'end ({s.get("cf_unrecovered_abs", "")} not back under 10 mm absolute; '
         f'{s.get("cf_outages_cut", "")} with less than 2 s before the next outage or the end). '
         f'{s.get("cf_outages_untrackable", "")} lie where the dropout-free twin run (the same scenario with '
         'the link up throughout, obstacles kept) is itself more than 10 mm off during the outage or the 2 s '
         f'after (a reference the arm cannot follow under its torque limit, or an avoidance). The tables use the {s.get("cf_outages_in_tables", "")} outages that '
         'began with the arm tracking (error under 5 mm over the 0.5 s before), on a reference the twin follows, '
         f'and had no obstacle encounter during them or the 2 s after ({s.get("cf_outages_with_encounter", "")} '
         'had one): the others measure the torque limit or an avoidance, not the predictor.', '',
         '| outage length [s] | outages | max error median / p90 / max [mm] | recovery p50 / p90 / max [s] | unrecovered |',
         '|---|---|---|---|---|']
    for b in s['cf_by_length']:
        L.append(f'| {b["length_s"][0]}-{b["length_s"][1]} | {b["outages"]} | {_fmt(b["max_error_median_m"], "", 1e3, 1)} / '
                 f'{_fmt(b["max_error_p90_m"], "", 1e3, 1)} / {_fmt(b["max_error_max_m"], "", 1e3, 1)} | '
                 f'{_fmt(b["recovery_p50_s"], "", 1, 2)} / {_fmt(b["recovery_p90_s"], "", 1, 2)} / '
                 f'{_fmt(b.get("recovery_max_s"), "", 1, 2)} | {b["unrecovered"]} |')
    if any(b['outages'] for b in s.get('cf_all_by_length') or []):
        L += ['', 'Every outage, whatever the arm was doing, judged against the dropout-free twin: the outage\'s own '
              'error (the max over the outage of the error beyond the twin\'s) and the recovery (back within 10 mm '
              'of the twin for good up to the next outage, encounter or the end; "censored": not back, with less '
              'than 2 s to look at):', '',
              '| outage length [s] | outages | own error median / p90 / max [mm] | recovery p50 / p90 / max [s] | '
              'unrecovered (censored) |', '|---|---|---|---|---|']
        for b in s['cf_all_by_length']:
            L.append(f'| {b["length_s"][0]}-{b["length_s"][1]} | {b["outages"]} | {_fmt(b["excess_median_m"], "", 1e3, 1)} / '
                     f'{_fmt(b["excess_p90_m"], "", 1e3, 1)} / {_fmt(b["excess_max_m"], "", 1e3, 1)} | '
                     f'{_fmt(b["recovery_p50_s"], "", 1, 2)} / {_fmt(b["recovery_p90_s"], "", 1, 2)} / '
                     f'{_fmt(b["recovery_max_s"], "", 1, 2)} | {b["unrecovered"]} ({b["censored"]}) |')
    L += ['', 'By pose noise std [m] (max error median / max [mm] per length band):', '']
    for nz, tab in s['cf_by_length_noise'].items():
        if not any(b['outages'] for b in tab):
            continue
        L.append(f'- noise {nz}: ' + '; '.join(
            f'{b["length_s"][0]}-{b["length_s"][1]} s: {b["outages"]} outages, '
            f'{_fmt(b["max_error_median_m"], "", 1e3, 1)} / {_fmt(b["max_error_max_m"], "", 1e3, 1)}'
            for b in tab if b['outages']))
    fam = s.get('cf_by_family_noise') or {}
    if any(b['outages'] for tab in fam.values() for b in tab):
        L += ['', 'By reference family and pose noise std [m] (max error median / max [mm], recovery p90 [s], '
              'unrecovered per length band):', '']
        for key, tab in fam.items():
            if any(b['outages'] for b in tab):
                L.append(f'- {key}: ' + '; '.join(
                    f'{b["length_s"][0]}-{b["length_s"][1]} s: {b["outages"]} outages, '
                    f'{_fmt(b["max_error_median_m"], "", 1e3, 1)} / {_fmt(b["max_error_max_m"], "", 1e3, 1)}, '
                    f'{_fmt(b["recovery_p90_s"], "", 1, 2)}, {b["unrecovered"]}' for b in tab if b['outages']))
    L += ['', '## Worst scenarios', '', '| scenario | class | min clearance [m] | body | avoidability | file |',
          '|---|---|---|---|---|---|']
    for w in s['worst']:
        L.append(f'| {w["name"]} | {w["class"]} | {_fmt(w["min_clearance_m"])} | {w["body"]} | {w["avoidability"]} | '
                 f'`{w["scenario"]}` |')
    if s['errors']:
        L += ['', '## Errors', ''] + [f'- {e["name"]}: {e["reason"]}' for e in s['errors']]
    L += ['', '## Plots', ''] + [f'![{p}](plots/{p})' for p in plots]
    L += ['', 'Reproduce one scenario: `./ffsm run <DIR>/scenarios/<name>.yaml --out runs/<name>`.', '']
    (out / 'report.md').write_text('\n'.join(L))
