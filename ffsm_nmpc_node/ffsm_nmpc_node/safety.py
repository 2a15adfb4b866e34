"""The safety filter of the fallback path: the torque nearest a desired joint acceleration that
respects the torque limits, the first-step velocity-damper rows and, when braking, never adds
energy.

Pure module (numpy + OSQP, no rclpy). When the horizon QP of ``mpc.NmpcController`` fails (OSQP
iteration limit with a large residual, infeasibility, non-finite data) the controller falls back to
a desired acceleration ``u_des`` -- the shifted previous plan, zero acceleration, or a brake -- and
this module turns it into the applied torque. Per joint clipping of ``H u_des + c`` is not enough:
with a coupled ``H`` and large Coriolis terms the clipped torque can accelerate the joints it was
meant to stop, and it ignores the obstacles. Instead, with ``tau = H u + c`` (Eq. 3):

    minimise    (u - u_des)^T H (u - u_des) + w1 sum(s) + w2 |s|^2      (kinetic-energy metric)
    subject to  -tau_max <= tau <= tau_max                              (Eq. 18)
                G u + s >= b,  s >= 0                                   (first-step dampers, Eq. 21)
                theta_dot^T tau <= 0                                    (brake only: d KE / dt <= 0)

solved over ``(tau, s)``, where the metric is ``(tau - tau_des)^T H^-1 (tau - tau_des)``. The
damper rows are slacked (the problem is always feasible: ``tau = 0`` satisfies the box and the
power row) with an exact-penalty weight, so they hold whenever the torque limits allow. For the
reduced free-floating dynamics the joint torques are the only external work, ``d KE / dt =
theta_dot^T tau``, so the power row makes the brake dissipative whatever the coupling.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import osqp
from scipy import sparse

__all__ = ['SafeInput', 'filter_input']


class SafeInput(NamedTuple):
    """Result of :func:`filter_input`: ``tau`` (n,) [N m], ``u`` (n,) [rad/s^2] with ``H u + c = tau``,
    ``max_violation`` [row units] the largest damper slack left, ``ok`` whether OSQP solved it
    (if not, ``tau`` is the clipped desired torque, made dissipative when braking)."""
    tau: np.ndarray
    u: np.ndarray
    max_violation: float
    ok: bool


def filter_input(u_des, H, c, tau_max, G=None, b=None, brake_rates=None,
                 slack_weight: float = 1.0e6, slack_quadratic: float = 1.0e3) -> SafeInput:
    """The safe torque nearest ``u_des``.

    Parameters
    ----------
    u_des : (n,) desired joint acceleration [rad/s^2].
    H, c : (n, n), (n,) reduced inertia and bias at the current state (``tau = H u + c``).
    tau_max : (n,) torque limits [N m].
    G, b : (r, n), (r,) damper rows ``G u >= b`` of the next state (None or r = 0: no obstacle).
    brake_rates : (n,) the joint rates ``theta_dot`` [rad/s] when braking: adds
        ``theta_dot^T tau <= 0``; None: no power row.
    slack_weight, slack_quadratic : linear [1/row unit] and quadratic penalties of a damper slack.
    """
    u_des = np.asarray(u_des, float)
    H = np.asarray(H, float)
    c = np.asarray(c, float)
    tmax = np.broadcast_to(np.asarray(tau_max, float), u_des.shape)
    n = u_des.size
    G = np.zeros((0, n)) if G is None else np.asarray(G, float).reshape(-1, n)
    b = np.zeros(0) if b is None else np.asarray(b, float).reshape(-1)
    keep = np.isfinite(b) & np.all(np.isfinite(G), axis=1)
    G, b = G[keep], b[keep]
    r = G.shape[0]
    tau_des = H @ u_des + c
    if not (np.all(np.isfinite(tau_des)) and np.all(np.isfinite(H))):
        return _plain(np.zeros(n), H, c, tmax, brake_rates)
    try:
        Hinv = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return _plain(tau_des, H, c, tmax, brake_rates)
    Hinv = 0.5 * (Hinv + Hinv.T)
    # variables z = [tau (n), s (r)]; the cost scaled by the metric's size keeps OSQP well scaled
    scale = 1.0 / max(float(np.max(np.abs(Hinv))), 1e-12)
    P = np.zeros((n + r, n + r))
    P[:n, :n] = scale * Hinv
    P[n:, n:] = slack_quadratic * np.eye(r)
    q = np.concatenate([-scale * Hinv @ tau_des, np.full(r, slack_weight)])
    # rows: tau box; dampers G H^-1 (tau - c) + s >= b; s >= 0; power
    GH = G @ Hinv
    rows = [np.hstack([np.eye(n), np.zeros((n, r))]),
            np.hstack([GH, np.eye(r)]),
            np.hstack([np.zeros((r, n)), np.eye(r)])]
    lo = [-tmax, b + GH @ c, np.zeros(r)]
    hi = [tmax.copy(), np.full(r, np.inf), np.full(r, np.inf)]
    if brake_rates is not None:
        w = np.asarray(brake_rates, float).reshape(n)
        if np.all(np.isfinite(w)) and np.any(w != 0):
            rows.append(np.concatenate([w / np.linalg.norm(w), np.zeros(r)])[None, :])
            lo.append([-np.inf])
            hi.append([0.0])
    A = np.vstack(rows)
    solver = osqp.OSQP()
    solver.setup(P=sparse.csc_matrix(np.triu(P)), q=q, A=sparse.csc_matrix(A),
                 l=np.concatenate(lo), u=np.concatenate(hi), verbose=False, eps_abs=1e-9,
                 eps_rel=1e-9, max_iter=20000, polishing=False, warm_starting=False)
    res = solver.solve(raise_error=False)
    z = res.x
    if z is None or not np.all(np.isfinite(z)) or res.info.status not in ('solved', 'solved inaccurate'):
        return _plain(tau_des, H, c, tmax, brake_rates)
    tau = np.clip(z[:n], -tmax, tmax)
    if brake_rates is not None and float(np.dot(brake_rates, tau)) > 0.0:
        tau = _dissipative(tau, np.asarray(brake_rates, float), tmax)
    u = np.linalg.solve(H, tau - c)
    viol = float(np.max(b - G @ u)) if r else 0.0
    return SafeInput(tau, u, max(viol, 0.0), True)


def _dissipative(tau: np.ndarray, rates: np.ndarray, tmax: np.ndarray) -> np.ndarray:
    """A torque in the box that does not add energy: ``tau`` without its component along ``rates``
    (clipped to the box), or, if that still adds energy, joint damping ``-tau_max sat(rates / |rates|)``
    (each term of ``rates^T tau`` is then <= 0)."""
    ww = float(rates @ rates)
    if ww == 0.0:
        return tau
    out = np.clip(tau - max(float(rates @ tau), 0.0) / ww * rates, -tmax, tmax)
    if float(rates @ out) <= 0.0:
        return out
    return -tmax * np.clip(rates / np.sqrt(ww), -1.0, 1.0)


def _plain(tau_des, H, c, tmax, brake_rates) -> SafeInput:
    tau = np.clip(np.where(np.isfinite(tau_des), tau_des, 0.0), -tmax, tmax)
    if brake_rates is not None and np.all(np.isfinite(brake_rates)) and float(np.dot(brake_rates, tau)) > 0.0:
        tau = _dissipative(tau, np.asarray(brake_rates, float), tmax)
    try:
        u = np.linalg.solve(H, tau - c)
    except np.linalg.LinAlgError:
        u = np.zeros_like(tau)
    if not np.all(np.isfinite(u)):
        u = np.zeros_like(tau)
    return SafeInput(tau, u, float('nan'), False)
