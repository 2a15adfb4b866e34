"""PNG figures of an evaluated run (matplotlib, Agg backend, headless).

``make_plots(analysis, out_dir) -> {name: path}`` writes the paper's Figures 4-7 and three
diagnostics:

- ``fig4_x.png``  x(t) of the end effector and the reference (Fig. 4), ``fig5_y.png`` y(t) (Fig. 5):
  CF windows shaded, obstacle-avoidance instants T1, T2 ... marked.
- ``fig6_error.png``  e(t) of Eq. (26) with the CF windows shaded (Fig. 6).
- ``fig7_xy.png``  x-y path with the reference circle, the obstacle(s) and the arm at T1, T2 (Fig. 7).
- ``torques.png`` applied joint torques with the limits, ``clearance.png`` clearance per obstacle
  with d_uf and d_if, ``solve_time.png`` controller solve time over the run and its histogram.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ['make_plots']

_CF_COLOR = '#d62728'
_OA_COLOR = '#2ca02c'
_REF_STYLE = dict(color='k', ls='--', lw=1.2)
_EE_STYLE = dict(color='#1f77b4', lw=1.6)


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _mark_events(ax: Any, a: Any, label: bool = True) -> None:
    for i, (s, e) in enumerate(a.cf_windows):
        ax.axvspan(s, e, color=_CF_COLOR, alpha=0.15, lw=0, label='CF (leader lost)' if i == 0 and label else None)
        ax.text((s + e) / 2, 1.0, f'CF {i + 1}', transform=ax.get_xaxis_transform(), ha='center', va='bottom',
                color=_CF_COLOR, fontsize=9)
    for i, t in enumerate(a.avoidance_times):
        ax.axvline(t, color=_OA_COLOR, ls=':', lw=1.5, label='obstacle avoidance' if i == 0 and label else None)
        ax.text(t, 1.0, f'T{i + 1}', transform=ax.get_xaxis_transform(), ha='center', va='bottom',
                color=_OA_COLOR, fontsize=9, fontweight='bold')


def _time_axis(ax: Any) -> None:
    ax.set_xlabel('t [s]')
    ax.grid(True, alpha=0.3)


def _axis_fig(plt: Any, a: Any, k: int, name: str, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.plot(a.t, a.ref_xy[:, k], label=f'{name}$_r$ (reference)', **_REF_STYLE)
    ax.plot(a.t, a.ee_xy[:, k], label=f'{name} (end effector)', **_EE_STYLE)
    _mark_events(ax, a)
    ax.set_ylabel(f'{name} [m]')
    _time_axis(ax)
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.2), fontsize=8, ncol=4, frameon=False)
    fig.suptitle(f'Tracking along the {name.upper()} axis', y=0.99)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _arm(ax: Any, a: Any, k: int, color: str, label: str | None) -> None:
    from ffsm_model.model import base_corners, joint_positions
    q = a.run.q[k]
    c = base_corners(a.run.model, q)
    ax.fill(c[:, 0], c[:, 1], facecolor='none', edgecolor=color, lw=1.0, alpha=0.8)
    j = joint_positions(a.run.model, q)
    ax.plot(j[:, 0], j[:, 1], '-o', color=color, lw=1.5, ms=3, alpha=0.8, label=label)


def make_plots(a: Any, out_dir: Path | str) -> dict[str, Path]:
    """Write the PNGs for ``a`` (an ``evaluation.Analysis``) into ``out_dir``; returns name -> path.
    Figures whose data is missing from the bag are skipped."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    run = a.run

    if a.t.size:
        for k, name, fn in ((0, 'x', 'fig4_x.png'), (1, 'y', 'fig5_y.png')):
            _axis_fig(plt, a, k, name, out / fn)
            paths[fn[:-4]] = out / fn

        fig, ax = plt.subplots(figsize=(8, 3.6))
        ax.plot(a.t, a.error, color='#9467bd', lw=1.4, label='e(t), Eq. (26)')
        _mark_events(ax, a)
        ax.set_ylabel('tracking error e [m]')
        ax.set_ylim(bottom=0)
        _time_axis(ax)
        ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.2), fontsize=8, ncol=3, frameon=False)
        rms = a.metrics.get('rms_error_m')
        fig.suptitle('Tracking error' + (f' (RMS {rms * 1000:.1f} mm)' if rms is not None else ''), y=0.99)
        fig.tight_layout()
        fig.savefig(out / 'fig6_error.png', dpi=120)
        plt.close(fig)
        paths['fig6_error'] = out / 'fig6_error.png'

        fig, ax = plt.subplots(figsize=(6.4, 6.4))
        gt = run.gt
        ax.plot(gt['x_m'], gt['y_m'], label='reference', **_REF_STYLE)
        ax.plot(a.ee_xy[:, 0], a.ee_xy[:, 1], label='end effector', **_EE_STYLE)
        ax.plot(a.ee_xy[0, 0], a.ee_xy[0, 1], 'o', color=_EE_STYLE['color'], ms=5)
        ax.annotate('start', a.ee_xy[0], textcoords='offset points', xytext=(6, -10), fontsize=8)
        colors = ['#ff7f0e', '#8c564b', '#e377c2', '#17becf']
        for i, t_i in enumerate(a.avoidance_times):
            col = colors[i % len(colors)]
            for oid, ob in run.obstacles.items():
                if not (ob['t'][0] - 1e-9 <= t_i <= ob['t'][-1] + 1e-9):
                    continue
                cx, cy, r = (np.interp(t_i, ob['t'], ob[key]) for key in ('x', 'y', 'radius'))
                ax.add_patch(plt.Circle((cx, cy), r, color=col, alpha=0.35))
                ax.annotate(f'obstacle {oid}\nat T{i + 1}', (cx, cy), ha='center', va='center', fontsize=8)
            if run.state_t.size:
                k = int(np.argmin(np.abs(run.state_t - t_i)))
                _arm(ax, a, k, col, f'arm at T{i + 1} = {t_i:.2f} s')
            e_k = int(np.argmin(np.abs(a.t - t_i)))
            ax.plot(*a.ee_xy[e_k], '*', color=col, ms=10)
        if not a.avoidance_times:
            for oid, ob in run.obstacles.items():
                ax.plot(ob['x'], ob['y'], ':', color='#ff7f0e', lw=1, label=f'obstacle {oid} centre path')
        for s, e in a.cf_windows:
            sel = (a.t >= s) & (a.t <= e)
            ax.plot(a.ee_xy[sel, 0], a.ee_xy[sel, 1], color=_CF_COLOR, lw=2.2, alpha=0.8,
                    label='during CF' if s == a.cf_windows[0][0] else None)
        ax.set_aspect('equal', adjustable='datalim')
        ax.set_xlabel('x [m]')
        ax.set_ylabel('y [m]')
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper right', fontsize=7)
        ax.set_title('End-effector path in the X-Y plane')
        fig.tight_layout()
        fig.savefig(out / 'fig7_xy.png', dpi=120)
        plt.close(fig)
        paths['fig7_xy'] = out / 'fig7_xy.png'

    if run.effort.size:
        n = run.effort.shape[1]
        fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n + 0.6), sharex=True, squeeze=False)
        for i in range(n):
            ax = axes[i, 0]
            ax.plot(run.state_t, run.effort[:, i], lw=1.2, label=f'tau_{i + 1} applied')
            if a.tau_max is not None:
                for sgn in (1, -1):
                    ax.axhline(sgn * a.tau_max[i], color='r', ls='--', lw=1,
                               label='limit' if sgn == 1 else None)
            _mark_events(ax, a, label=False)
            ax.set_ylabel(f'tau_{i + 1} [N m]')
            ax.grid(True, alpha=0.3)
            ax.legend(loc='upper right', fontsize=8)
        axes[-1, 0].set_xlabel('t [s]')
        sat = a.metrics.get('torque_saturation_fraction')
        fig.suptitle('Joint torques' + (f' (at a limit {100 * sat:.1f} % of the time)' if sat is not None else ''))
        fig.tight_layout()
        fig.savefig(out / 'torques.png', dpi=120)
        plt.close(fig)
        paths['torques'] = out / 'torques.png'

    if a.clearance:
        fig, ax = plt.subplots(figsize=(8, 3.6))
        top = 0.0
        for oid, cl in sorted(a.clearance.items()):
            ax.plot(run.state_t, cl, lw=1.4, label=f'obstacle {oid}')
            if np.any(np.isfinite(cl)):
                top = max(top, float(np.nanmax(cl)))
        if a.d_if is not None:
            ax.axhline(a.d_if, color='#ff7f0e', ls='--', lw=1, label=f'd_if = {a.d_if:g} m')
        if a.d_uf is not None:
            ax.axhline(a.d_uf, color='r', ls='--', lw=1, label=f'd_uf = {a.d_uf:g} m')
        ax.axhline(0.0, color='k', lw=0.8)
        _mark_events(ax, a, label=False)
        cap = max(3.0 * (a.d_if or 0.0), 1.0)
        ax.set_ylim(min(-0.05, float(a.metrics.get('min_clearance_m') or 0.0) - 0.05), min(top, cap) + 0.05)
        ax.set_ylabel('clearance [m]')
        _time_axis(ax)
        ax.legend(loc='upper right', fontsize=8)
        mc = a.metrics.get('min_clearance_m')
        fig.suptitle('Clearance arm-obstacle' + (f' (min {mc:.3f} m)' if mc is not None else ''), y=0.99)
        fig.tight_layout()
        fig.savefig(out / 'clearance.png', dpi=120)
        plt.close(fig)
        paths['clearance'] = out / 'clearance.png'

    if 'solve_ms' in run.step and run.step['solve_ms'].size:
        st, sm = run.step['t_s'], run.step['solve_ms']
        fig, (ax, axh) = plt.subplots(1, 2, figsize=(9, 3.4), gridspec_kw={'width_ratios': [3, 1]})
        ax.plot(st, sm, '.', ms=2, color='#1f77b4')
        stats = a.metrics.get('solve_ms') or {}
        for key, col in (('median', 'g'), ('p99', 'r')):
            if stats.get(key) is not None:
                ax.axhline(stats[key], color=col, ls='--', lw=1, label=f'{key} {stats[key]:.2f} ms')
        _mark_events(ax, a, label=False)
        ax.set_ylabel('solve time [ms]')
        _time_axis(ax)
        ax.legend(loc='upper right', fontsize=8)
        finite = sm[np.isfinite(sm)]
        axh.hist(finite, bins=40, orientation='horizontal', color='#1f77b4', alpha=0.7)
        axh.set_xlabel('steps')
        axh.set_ylim(ax.get_ylim())
        axh.grid(True, alpha=0.3)
        fig.suptitle('Controller solve time')
        fig.tight_layout()
        fig.savefig(out / 'solve_time.png', dpi=120)
        plt.close(fig)
        paths['solve_time'] = out / 'solve_time.png'
    return paths
