"""The NMPC controller core (Section 4): one QP per control step, solved by OSQP (pure, no rclpy).

    ctrl = NmpcController(model, config)
    res = ctrl.step(t, q, qd, reference, obstacles)      # reference (Np, 2), obstacles (m, 5)
    plant.step(res.tau)

Formulation (docs/controller.md has the derivation):

- joint-space model: exact ZOH double integrator (Eq. 11), ``x = [theta, theta_dot]``, ``u =
  theta_ddot``, condensed over Np with inputs held after Nc (Eq. 12, ``condensed.py``);
- output: the EE position in ``world``, ``y = R(psi0) g(theta)`` about the fixed system CoM, with
  the base attitude integrated along the horizon from zero angular momentum (``psi0_dot =
  a(theta) theta_dot``, trapezoidal rule);
- real-time iteration: the previous optimal plan, shifted by one step, is the nominal trajectory;
  the output, its sensitivity (including d psi0 / d x along the horizon), H, c and the damper
  data are evaluated at every nominal point, the QP of Eq. (17) is solved once for ``dU``;
- decision vector ``z = [dU (Nc n), s (n_damper_rows)]``; constraints, in this row order:
  torque ``tau_min <= H_j u_j + c_j <= tau_max`` (j < Nc, then every ``torque_stride``-th step of
  the held input and the last step, ``_Layout.tau_steps``), joint-position and joint-rate
  bounds of the joints that have finite ones (Eq. 20), velocity dampers (Eq. 21) with one slack
  each, slack >= 0;
- output torque ``tau = H(x_k) u_k + c(x_k)``, clamped to the limits.

``STATUS_CODES`` / ``FALLBACK_CODES`` / ``PREDICTOR_CODES`` are the integer codes of the
``status`` / ``fallback`` / ``predictor`` columns of ``/nmpc/step_info``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from ffsm_model.model import FfsmModel
from ffsm_nmpc_node.barycentric import BarycentricModel, perp
from ffsm_nmpc_node.condensed import condense
from ffsm_nmpc_node.config import NmpcConfig
from ffsm_nmpc_node.dampers import BodyClearance, clearances, rotate
from ffsm_nmpc_node.predictor import PREDICTOR_CODES
from ffsm_nmpc_node.safety import filter_input

__all__ = ['NmpcController', 'StepResult', 'STATUS_CODES', 'FALLBACK_CODES', 'PREDICTOR_CODES',
           'MODE_CODES', 'step_info_labels', 'step_info_row', 'shape_reference']

STATUS_CODES = {
    'solved': 0,               # OSQP solved to tolerance
    'solved_inaccurate': 1,    # accepted
    'max_iter_reached': 2,     # accepted if the iterate is primal feasible to 1e-3, else fallback
    'time_limit_reached': 3,   # same rule
    'primal_infeasible': 4,    # fallback (cannot happen by design: every damper row is slacked)
    'dual_infeasible': 5,      # fallback
    'non_finite': 6,           # non-finite data or solution: fallback
    'other_failure': 7,        # any other OSQP status: fallback
}
FALLBACK_CODES = {'none': 0, 'shifted_plan': 1, 'zero_accel': 2, 'brake': 3, 'qp_iterate': 4}
MODE_CODES = {'track': 0, 'brake': 1}

_OSQP_STATUS = {
    'solved': 'solved', 'solved inaccurate': 'solved_inaccurate',
    'maximum iterations reached': 'max_iter_reached', 'run time limit reached': 'time_limit_reached',
    'primal infeasible': 'primal_infeasible', 'primal infeasible inaccurate': 'primal_infeasible',
    'dual infeasible': 'dual_infeasible', 'dual infeasible inaccurate': 'dual_infeasible',
}
_INF = np.inf
# Measured for the parameters held_torque_weight (config): pure loop, at-cap steps on the review
# scenario s01 (torque-saturated catch-up): 1e4 -> 242, 1e2 -> 26, 1 -> 13 (the diagonal-only torque
# pattern before had 0 there, but solved a problem without the coupling of H); stopping_activation:
# low_torque_brake (tau_max 3) min clearance -0.100 -> +0.188 m, paper unchanged (clearance 0.083 m,
# blocked peak error 272 mm); stopping_decel_share 0.5: the paper detour grew (392 mm), fallbacks 9 -> 71.
_BRAKE_FLOOR = 0.05    # [m/s^2] lower bound of the torque-limited deceleration


@dataclass
class StepResult:
    """One control step (fields of ``/nmpc/step_info``).

    tau : (n,) commanded torque [N m], finite, within the limits.
    u : (n,) joint acceleration of the plan at the current step [rad/s^2].
    status : STATUS_CODES value of the QP; fallback : FALLBACK_CODES value.
    solve_time_s : OSQP solve (+ update) time [s]; step_time_s : the whole step [s].
    iterations : OSQP iterations; osqp_status : OSQP's own status_val.
    active_dampers : damper rows switched on in the QP.
    min_predicted_clearance : smallest linearised clearance over the horizon [m] (inf: no obstacle).
    clamped : whether tau had to be clamped; predicted_ee : (Np, 2) [m].
    mode : MODE_CODES value (``brake`` = safe stop).
    max_slack : largest damper slack [m/s]; shaped_points : horizon points of the reference moved
    by :func:`shape_reference`.
    """
    tau: np.ndarray
    u: np.ndarray
    status: int
    fallback: int
    solve_time_s: float
    iterations: int
    active_dampers: int
    min_predicted_clearance: float
    clamped: bool
    predicted_ee: np.ndarray
    osqp_status: int = 0
    step_time_s: float = 0.0
    mode: int = 0
    max_slack: float = 0.0
    shaped_points: int = 0


def step_info_labels(n: int) -> list[str]:
    """Column labels of ``/nmpc/step_info`` (docs/ARCHITECTURE.md)."""
    return (['t_s', 'solve_ms', 'step_ms', 'iterations', 'osqp_status', 'status', 'fallback',
             'lambda_cf', 'predictor', 'cond_number', 'active_dampers', 'min_pred_clearance_m',
             'clamped'] + [f'tau_{i + 1}' for i in range(n)] + [f'u_{i + 1}' for i in range(n)])


def step_info_row(t: float, res: StepResult, lambda_cf: float = 0.0,
                  predictor: int = PREDICTOR_CODES['none'], cond_number: float = math.nan) -> list[float]:
    """One ``/nmpc/step_info`` row, in the order of :func:`step_info_labels`."""
    return ([float(t), 1e3 * res.solve_time_s, 1e3 * res.step_time_s, float(res.iterations),
             float(res.osqp_status), float(res.status), float(res.fallback), float(lambda_cf),
             float(predictor), float(cond_number), float(res.active_dampers),
             float(res.min_predicted_clearance), float(res.clamped)]
            + [float(v) for v in res.tau] + [float(v) for v in res.u])


def shape_reference(R: np.ndarray, obs: np.ndarray, ee: np.ndarray, shoulder: np.ndarray, h: float,
                    clearance: float) -> tuple[np.ndarray, int]:
    """Move the reference points that lie inside an inflated obstacle disc onto its boundary.

    Parameters
    ----------
    R : (Np, 2) EE reference at the horizon steps j = 1..Np [m], ``world``.
    obs : (m, 5) obstacles ``[x, y, vx, vy, radius]`` now; at step j the centre is ``p + j h v``.
    ee, shoulder : (2,) current EE and joint-1 positions [m] (choose the side of the detour).
    h : step [s]; clearance : the shaped points keep this from the disc, ``rho = radius + clearance``.

    Returns ``(R_shaped, moved)``: (Np, 2) [m] and the (Np,) bool mask of the points moved.

    Each point inside ``|r_j - c_j| < rho`` is pushed along one direction ``s`` per obstacle until it
    reaches the circle: ``r_j + lam s``, ``lam >= 0``. ``s`` points from the obstacle towards the
    shoulder: the detour is on the arm's side, so the links stay between the base and the obstacle
    and never have to sweep across it. A reference chord through the disc is mapped continuously onto
    the arc on that side (entry and exit points unchanged); a reference heading straight at the
    shoulder waits on the near boundary until the obstacle moves. If the EE is already beyond the
    obstacle (seen from the shoulder), pulling it back through would be a trap, so ``s`` is sideways
    (perpendicular to the shoulder direction, on the EE's side) instead. Tracking then never pulls
    the arm into the obstacle: the damper rows are slack at the optimum (no degenerate multipliers)
    and there is no local minimum behind the obstacle. Two passes handle overlapping discs.
    """
    R = np.array(R, float)
    Np = R.shape[0]
    tj = h * np.arange(1, Np + 1)
    moved = np.zeros(Np, bool)
    for _ in range(2):
        for o in obs:
            rho = float(o[4]) + clearance
            cj = o[None, 0:2] + tj[:, None] * o[None, 2:4]
            rel = R - cj
            inside = np.einsum('ij,ij->i', rel, rel) < rho * rho
            if not inside.any():
                continue
            b = shoulder - o[0:2]
            nb = float(np.hypot(*b))
            bu = b / nb if nb > 1e-9 else np.array([1.0, 0.0])
            e0 = ee - o[0:2]
            s = bu
            if e0 @ bu < 0.0:
                pe = e0 - (e0 @ bu) * bu
                s = pe if np.hypot(*pe) > 1e-9 else np.array([-bu[1], bu[0]])
                s = s / np.hypot(*s)
            ri = rel[inside]
            b_ = ri @ s
            lam = -b_ + np.sqrt(np.maximum(b_ * b_ - np.einsum('ij,ij->i', ri, ri) + rho * rho, 0.0))
            R[inside] = cj[inside] + ri + lam[:, None] * s[None, :]
            moved |= inside
    return R, moved


@dataclass
class _Layout:
    """Index ranges of the decision vector and of the constraint rows."""
    n_du: int
    n_s: int
    rows_tau: slice
    rows_bounds: slice
    rows_damp: slice
    rows_slack: slice
    n_rows: int
    bound_state_idx: np.ndarray      # indices into the stacked state (Np*2n) of bounded entries
    damp_steps: np.ndarray           # horizon steps j (1..Np) that carry damper rows
    n_bodies: int
    n_obs: int
    tau_steps: np.ndarray            # horizon steps j (0..Np-1) that carry torque rows
    held_tau_rows: np.ndarray        # torque rows of the held input (steps j >= Nc): soft
    nz: int                          # decision vector length n_du + n_s + len(held_tau_rows)


class NmpcController:
    """NMPC with velocity dampers for the planar FFSM (see module docstring).

    Parameters
    ----------
    model : FfsmModel     the controller's model (the plant may differ).
    config : NmpcConfig
    """

    def __init__(self, model: FfsmModel, config: NmpcConfig | None = None) -> None:
        self.model = model
        self.config = c = config or NmpcConfig()
        self.n = n = model.n
        self.bm = BarycentricModel(model)
        tau_max, th_min, th_max, thd_max = c.joint_limits(n)
        self.tau_max = np.array(tau_max)
        self.th_min, self.th_max = np.array(th_min), np.array(th_max)
        self.thd_max = np.array(thd_max)
        self.cm = condense(n, c.h, c.Np, c.Nc)
        Np, Nc = c.Np, c.Nc
        self._Phi, self._Ups, self._Th = self.cm.flat()            # full state (Np*2n, .)
        self._Psi = self.cm.Psi.reshape(Np * n, Nc * n)             # inputs u_0..u_{Np-1}
        # bounded state entries (finite bounds only: continuous joints add no rows)
        lo = np.concatenate([self.th_min, -self.thd_max])
        hi = np.concatenate([self.th_max, self.thd_max])
        finite = np.isfinite(lo) | np.isfinite(hi)
        idx = np.flatnonzero(np.tile(finite, Np))
        self._bound_lo = np.tile(lo, Np)[idx]
        self._bound_hi = np.tile(hi, Np)[idx]
        # damper rows at every step 1..Nc (the states the free inputs move one by one), then every
        # damper_stride-th step of the held input and the last step: like the torque rows, the rows
        # of consecutive held-input steps are nearly parallel, and a near-degenerate active set of
        # them is what keeps ADMM at its iteration cap (docs/controller.md, "Damper rows")
        damp_steps = np.unique(np.concatenate([np.arange(1, min(Nc, Np) + 1),
                                               np.arange(Nc, Np + 1, c.damper_stride), [Np]]))
        n_bodies = n + 1
        n_damp = c.max_obstacles * n_bodies * len(damp_steps)
        tau_steps = np.unique(np.concatenate([np.arange(min(Nc, Np)),
                                              np.arange(Nc - 1, Np, c.torque_stride), [Np - 1]]))
        n_du = Nc * n
        r0 = 0
        rows_tau = slice(r0, r0 + len(tau_steps) * n); r0 += len(tau_steps) * n
        rows_bounds = slice(r0, r0 + len(idx)); r0 += len(idx)
        rows_damp = slice(r0, r0 + n_damp); r0 += n_damp
        rows_slack = slice(r0, r0 + n_damp); r0 += n_damp
        # the held input u_{Nc-1} meets the torque box at several later steps with other H_j, c_j:
        # those rows can contradict each other (fast joints: large c_j), which made the whole QP
        # primal infeasible; each gets a free torque error e (l <= H_j u + c_j - e <= u) with a
        # quadratic cost held_torque_weight e^2 (a predicted torque, only u_0 is applied)
        held = rows_tau.start + np.flatnonzero(np.repeat(tau_steps >= Nc, n))
        self.L = _Layout(n_du, n_damp, rows_tau, rows_bounds, rows_damp, rows_slack, r0, idx,
                         damp_steps, n_bodies, c.max_obstacles, tau_steps, held,
                         n_du + n_damp + len(held))
        # per-step constants (the same values the step used to rebuild each time)
        jj = np.arange(1, Np + 1)
        self._jj = jj
        self._wmask = np.where(jj[:, None] > jj[None, :], c.h,
                               np.where(jj[:, None] == jj[None, :], 0.5 * c.h, 0.0))[:, :, None]
        self._tmax_rows = np.tile(self.tau_max, len(tau_steps))
        self._T_eye = c.T * np.eye(n_du)
        self._psi0_zero = np.zeros(Np + 1)
        self._build_patterns()
        self._setup_solver()
        self.reset()

    # ------------------------------------------------------------------ setup
    def _build_patterns(self) -> None:
        L, c, n = self.L, self.config, self.n
        nz = L.nz
        Amask = np.zeros((L.n_rows, nz), bool)
        # The QP is solved in the absolute inputs U = [u_0 .. u_{Nc-1}] (better conditioned for
        # ADMM than the increments): dU = D U - w, w = [u(k-1), 0, ..]. Everything is built in dU
        # (Eq. 12-21) and mapped with D.
        Dm = np.eye(L.n_du) - np.eye(L.n_du, k=-n)
        self._D = Dm
        # torque rows: tau_j = H_j U_{min(j, Nc-1)} + c_j, the whole (n x n) block (H couples the
        # joints: a diagonal-only pattern would silently drop H's off-diagonal terms when the
        # values are written into the fixed CSC pattern)
        nt = len(L.tau_steps)
        Psi_t = self.cm.Psi[L.tau_steps].reshape(nt * n, L.n_du)
        self._Psi_t = Psi_t
        PsiD = Psi_t @ Dm
        blk = np.abs(PsiD).reshape(nt, n, c.Nc, n).max(axis=(1, 3)) > 0.5        # (nt, Nc)
        Amask[L.rows_tau, :L.n_du] = np.repeat(np.repeat(blk, n, axis=0), n, axis=1)
        Th = self._Th
        ThD = Th @ Dm
        Amask[L.rows_bounds, :L.n_du] = np.abs(ThD[L.bound_state_idx]) > 1e-15
        # damper rows: the state at step j depends on du_i, i < min(j, Nc); plus the own slack
        nd = len(L.damp_steps)
        for k, j in enumerate(L.damp_steps):
            cols = min(j, c.Nc) * n
            for r in range(L.n_obs * L.n_bodies):
                row = L.rows_damp.start + r * nd + k
                Amask[row, :cols] = True
        ds = np.arange(L.n_s)
        Amask[L.rows_damp.start + ds, L.n_du + ds] = True
        Amask[L.rows_slack.start + ds, L.n_du + ds] = True
        Pmask = np.zeros((nz, nz), bool)
        Pmask[:L.n_du, :L.n_du] = np.triu(np.ones((L.n_du, L.n_du), bool))
        Pmask[L.n_du + ds, L.n_du + ds] = True
        de = L.n_du + L.n_s + np.arange(len(L.held_tau_rows))
        Amask[L.held_tau_rows, de] = True
        Pmask[de, de] = True
        self._held_cols = de
        self._Amask, self._Pmask = Amask, Pmask
        A = sp.csc_matrix(Amask.astype(float))
        A.sort_indices()
        self._A_rows = A.indices.copy()
        self._A_cols = np.repeat(np.arange(nz), np.diff(A.indptr))
        P = sp.csc_matrix(Pmask.astype(float))
        P.sort_indices()
        self._P_rows = P.indices.copy()
        self._P_cols = np.repeat(np.arange(nz), np.diff(P.indptr))
        self._A_pattern, self._P_pattern = A, P
        # constant parts of the dense A
        self._A_dense = np.zeros((L.n_rows, nz))
        self._A_dense[L.rows_bounds, :L.n_du] = Th[L.bound_state_idx]   # dU-space (mapped per step)
        self._A_dense[L.rows_damp.start + ds, L.n_du + ds] = 1.0
        self._A_dense[L.rows_slack.start + ds, L.n_du + ds] = 1.0
        self._A_dense[L.held_tau_rows, self._held_cols] = -1.0
        self._A_u = self._A_dense.copy()
        # the reduced QP: the same without the damper and slack rows and the slacks, solved while no
        # damper row is active (the same minimiser: an inactive row is free, its slack's cost is
        # quadratic only, so every slack is 0); its KKT system is about half the size
        ck = np.concatenate([np.arange(L.n_du), L.n_du + L.n_s + np.arange(len(L.held_tau_rows))])
        rk = np.arange(L.rows_bounds.stop)               # torque and bound rows come first
        self._red_cols, self._red_rows = ck, rk
        Ar = sp.csc_matrix(Amask[np.ix_(rk, ck)].astype(float))
        Ar.sort_indices()
        Pr = sp.csc_matrix(Pmask[np.ix_(ck, ck)].astype(float))
        Pr.sort_indices()
        # flat indices into the full dense matrices, column-major like the CSC data
        self._Ar_flat = rk[Ar.indices] * nz + ck[np.repeat(np.arange(ck.size), np.diff(Ar.indptr))]
        self._Pr_flat = ck[Pr.indices] * nz + ck[np.repeat(np.arange(ck.size), np.diff(Pr.indptr))]
        self._Ar_pattern, self._Pr_pattern = Ar, Pr

    def _setup_solver(self) -> None:
        c, L = self.config, self.L
        nz = L.nz
        P = self._P_pattern.copy()
        P.data = np.where(self._P_rows == self._P_cols, 1.0, 0.0)
        A = self._A_pattern.copy()
        A.data = self._A_dense[self._A_rows, self._A_cols] + 0.0
        l = np.full(L.n_rows, -_INF)
        u = np.full(L.n_rows, _INF)
        self._solver = osqp.OSQP()
        kw: dict[str, Any] = dict(verbose=False, eps_abs=c.osqp_eps_abs, eps_rel=c.osqp_eps_rel,
                                  max_iter=c.osqp_max_iter, rho=c.osqp_rho, warm_starting=True,
                                  polishing=c.osqp_polish, adaptive_rho=True,
                                  adaptive_rho_interval=c.osqp_adaptive_rho_interval,
                                  check_termination=c.osqp_check_termination)
        if c.osqp_time_limit > 0:
            kw['time_limit'] = c.osqp_time_limit
        self._solver.setup(P=P, q=np.zeros(nz), A=A, l=l, u=u, **kw)
        self._solver_red = None
        if L.n_s:
            ck, rk = self._red_cols, self._red_rows
            Pr = self._Pr_pattern.copy()
            Pr.data = np.where(self._Pr_flat // nz == self._Pr_flat % nz, 1.0, 0.0)
            Ar = self._Ar_pattern.copy()
            Ar.data = self._A_dense.ravel()[self._Ar_flat] + 0.0
            self._solver_red = osqp.OSQP()
            self._solver_red.setup(P=Pr, q=np.zeros(ck.size), A=Ar, l=l[rk], u=u[rk], **kw)

    def reset(self) -> None:
        """Forget the plan and the counters (a new run)."""
        L = self.L
        self._dU = np.zeros(L.n_du)           # plan increments of the last step
        self._u_prev = np.zeros(self.n)       # u applied at the last step
        self._plan_valid = False
        self._plan_U: np.ndarray | None = None
        self._plan_shift = 0
        self._safe_steps = 0
        self._y = None
        self.counters = {'steps': 0, 'fallback_shifted_plan': 0, 'fallback_zero_accel': 0,
                         'fallback_brake': 0, 'clamped': 0, 'qp_failed': 0, 'non_finite_input': 0,
                         'max_iter_accepted': 0, 'fallback_qp_iterate': 0}
        self.last_qp: dict[str, np.ndarray] | None = None
        self.record_qp = False     # keep the QP data of the last step in last_qp (tests, debugging)

    # ------------------------------------------------------------------ the step
    def step(self, t: float, q, qd, reference, obstacles=None, mode: str = 'track') -> StepResult:
        """One control step.

        Parameters
        ----------
        t : float [s] time of the state (unused by the math; kept for the record).
        q, qd : (3+n,) full configuration and velocity [m, rad], [m/s, rad/s].
        reference : (Np, 2) EE reference r(k+1..k+Np) in ``world`` [m] (ignored in brake mode).
        obstacles : (m, 5) ``[x, y, vx, vy, radius]`` at time t [m, m/s]; None or empty: none.
        mode : ``'track'`` or ``'brake'`` (safe stop: drive the joint rates to zero).
        """
        t_start = time.perf_counter()
        c, L, n = self.config, self.L, self.n
        self.counters['steps'] += 1
        q = np.asarray(q, float).reshape(-1)
        qd = np.asarray(qd, float).reshape(-1)
        R = None if mode == 'brake' else np.asarray(reference, float).reshape(c.Np, 2)
        obs = np.zeros((0, 5)) if obstacles is None else np.asarray(obstacles, float).reshape(-1, 5)
        if not (np.isfinite(q).all() and np.isfinite(qd).all()
                and (R is None or np.isfinite(R).all()) and np.isfinite(obs).all()):
            self.counters['non_finite_input'] += 1
            return self._fallback(q, qd, t_start, STATUS_CODES['non_finite'], 0, 0)
        theta, theta_dot, psi = q[3:], qd[3:], q[2]
        x0 = np.concatenate([theta, theta_dot])
        # ---- nominal: the shifted plan
        dU_nom = np.zeros(L.n_du)
        if self._plan_valid:
            dU_nom[:-n] = self._dU[n:]
        u_prev = self._u_prev
        Xall = np.empty((c.Np + 1, 2 * n))                        # states 0..Np
        Xall[0] = x0
        Xall[1:] = (self._Phi @ x0 + self._Ups @ u_prev + self._Th @ dU_nom).reshape(c.Np, 2 * n)
        th_all, thd_all = Xall[:, :n], Xall[:, n:]
        if not c.relinearize:
            th_eval, thd_eval = np.broadcast_to(theta, th_all.shape), np.broadcast_to(theta_dot, thd_all.shape)
        else:
            th_eval, thd_eval = th_all, thd_all
        ev = self.bm.evaluate(th_eval, thd_eval, self._psi0_zero, dynamics=True, da=True)
        a, da = ev['a'], ev['da']                                 # (Np+1, n), (Np+1, n, n)
        # psi along the horizon (trapezoid of psi_dot = a . theta_dot) and its sensitivity
        rate = np.einsum('ji,ji->j', a, thd_all)                  # (Np+1,)
        psi_all = np.empty(c.Np + 1)
        psi_all[0] = 0.0
        np.cumsum(0.5 * c.h * (rate[:-1] + rate[1:]), out=psi_all[1:])
        psi_all += psi
        if not c.relinearize:
            psi_all = np.full(c.Np + 1, psi)
        # r_i = d rate_i / d x_i = [da_i^T theta_dot_i, a_i]   (2n,) for i = 1..Np
        r_vec = np.empty((c.Np, 2 * n))
        np.einsum('jim,ji->jm', da[1:], thd_all[1:], out=r_vec[:, :n])
        r_vec[:, n:] = a[1:]
        jj = self._jj
        Dpsi = self._wmask * r_vec[None, :, :]                    # (Np, Np, 2n): d psi_j / d x_i
        if not c.relinearize:
            Dpsi = np.zeros_like(Dpsi)
        # EE at the nominal points, rotated by psi_j; offset = measured base position vs CoM model
        pts0 = ev['points']                                       # psi0 = 0 frame
        offset = q[0:2] - rotate(psi, pts0[0, 0])
        ee = rotate(psi_all[:, None], pts0[:, -1:, :])[:, 0] + offset          # (Np+1, 2)
        dee = rotate(psi_all[:, None], np.swapaxes(ev['dpoints'][:, -1], -1, -2))   # (Np+1, n, 2)
        dee = np.swapaxes(dee, -1, -2)                            # (Np+1, 2, n)
        if not c.relinearize:
            # frozen Jacobian at the current state: y_j = y_0 + J_g0 (theta_j - theta_0)
            Jg0 = dee[0] + perp(ee[0] - offset)[:, None] * a[0][None, :]
            Y_nom = ee[0] + (th_all[1:] - theta) @ Jg0.T
            Cy = np.zeros((c.Np, 2, c.Np, 2 * n))
            Cy[jj - 1, :, jj - 1, :n] = Jg0
        else:
            Y_nom = ee[1:]
            Cy = perp(ee[1:] - offset)[:, :, None, None] * Dpsi[:, None, :, :]   # (Np, 2, Np, 2n)
            Cy[jj - 1, :, jj - 1, :n] += dee[1:]
        shaped = np.zeros(c.Np, bool)
        if R is not None and c.ref_shaping and obs.shape[0]:
            shoulder = rotate(psi, pts0[0, 1]) + offset
            R, shaped = shape_reference(R, obs, ee[0], shoulder, c.h, c.ref_clearance)
        Gy_x = Cy.reshape(2 * c.Np, c.Np * 2 * n)
        Gy = Gy_x @ self._Th                                       # (2Np, n_du)
        # ---- cost
        nz = L.nz
        Pd = np.zeros((nz, nz))
        qv = np.zeros(nz)
        if mode == 'brake':
            rows = (np.arange(c.Np)[:, None] * 2 * n + n + np.arange(n)[None, :]).ravel()
            Td = self._Th[rows]
            free = (self._Phi @ x0 + self._Ups @ u_prev)[rows]
            Pd[:L.n_du, :L.n_du] = c.brake_weight * Td.T @ Td + c.T * np.eye(L.n_du)
            qv[:L.n_du] = c.brake_weight * Td.T @ free
        else:
            wq = np.full(c.Np, c.Q)
            wq[-1] *= c.Q_terminal
            wq2 = np.repeat(wq, 2)
            e = (Y_nom - R).ravel() - Gy @ dU_nom
            GQ = Gy.T * wq2
            Pd[:L.n_du, :L.n_du] = GQ @ Gy + self._T_eye
            qv[:L.n_du] = GQ @ e
        Pd[self._held_cols, self._held_cols] = c.held_torque_weight
        # ---- constraints
        A = self._A_dense
        lo = np.full(L.n_rows, -_INF)
        hi = np.full(L.n_rows, _INF)
        nt = len(L.tau_steps)
        if c.relinearize:
            # the torque held over period j: the mean of H, c at its two ends (as applied below)
            ts = L.tau_steps
            H = 0.5 * (ev['H'][ts] + ev['H'][ts + 1])
            cc = 0.5 * (ev['c'][ts] + ev['c'][ts + 1])
        else:
            H, cc = np.broadcast_to(ev['H'][0], (nt, n, n)), np.broadcast_to(ev['c'][0], (nt, n))
        # tau_j = H_j (u_prev + Psi_j dU) + c_j
        Psi3 = self._Psi_t.reshape(nt, n, L.n_du)
        A[L.rows_tau, :L.n_du] = np.einsum('jab,jbk->jak', H, Psi3).reshape(nt * n, L.n_du)
        base_tau = (np.einsum('jab,b->ja', H, u_prev) + cc).ravel()
        tmax = self._tmax_rows
        lo[L.rows_tau] = -tmax - base_tau
        hi[L.rows_tau] = tmax - base_tau
        if len(L.bound_state_idx):
            free = (self._Phi @ x0 + self._Ups @ u_prev)[L.bound_state_idx]
            lo[L.rows_bounds] = self._bound_lo - free
            hi[L.rows_bounds] = self._bound_hi - free
        lo[L.rows_slack] = 0.0
        active, dmin, dlin_fn = self._damper_rows(A, lo, Pd, qv, ev, psi_all, offset, Xall,
                                                  Dpsi, dU_nom, obs, mode)
        if self.record_qp:
            self.last_qp = {'P': Pd.copy(), 'q': qv.copy(), 'A': A.copy(), 'l': lo.copy(), 'u': hi.copy()}
        lo_du = lo                      # dU-coordinate bounds (the first damper step feeds the fallback)
        # ---- map dU -> U (see _build_patterns)
        Dm, nu = self._D, L.n_du
        wv = np.zeros(nu)
        wv[:n] = u_prev
        Au = self._A_u
        Au[:, nu:] = A[:, nu:]
        Adu = A[:, :nu]
        Au[:, :nu] = Adu @ Dm
        shift = Adu @ wv
        lo = lo + shift
        hi = hi + shift
        Pu = Pd.copy()
        Pdu = Pd[:nu, :nu]
        Pu[:nu, :nu] = Dm.T @ Pdu @ Dm
        qv = qv.copy()
        qv[:nu] = Dm.T @ (qv[:nu] - Pdu @ wv)
        # slack in scaled units s = sigma s~ (slack_scale): the exact-penalty weights (up to 1e9)
        # would otherwise dominate OSQP's cost scaling and flatten the tracking Hessian
        sig = c.slack_scale
        if L.n_s and sig != 1.0:
            sl = slice(nu, nu + L.n_s)
            Pu[sl, sl] *= sig * sig
            qv[sl] *= sig
            Au[L.rows_damp, sl] *= sig
        if self.record_qp:
            self.last_qp.update(Pu=Pu.copy(), qu=qv.copy(), Au=Au.copy(), lu=lo.copy(), uu=hi.copy())
        reduced = self._solver_red is not None and active == 0
        if reduced:
            ck, rk = self._red_cols, self._red_rows
            Pd_list = Pu.ravel()[self._Pr_flat]
            A_list = Au.ravel()[self._Ar_flat]
            q_s, lo_s, hi_s = qv[ck], lo[rk], hi[rk]
        else:
            Pd_list = Pu[self._P_rows, self._P_cols]
            A_list = Au[self._A_rows, self._A_cols]
            q_s, lo_s, hi_s = qv, lo, hi
        if not (np.isfinite(Pd_list).all() and np.isfinite(q_s).all() and np.isfinite(A_list).all()
                and not np.isnan(lo_s).any() and not np.isnan(hi_s).any()):
            return self._fallback(q, qd, t_start, STATUS_CODES['non_finite'], 0, 0, ev=ev)
        # ---- solve (the reduced QP while no damper row is active)
        t_solve = time.perf_counter()
        s = self._solver_red if reduced else self._solver
        s.update(q=q_s, l=lo_s, u=hi_s, Px=Pd_list, Ax=A_list)
        z0 = np.zeros(nz)
        z0[:nu] = (u_prev[None, :] + np.cumsum(dU_nom.reshape(c.Nc, n), axis=0)).ravel()
        s.warm_start(x=z0[ck] if reduced else z0)
        res = s.solve(raise_error=False)
        solve_time = time.perf_counter() - t_solve
        status_name = _OSQP_STATUS.get(res.info.status, 'other_failure')
        status = STATUS_CODES[status_name]
        z = res.x
        if reduced and z is not None:
            z_full = np.zeros(nz)
            z_full[ck] = z
            z = z_full
        ok = z is not None and np.isfinite(z).all()
        if ok and status_name in ('max_iter_reached', 'time_limit_reached'):
            ok = self._primal_residual(Au, z, lo, hi) <= 1e-3
            if ok:
                self.counters['max_iter_accepted'] += 1
        elif status_name not in ('solved', 'solved_inaccurate'):
            ok = False
        if not ok:
            self.counters['qp_failed'] += 1
            hint = None
            if z is not None and np.isfinite(z).all() and status_name in ('max_iter_reached', 'time_limit_reached'):
                hint = Dm[:n] @ z[:nu] - wv[:n] + u_prev      # the iterate's u_0 (not converged)
            return self._fallback(q, qd, t_start, status, res.info.iter, res.info.status_val,
                                  solve_time, ev=ev, rows=self._first_step_rows(A, lo_du, u_prev, active),
                                  hint=hint, shaped=int(shaped.sum()))
        z = z.copy()
        z[:nu] = Dm @ z[:nu] - wv
        dU = z[:L.n_du]
        u0 = u_prev + dU[:n]
        # the plant holds the torque over the period, the prediction holds u: the torque of the mean
        # of H and c at the period's two ends (the next state on the nominal) makes the period's mean
        # acceleration u0 to second order (measured: second-lap RMS 1.64 -> 0.85 um at T = 1e-4)
        tau = 0.5 * ((ev['H'][0] + ev['H'][1]) @ u0 + ev['c'][0] + ev['c'][1])
        clamped = bool((np.abs(tau) > self.tau_max * (1 + 1e-9)).any())
        if clamped:
            self.counters['clamped'] += 1
        # always: a bound-active QP returns |tau| = tau_max to the solver tolerance (may exceed it)
        tau = np.minimum(np.maximum(tau, -self.tau_max), self.tau_max)   # = np.clip, fewer calls
        if not np.isfinite(tau).all():
            return self._fallback(q, qd, t_start, STATUS_CODES['non_finite'], res.info.iter,
                                  res.info.status_val, solve_time, ev=ev)
        # accept: store the plan
        self._dU = dU.copy()
        self._u_prev = u0.copy()
        self._plan_valid = True
        self._plan_U = (u_prev[None, :] + (self._Psi @ dU).reshape(c.Np, n))
        self._plan_shift = 0
        self._safe_steps = 0
        Y = (Y_nom.ravel() + Gy @ (dU - dU_nom)).reshape(c.Np, 2)
        dmin_lin = dlin_fn(dU) if dlin_fn is not None else dmin
        slack = c.slack_scale * z[L.n_du:L.n_du + L.n_s]
        return StepResult(tau=tau, u=u0, status=status, fallback=FALLBACK_CODES['none'],
                          solve_time_s=solve_time, iterations=int(res.info.iter),
                          active_dampers=int(active), min_predicted_clearance=float(dmin_lin),
                          clamped=clamped, predicted_ee=Y, osqp_status=int(res.info.status_val),
                          step_time_s=time.perf_counter() - t_start, mode=MODE_CODES[mode],
                          max_slack=float(slack.max()) if slack.size else 0.0, shaped_points=int(shaped.sum()))

    def _primal_residual(self, A, z, lo, hi) -> float:
        """Largest constraint violation of the iterate ``z`` in the rows' own units: N m (torque),
        rad and rad/s (joint bounds), m/s (dampers and slacks). OSQP's ``prim_res`` measures the
        slack rows ``s~ >= 0`` in the scaled slack units ``s / slack_scale``, 1/slack_scale (1e3)
        times stricter than the damper rows they relax; an iterate whose only residual is a slack
        of -1e-6 m/s is as feasible as a converged one."""
        r = A @ z
        v = np.maximum(np.maximum(lo - r, r - hi), 0.0)
        rs = self.L.rows_slack
        v[rs] *= self.config.slack_scale
        return float(v.max()) if v.size else 0.0

    # ------------------------------------------------------------------ dampers
    def _damper_rows(self, A, lo, Pd, qv, ev, psi_all, offset, Xall, Dpsi, dU_nom, obs, mode):
        """Fill the damper rows (Eq. 21) of the dense A, their lower bounds and the slack costs.

        Returns ``(active rows, min nominal clearance, function dU -> min linearised clearance)``.
        """
        c, L, n = self.config, self.L, self.n
        ds = np.arange(L.n_s)
        sl = L.n_du + ds
        # slack costs default: unused rows keep only the quadratic weight (s -> 0); a linear weight
        # on them would only inflate OSQP's cost scaling
        Pd[sl, sl] = c.slack_quadratic
        qv[sl] = 0.0
        A[L.rows_damp, :L.n_du] = 0.0
        if L.n_s == 0 or obs.shape[0] == 0:
            return 0, math.inf, None
        steps = L.damp_steps
        nd = len(steps)
        d_u = c.d_uf + c.damper_margin
        # nearest obstacles first (clearance at the current state), at most max_obstacles
        if obs.shape[0] > 1:                  # (a single obstacle needs no ordering)
            ev_now = {k: ev[k][0:1] for k in ('points', 'dpoints', 'corners', 'a')}
            ob0 = np.concatenate([obs[:, 0:2] - offset, obs[:, 4:5]], axis=1)
            cl0 = clearances(ev_now, psi_all[0:1], ob0[None])
            order = np.argsort(cl0.d[0].min(axis=1))[:L.n_obs]
            obs = obs[order]
        m = obs.shape[0]
        # obstacle centres at the damper steps (constant velocity), in the CoM frame
        tj = steps * c.h
        oc = obs[None, :, 0:2] + tj[:, None, None] * obs[None, :, 2:4] - offset       # (nd, m, 2)
        ob = np.concatenate([oc, np.broadcast_to(obs[None, :, 4:5], (nd, m, 1))], axis=-1)
        # nominal clearances at the damper steps; the derivatives of d_dot (forward differences
        # below) are needed only where a row is active, so the perturbed states are evaluated for
        # those steps alone (inactive rows are zero with lb = -inf whatever their coefficients)
        cl = clearances({key: ev[key][steps] for key in ('points', 'dpoints', 'corners', 'a')},
                        psi_all[steps], ob)
        # d d_j / d X (Np*2n): theta_j slot + psi sensitivity
        B = L.n_bodies
        Dps = Dpsi[steps - 1][:, None, None, :, :]                 # (nd, 1, 1, Np, 2n)
        dd_dX = cl.dd_dpsi[..., None, None] * Dps                  # (nd, m, B, Np, 2n)
        dd_dX[np.arange(nd), :, :, steps - 1, :n] += cl.dd_dtheta
        dd_u = dd_dX.reshape(nd, m, B, c.Np * 2 * n) @ self._Th
        speed = np.sqrt(obs[:, 2] * obs[:, 2] + obs[:, 3] * obs[:, 3])   # (m,)
        xi_e = np.maximum(c.xi, c.closing_gain * speed)
        # activation distance: the damper lets a body approach at xi_e and stops it over D_e, a
        # deceleration xi_e^2 / D_e <= brake_accel; and D_e is at least the distance the body,
        # closing in at its current speed, needs to stop with the deceleration its torques can give
        # (_stopping_distance): a weak arm starts avoiding earlier
        D_e = np.maximum(c.d_if - d_u, xi_e ** 2 / c.brake_accel)[:, None]            # (m, 1)
        if c.stopping_activation:
            D_e = np.maximum(D_e, self._stopping_distance(ev, cl, steps[0], obs, Xall[steps[0], n:]))      # (m, B)
        else:
            D_e = np.broadcast_to(D_e, cl.d.shape[1:])
        dnom = cl.d
        act = dnom <= (d_u + D_e)[None]
        dmin = float(dnom.min())
        dnom_flat = np.transpose(dnom, (1, 2, 0)).reshape(-1)
        dd_u_flat = np.transpose(dd_u, (1, 2, 0, 3)).reshape(-1, L.n_du)
        ks = np.flatnonzero(act.any(axis=(1, 2)))                  # damper steps with an active row
        if ks.size:
            self._active_damper_rows(A, lo, qv, ev, cl, act, ks, dd_dX, obs, ob, psi_all, Xall, Dpsi,
                                     dU_nom, xi_e, D_e, d_u)
        nact = int(np.count_nonzero(act))
        def dlin(dU: np.ndarray) -> float:
            return float(np.min(dnom_flat + dd_u_flat @ (dU - dU_nom)))
        return nact, dmin, dlin

    def _stopping_distance(self, ev, cl, step, obs, thd) -> np.ndarray:
        """(m, B) distance [m] each body needs to stop closing in on each obstacle at horizon ``step``:
        ``v^2 / a`` with ``v`` the closing speed ``-d_dot`` and ``a`` a share ``stopping_decel_share`` of the
        deceleration the torque limits can give its nearest point away from the obstacle.

        With ``theta_ddot = H^-1 (tau - c)`` the normal acceleration of the point is ``-g (tau - c)``,
        ``g = nv^T J_g H^-1``; over the torque box its worst-case reach is ``sum |g_i| tau_max_i -
        |g c|`` (the bias may work against it; the velocity-product terms of ``J_g`` are left out).
        ``thd`` (n,) the joint rates at ``step``. ``v^2 / a`` (not ``v^2 / 2a``): the damper's exponential approach decelerates hardest at
        activation, ``xi^2 / D``, with ``xi >= v`` there.
        """
        H, cb = ev['H'][step], ev['c'][step]
        nrm = cl.normal[0]
        nJ = np.einsum('mbx,mbxk->mbk', nrm, cl.jg[0])                   # (m, B, n)
        g = np.linalg.solve(H, nJ.reshape(-1, self.n).T).T.reshape(nJ.shape)   # nJ H^-1 (H sym.)
        cap = np.maximum(self.config.stopping_decel_share * (np.abs(g) @ self.tau_max - np.abs(g @ cb)),
                         _BRAKE_FLOOR)
        v = np.maximum(nJ @ thd - np.einsum('mbx,mx->mb', nrm, obs[:, 2:4]), 0.0)   # -d_dot
        return v * v / cap

    def _active_damper_rows(self, A, lo, qv, ev, cl, act, ks, dd_dX, obs, ob, psi_all, Xall, Dpsi,
                            dU_nom, xi_e, D_e, d_u) -> None:
        """The damper rows of the damper steps ``steps[ks]`` (those with an active row)."""
        c, L, n = self.config, self.L, self.n
        steps = L.damp_steps
        nd, B = len(steps), L.n_bodies
        m = obs.shape[0]
        sk = steps[ks]
        nk = len(ks)
        # one clearances call for the n theta-perturbed and the psi-perturbed states (forward
        # differences of d_dot below): batch axis p = [theta_1..n, psi]
        eps = 1e-6
        thj = Xall[sk, :n]
        thp = thj[:, None, :] + eps * np.eye(n)[None, :, :]      # (nk, n, n)
        evp = self.bm.evaluate(thp, np.zeros_like(thp), np.zeros(thp.shape[:-1]), dynamics=False,
                               with_a=True)
        evb = {}
        for key in ('points', 'dpoints', 'corners', 'a'):
            nom = ev[key][sk]
            arr = np.empty((nk, n + 1) + nom.shape[1:])
            arr[:, :n] = evp[key]
            arr[:, n] = nom
            evb[key] = arr
        psi_s = psi_all[sk]
        psib = np.empty((nk, n + 1))
        psib[:] = psi_s[:, None]
        psib[:, n] = psi_s + eps
        clb = clearances(evb, psib, np.broadcast_to(ob[ks][:, None], (nk, n + 1) + ob.shape[1:]))
        # contiguous copies: the same memory layout (and so the same reduction order) as separate calls
        clp, clq = (BodyClearance(*(np.ascontiguousarray(f[:, sel]) for f in clb))
                    for sel in (slice(0, n), n))
        nrm, jg = cl.normal[ks], cl.jg[ks]
        # velocity part: d_dot = nv^T (v_o - Jg theta_dot)
        thd = Xall[sk, n:]                                        # (nk, n)
        nJ = np.einsum('jmbx,jmbxk->jmbk', nrm, jg)               # (nk, m, B, n)
        vo = np.einsum('jmbx,mx->jmb', nrm, obs[:, 2:4])
        ddot_nom = vo - np.einsum('jmbk,jk->jmb', nJ, thd)
        gain = (xi_e[:, None] / D_e)[None]                         # (1, m, B)
        row_x = gain[..., None, None] * dd_dX[ks]                 # (nk, m, B, Np, 2n)
        ik = np.arange(nk)
        row_x[ik, :, :, sk - 1, n:] -= nJ
        # d_dot's own dependence on theta_j and psi_j (normal and J_g move): forward differences
        ddot_p = (np.einsum('jpmbx,mx->jpmb', clp.normal, obs[:, 2:4])
                  - np.einsum('jpmbx,jpmbxk,jk->jpmb', clp.normal, clp.jg, thd))      # (nk, n, m, B)
        dddot_dth = np.moveaxis((ddot_p - ddot_nom[:, None]) / eps, 1, -1)        # (nk, m, B, n)
        ddot_q = (np.einsum('jmbx,mx->jmb', clq.normal, obs[:, 2:4])
                  - np.einsum('jmbx,jmbxk,jk->jmb', clq.normal, clq.jg, thd))
        dddot_dpsi = (ddot_q - ddot_nom) / eps
        row_x += dddot_dpsi[..., None, None] * Dpsi[sk - 1][:, None, None, :, :]
        row_x[ik, :, :, sk - 1, :n] += dddot_dth
        dnom = cl.d[ks]
        const = ddot_nom + gain * (dnom - d_u)                    # row . dX + const + s >= 0
        row_u = row_x.reshape(nk, m, B, c.Np * 2 * n) @ self._Th  # (nk, m, B, n_du)
        lb = -const + row_u @ dU_nom                              # row_u dU + s >= lb
        # row index: rows_damp.start + (obstacle * B + body) * nd + k
        ak = act[ks]                                              # (nk, m, B)
        jk, om, bb = np.nonzero(ak)
        rows = L.rows_damp.start + (om * B + bb) * nd + ks[jk]
        A[rows, :L.n_du] = row_u[jk, om, bb]
        lo[rows] = lb[jk, om, bb]
        hard = dnom[jk, om, bb] <= c.d_sr
        qv[L.n_du + rows - L.rows_damp.start] = np.where(hard, c.slack_weight_hard, c.slack_weight_soft)

    # ------------------------------------------------------------------ fallbacks
    def _first_step_rows(self, A, lo, u_prev, active):
        """The active damper rows of the first horizon step as ``G u_0 >= b`` (None: none)."""
        L = self.L
        if not active or L.n_s == 0 or L.damp_steps[0] != 1:
            return None
        r = L.rows_damp.start + np.arange(L.n_obs * L.n_bodies) * len(L.damp_steps)
        b = lo[r]
        keep = np.isfinite(b)
        if not keep.any():
            return None
        G = A[r[keep], :self.n]
        return G.copy(), b[keep] + G @ u_prev

    def _fallback(self, q, qd, t_start, status, iters, osqp_status, solve_time=0.0, ev=None,
                  rows=None, hint=None, shaped: int = 0) -> StepResult:
        """The QP's unconverged iterate (``hint``) if there is one, else the shifted previous plan,
        else zero joint acceleration, then braking; the desired acceleration then goes through the
        safety filter (``safety.filter_input``: torque box, the first-step damper ``rows``, and a
        brake that never adds energy)."""
        c, n = self.config, self.n
        theta = q[3:] if np.all(np.isfinite(q)) else np.zeros(n)
        theta_dot = qd[3:] if np.all(np.isfinite(qd)) else np.zeros(n)
        if ev is None:
            ev = self.bm.evaluate(theta[None], theta_dot[None], np.zeros(1), dynamics=True)
        H0, c0 = ev['H'][0], ev['c'][0]
        brake_rates = None
        if hint is not None:
            u0 = hint
            fb = FALLBACK_CODES['qp_iterate']
            self.counters['fallback_qp_iterate'] += 1
            self._plan_valid = False
            self._dU = np.zeros(self.L.n_du)
        elif self._plan_valid and self._plan_U is not None and self._plan_shift + 1 < c.Np:
            self._plan_shift += 1
            u0 = self._plan_U[self._plan_shift]
            fb = FALLBACK_CODES['shifted_plan']
            self.counters['fallback_shifted_plan'] += 1
            # keep the increments consistent with the applied input for the next nominal
            self._dU = np.concatenate([self._dU[n:], np.zeros(n)])
        else:
            self._plan_valid = False
            if self._safe_steps == 0:
                u0 = np.zeros(n)
                fb = FALLBACK_CODES['zero_accel']
                self.counters['fallback_zero_accel'] += 1
            else:
                # brake: decelerate the joints within the torque limit, never adding energy
                u0 = -theta_dot / max(c.h, 0.2)
                fb = FALLBACK_CODES['brake']
                self.counters['fallback_brake'] += 1
                brake_rates = theta_dot
            self._safe_steps += 1
            self._dU = np.zeros(self.L.n_du)
        G, b = rows if rows is not None else (None, None)
        tau_des = H0 @ u0 + c0
        clamped = bool(np.any(~np.isfinite(tau_des)) or np.any(np.abs(tau_des) > self.tau_max))
        if clamped:
            self.counters['clamped'] += 1
        safe = filter_input(u0, H0, c0, self.tau_max, G=G, b=b, brake_rates=brake_rates)
        tau = safe.tau
        if not np.all(np.isfinite(tau)):
            tau = np.zeros(n)
        self._u_prev = safe.u if np.all(np.isfinite(safe.u)) else np.zeros(n)
        return StepResult(tau=tau, u=self._u_prev.copy(), status=status, fallback=fb,
                          solve_time_s=solve_time, iterations=int(iters),
                          active_dampers=0 if G is None else int(G.shape[0]),
                          min_predicted_clearance=math.nan, clamped=clamped,
                          predicted_ee=np.full((c.Np, 2), np.nan), osqp_status=int(osqp_status),
                          step_time_s=time.perf_counter() - t_start, shaped_points=shaped)
