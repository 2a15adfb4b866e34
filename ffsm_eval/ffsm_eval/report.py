"""Metrics as a readable table and as one Markdown report that embeds the plots."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

__all__ = ['metrics_rows', 'format_table', 'write_report']


def _mm(v: Any) -> str:
    return '-' if v is None else f'{1000 * v:.2f} mm'


def _num(v: Any, fmt: str = '{:.3f}') -> str:
    return '-' if v is None else fmt.format(v)


def metrics_rows(m: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(label, value) pairs of the headline metrics, units included."""
    solve = m.get('solve_ms') or {}
    pred = m.get('predictor') or {}
    rows = [
        ('run (sim time)', f'{_num(m.get("t_start_s"), "{:.2f}")} .. {_num(m.get("t_end_s"), "{:.2f}")} s, '
                           f'{m.get("samples") or 0} samples'),
        ('RMS error (Eq. 26)', _mm(m.get('rms_error_m'))),
        ('max error', _mm(m.get('max_error_m'))),
        (f'RMS error after {m.get("settle_s")} s', _mm(m.get('settled_rms_error_m'))),
        ('RMS error, second lap', _mm(m.get('second_lap_rms_error_m'))),
        ('CF events', str(len(m.get('cf_events') or []))),
        ('min clearance', '-' if m.get('min_clearance_m') is None else
         f'{m["min_clearance_m"]:.3f} m at t = {m["min_clearance_time_s"]:.2f} s'),
        ('collisions', _num(m.get('collisions'), '{}')),
        ('time at a torque limit', '-' if m.get('torque_saturation_fraction') is None else
         f'{100 * m["torque_saturation_fraction"]:.1f} %'),
        ('solve time median / p99 / max', '-' if not solve else
         f'{solve["median"]:.2f} / {solve["p99"]:.2f} / {solve["max"]:.2f} ms'),
        ('control steps', _num(m.get('control_steps'), '{}')),
        ('missed periods', _num(m.get('missed_periods'), '{}')),
        ('fallbacks', _num(m.get('fallbacks'), '{}')
         + (' (' + ', '.join(f'{k}: {v}' for k, v in (m.get('fallback_codes') or {}).items()) + ')'
            if m.get('fallback_codes') else '')),
        ('steps on the predicted reference', '-' if not pred else
         f'{pred["steps"]} ({100 * (pred["fraction"] or 0):.1f} %)'),
    ]
    return rows


def format_table(m: Mapping[str, Any]) -> str:
    """Plain-text table for the terminal."""
    rows = metrics_rows(m)
    w = max(len(k) for k, _ in rows)
    lines = [f'{k:<{w}}  {v}' for k, v in rows]
    for i, ev in enumerate(m.get('cf_events') or []):
        lines.append(f'{"  CF " + str(i + 1):<{w}}  {ev["start_s"]:.2f} .. {ev["end_s"]:.2f} s '
                     f'({ev["duration_s"]:.2f} s), max error {_mm(ev["max_error_m"])}'
                     + (f', detected after {1000 * ev["detection_delay_s"]:.0f} ms'
                        if ev.get('detection_delay_s') is not None else ''))
    for ob in m.get('obstacles') or []:
        lines.append(f'{"  obstacle " + str(ob["id"]):<{w}}  min clearance {ob["min_clearance_m"]:.3f} m '
                     f'({ob["body"]}) at t = {ob["time_s"]:.2f} s')
    for i, ev in enumerate(m.get('avoidance_events') or []):
        lines.append(f'{"  T" + str(i + 1):<{w}}  {ev["time_s"]:.2f} s (avoidance {ev["start_s"]:.2f} .. '
                     f'{ev["end_s"]:.2f} s, obstacle {ev["obstacle_id"]}, clearance {ev["min_clearance_m"]:.3f} m)')
    return '\n'.join(lines)


_CAPTIONS = {
    'fig4_x': 'Figure 4: tracking along X (reference dashed; CF windows shaded; T1, T2 = obstacle avoidance).',
    'fig5_y': 'Figure 5: tracking along Y.',
    'fig6_error': 'Figure 6: tracking error e(t) of Eq. (26), CF windows shaded.',
    'fig7_xy': 'Figure 7: path in the X-Y plane with the reference circle, the obstacle and the arm at T1, T2.',
    'torques': 'Applied joint torques and their limits.',
    'clearance': 'Clearance between the arm (base and links) and each obstacle, with d_uf and d_if.',
    'solve_time': 'Controller solve time per step.',
}


def write_report(m: Mapping[str, Any], plots: Mapping[str, Path], path: Path | str, *,
                 title: str = 'ffsm-nmpc run report', bag: str | None = None) -> Path:
    """Write a Markdown report (metrics table + events + the plots, linked relative to the report)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = [f'# {title}', '']
    if bag:
        out += [f'Bag: `{bag}`', '']
    out += ['| metric | value |', '|---|---|']
    out += [f'| {k} | {v} |' for k, v in metrics_rows(m)]
    if m.get('cf_events'):
        out += ['', '## Communication failures', '', '| # | start [s] | end [s] | duration [s] | max error | '
                'detected after |', '|---|---|---|---|---|---|']
        for i, ev in enumerate(m['cf_events']):
            d = ev.get('detection_delay_s')
            out.append(f'| {i + 1} | {ev["start_s"]:.2f} | {ev["end_s"]:.2f} | {ev["duration_s"]:.2f} | '
                       f'{_mm(ev["max_error_m"])} | {"-" if d is None else f"{1000 * d:.0f} ms"} |')
    if m.get('obstacles'):
        out += ['', '## Obstacles', '', '| id | min clearance [m] | at t [s] | nearest body |', '|---|---|---|---|']
        for ob in m['obstacles']:
            out.append(f'| {ob["id"]} | {ob["min_clearance_m"]:.3f} | {ob["time_s"]:.2f} | {ob["body"]} |')
    if m.get('avoidance_events'):
        out += ['', '| instant | t [s] | interval [s] | obstacle | clearance [m] |', '|---|---|---|---|---|']
        for i, ev in enumerate(m['avoidance_events']):
            out.append(f'| T{i + 1} | {ev["time_s"]:.2f} | {ev["start_s"]:.2f} .. {ev["end_s"]:.2f} | '
                       f'{ev["obstacle_id"]} | {ev["min_clearance_m"]:.3f} |')
    if plots:
        out += ['', '## Figures', '']
        for name, p in plots.items():
            rel = os.path.relpath(Path(p).resolve(), path.parent.resolve())
            out += [f'![{name}]({rel})', '', f'*{_CAPTIONS.get(name, name)}*', '']
    path.write_text('\n'.join(out) + '\n')
    return path
