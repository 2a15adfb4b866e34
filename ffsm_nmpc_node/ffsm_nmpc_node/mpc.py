"""The NMPC controller core (Section 4): one QP per control step, solved by DAQP (or OSQP) (pure,
no rclpy).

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
- the decision vector, the row layout and the solver backends live in ``qp.py`` (``QpLayout``);
  ``step`` reads as Eq. 16-21: ``_nominal_rollout``, ``_linearise``, ``_cost``, ``_dampers`` +
  ``_constraints``, ``_solve``, ``_torque``;
- output torque ``tau = H(x_k) u_k + c(x_k)``, clamped to the limits.

``STATUS_CODES`` / ``FALLBACK_CODES`` / ``PREDICTOR_CODES`` (the integer codes of the ``status`` /
``fallback`` / ``predictor`` columns of ``/nmpc/step_info``) and ``step_info_labels`` are defined in
``ffsm_interfaces.step_info`` and re-exported here.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ffsm_interfaces.step_info import (FALLBACK_CODES, MODE_CODES, PREDICTOR_CODES, STATUS_CODES,  # noqa: F401
                                       step_info_labels)
from ffsm_model.errors import ConfigError
from ffsm_model.model import FfsmModel
from ffsm_nmpc_node.barycentric import BarycentricModel, perp
from ffsm_nmpc_node.condensed import condense
from ffsm_nmpc_node.config import LIVE_PARAMS, NmpcConfig
from ffsm_nmpc_node import kernels
from ffsm_nmpc_node.dampers import BodyClearance, clearances, rotate
from ffsm_nmpc_node.qp import (PiqpBackend, Qp, QpLayout, QpSolution, assemble, is_finite_qp, make_backend,
                               solve_generating_rows, violation)
from ffsm_nmpc_node.safety import filter_input

__all__ = ['NmpcController', 'StepResult', 'warm_up_steps', 'STATUS_CODES', 'FALLBACK_CODES', 'PREDICTOR_CODES',
           'MODE_CODES', 'step_info_labels', 'step_info_row', 'shape_reference', 'braking_gain', 'row_weights',
           'swing_approach_speed']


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
    solve_time_s : QP solve (+ setup) time [s]; step_time_s : the whole step [s].
    iterations : solver iterations (DAQP: active-set changes; + PIQP's if the backstop ran);
    osqp_status : the solver's own status (DAQP exit flag, or OSQP's status_val).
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


def step_info_row(t: float, res: StepResult, lambda_cf: float = 0.0,
                  predictor: int = PREDICTOR_CODES['none'], cond_number: float = math.nan) -> list[float]:
    """One ``/nmpc/step_info`` row, in the order of :func:`step_info_labels`."""
    return ([float(t), 1e3 * res.solve_time_s, 1e3 * res.step_time_s, float(res.iterations),
             float(res.osqp_status), float(res.status), float(res.fallback), float(lambda_cf),
             float(predictor), float(cond_number), float(res.active_dampers),
             float(res.min_predicted_clearance), float(res.clamped)]
            + [float(v) for v in res.tau] + [float(v) for v in res.u])


def braking_gain(gap: np.ndarray, accel: np.ndarray, h: float) -> np.ndarray:
    """Damper gain of ``damper_braking``: the chord of the braking curve ``v = sqrt(2 a gap)``
    through ``(0, 0)`` and the nominal gap, ``sqrt(2 a / gap)`` [1/s], at most ``0.5 / h``.

    The row ``d_dot >= -k (d - d_u)`` with this ``k`` lets the body close in at exactly the speed
    from which a deceleration ``a`` stops it at ``d_u`` (at the nominal gap) and at less for every
    smaller gap (the chord of a concave curve lies under it): the body is never closer than it can
    still stop, but it is not held back by the exponential tail of a constant gain (Eq. 6, time
    constant ``D_e / xi_e``, ~0.4 s with the defaults). The cap keeps ``k h <= 0.5`` (the row stays a
    contraction between steps). gap <= 0 (already inside d_u) gives the cap.
    """
    g = np.asarray(gap, float)
    k = np.sqrt(2.0 * np.asarray(accel, float) / np.maximum(g, 1e-12))
    return np.minimum(k, 0.5 / h)


def swing_approach_speed(normal: np.ndarray, jg: np.ndarray, d: np.ndarray, points: np.ndarray, psi: float,
                         a: np.ndarray, thd: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """(m, B) the closing speed a swinging link can reach on each obstacle [m/s]:
    ``sqrt(v^2 + (omega_b (d + r))^2)`` with ``v = max(-d_dot, 0)`` the closing speed, for a link
    whose nearest point lies inside the segment (the normal perpendicular to it) and that is not
    moving away (``d_dot <= 0``); ``v`` itself otherwise (segment ends, the base, opening pairs).

    In the link's own frame the obstacle centre moves at ``w = v_o - v_P - omega_b perp(o - P)``
    (``o - P = (d + r) n``, ``omega_b`` the link's absolute rate ``a . theta_dot + theta_dot_1 + ..
    + theta_dot_i``), and for an inside nearest point the normal is fixed in that frame, so
    ``d_ddot = n . (a_o - a_P) + 2 omega_b t . (v_o - v_P) - omega_b^2 (d + r)``: whatever the torque,
    the rotation pulls the clearance down. A link turning at omega about a pivot towards a disc at R0
    from it closes in at ``omega R0 cos(phi)``, rising to ``omega R0 = sqrt(v^2 + (omega (d + r))^2)``
    as it swings onto it; that speed, not today's closing speed, is what the torques must be able to
    stop (docs/avoidance_failures.md, standard-0065). At a segment end the tangential motion opens the
    gap (the end is a point) and the swing cannot bring the rest of the link closer than the end;
    such pairs keep the closing speed.

    ``normal`` (m, B, 2), ``jg`` (m, B, 2, n), ``d`` (m, B) at the step, ``points`` (n+2, 2) the
    model's points at psi0 = 0 (rows 1..n+1: the joints and the EE), ``psi`` the base attitude there,
    ``a`` (n,), ``thd`` (n,), ``obs`` (m, 5).
    """
    n = thd.shape[0]
    omega = float(a @ thd) + np.cumsum(thd)                              # (n,) links' absolute rates
    vdot = obs[:, None, 2:4] - np.einsum('mbxk,k->mbx', jg[:, :n], thd)    # v_o - v_P, (m, n, 2)
    ddot = vdot[..., 0] * normal[:, :n, 0] + vdot[..., 1] * normal[:, :n, 1]
    seg = rotate(np.asarray(psi, float), points[2:n + 2] - points[1:n + 1])   # (n, 2) link directions
    seg = seg / np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-12)[:, None]
    along = np.abs(normal[:, :n, 0] * seg[None, :, 0] + normal[:, :n, 1] * seg[None, :, 1])
    inside = (along < 1e-6) & (ddot <= 0.0)
    r = np.maximum(d[:, :n] + obs[:, 4:5], 0.0)                          # |o - P|
    rot = np.where(inside, omega[None, :] * r, 0.0)
    v = np.maximum(-ddot, 0.0)
    out = np.empty(d.shape)
    out[:, :n] = np.sqrt(v * v + rot * rot)
    vb = obs[:, 2:4] - np.einsum('mxk,k->mx', jg[:, n], thd)
    out[:, n] = np.maximum(-(vb[:, 0] * normal[:, n, 0] + vb[:, 1] * normal[:, n, 1]), 0.0)
    return out


def row_weights(d_nom: np.ndarray, braking: np.ndarray, c: NmpcConfig) -> np.ndarray:
    """Exact-penalty weight [s/m] of each active damper row's slack: ``slack_weight_hard`` below
    ``d_sr`` (nominal clearance ``d_nom`` [m]) and, with ``braking_rows_hard``, on every row whose
    gain is the braking curve's (``braking`` (r,) bool): such a row is the body's stopping condition
    (close in no faster than a share of the torque-limited deceleration still stops it at ``d_u``);
    a soft weight there let the tracking cost buy closing speed the arm could no longer brake
    (docs/avoidance_failures.md: 5 of the 8 avoidable campaign failures). ``slack_weight_soft``
    elsewhere (the constant-gain rows far out)."""
    hard = np.asarray(d_nom) <= c.d_sr
    if c.braking_rows_hard:
        hard = hard | np.asarray(braking, bool)
    return np.where(hard, c.slack_weight_hard, c.slack_weight_soft)


def shape_reference(R: np.ndarray, obs: np.ndarray, ee: np.ndarray, shoulder: np.ndarray, h: float,
                    clearance: float, slope: float = math.inf) -> tuple[np.ndarray, int]:
    """Move the reference points that lie inside an inflated obstacle disc (optionally tapered) onto
    its boundary.

    Parameters
    ----------
    R : (Np, 2) EE reference at the horizon steps j = 1..Np [m], ``world``.
    obs : (m, 5) obstacles ``[x, y, vx, vy, radius]`` now; at step j the centre is ``p + j h v``.
    ee, shoulder : (2,) current EE and joint-1 positions [m] (choose the side of the detour).
    h : step [s]; clearance : the shaped points keep this from the disc, ``rho = radius + clearance``.
    slope : the largest slope of the shaped path against the undisturbed one [1] (``ref_slope``;
        inf: the plain disc).

    Returns ``(R_shaped, moved)``: (Np, 2) [m] and the (Np,) bool mask of the points moved.

    Each point of the region is pushed along one direction ``s`` per obstacle until it reaches its
    boundary: ``r_j + lam s``, ``lam >= 0``. ``s`` points from the obstacle towards the shoulder:
    the detour is on the arm's side, so the links stay between the base and the obstacle and never
    have to sweep across it. If the EE is already beyond the obstacle (seen from the shoulder),
    pulling it back through would be a trap, so ``s`` is sideways (perpendicular to the shoulder
    direction, on the EE's side) instead. Tracking then never pulls the arm into the obstacle: the
    damper rows are slack at the optimum (no degenerate multipliers) and there is no local minimum
    behind the obstacle. Two passes handle overlapping discs.

    The region, in the coordinates ``a`` (along ``u``, perpendicular to ``s``) and ``b`` (along ``s``)
    about the centre, is ``|b| < y(a)``: with ``slope = inf`` the disc (``y = sqrt(rho^2 - a^2)``: a
    chord maps onto the arc, entry and exit unchanged, but the arc leaves the chord at a right
    angle: a reference that enters it moves sideways infinitely fast, the arm lags and the lag is
    most of the detour after the obstacle has passed); with a finite ``slope`` S the convex hull of
    the disc and the points ``+-L u``, ``L = rho sqrt(1 + S^2) / S``: the arc between the tangent
    points ``|a| <= a_t = rho S / sqrt(1 + S^2)``, then straight ramps of slope S down to the chord.
    The largest deviation (rho, at the centre) is the same; the shaped path starts its detour
    earlier and has bounded slope.
    """
    R = np.array(R, float)
    Np = R.shape[0]
    tj = h * np.arange(1, Np + 1)
    moved = np.zeros(Np, bool)
    S = float(slope)
    tapered = math.isfinite(S)
    iS = 1.0 / S if tapered else 0.0
    reach = math.sqrt(1.0 + iS * iS)                          # L / rho (1: the disc)
    for _ in range(2):
        # the regions that hold a reference point, all at once; only those are worked on below
        cen = obs[:, None, 0:2] + tj[None, :, None] * obs[:, None, 2:4]          # (m, Np, 2)
        rel_all = R[None] - cen
        L_all = (obs[:, 4] + clearance) * reach
        hit = np.flatnonzero((np.einsum('mij,mij->mi', rel_all, rel_all) < (L_all * L_all)[:, None]).any(axis=1))
        if not hit.size:
            break                     # nothing moved: the second pass would find the same
        for i in hit:
            o = obs[i]
            rho = float(o[4]) + clearance
            cj = cen[i]
            rel = R - cj
            b = shoulder - o[0:2]
            nb = float(np.hypot(*b))
            bu = b / nb if nb > 1e-9 else np.array([1.0, 0.0])
            e0 = ee - o[0:2]
            s = bu
            if e0 @ bu < 0.0:
                pe = e0 - (e0 @ bu) * bu
                s = pe if np.hypot(*pe) > 1e-9 else np.array([-bu[1], bu[0]])
                s = s / np.hypot(*s)
            if not tapered:
                inside = np.einsum('ij,ij->i', rel, rel) < rho * rho
                if not inside.any():
                    continue
                ri = rel[inside]
                b_ = ri @ s
                lam = -b_ + np.sqrt(np.maximum(b_ * b_ - np.einsum('ij,ij->i', ri, ri) + rho * rho, 0.0))
                R[inside] = cj[inside] + ri + lam[:, None] * s[None, :]
            else:
                u = np.array([-s[1], s[0]])
                a_ = rel @ u
                b_ = rel @ s
                aa = np.abs(a_)
                a_t = rho / reach                                 # rho S / sqrt(1 + S^2)
                y_t = a_t * iS                                    # rho / sqrt(1 + S^2)
                y = np.where(aa <= a_t, np.sqrt(np.maximum(rho * rho - aa * aa, 0.0)),
                             np.maximum(y_t - S * (aa - a_t), 0.0))
                inside = np.abs(b_) < y
                if not inside.any():
                    continue
                R[inside] = cj[inside] + a_[inside, None] * u[None, :] + y[inside, None] * s[None, :]
            moved |= inside
    return R, moved


def _kernel_functions(bm: BarycentricModel, which: str):
    """``(evaluate, clearances, name)`` of the ``kernels`` choice of ``NmpcController``."""
    if which not in ('auto', 'numba', 'numpy'):
        raise ValueError(f"kernels must be 'auto', 'numba' or 'numpy', not {which!r}")
    if which == 'numba' and not kernels.AVAILABLE:
        raise ValueError("kernels='numba' but numba cannot be imported (pip install numba)")
    if which == 'numpy' or not kernels.AVAILABLE:
        return bm.evaluate, clearances, 'numpy'
    kernels.warm_up(bm)

    def evaluate(theta, theta_dot, psi0, dynamics=True, da=False, with_a=False):
        return kernels.evaluate(bm, theta, theta_dot, psi0, dynamics=dynamics, da=da, with_a=with_a)
    return evaluate, kernels.clearances, 'numba'


@dataclass
class _Nominal:
    """The nominal trajectory of one step (Eq. 12) and everything evaluated along it (Eq. 13-14)."""
    x0: np.ndarray          # (2n,) measured joint state
    psi: float              # measured base attitude [rad]
    u_prev: np.ndarray      # (n,) input applied last [rad/s^2]
    dU_nom: np.ndarray      # (Nc n,) the shifted plan's increments
    X: np.ndarray           # (Np+1, 2n) nominal states 0..Np
    free: np.ndarray        # (Np 2n,) the stacked state with dU = 0
    ev: dict                # barycentric model evaluated at the nominal points
    psi_all: np.ndarray     # (Np+1,) base attitude along the nominal [rad]
    Dpsi: np.ndarray        # (Np, Np, 2n) d psi_j / d x_i
    offset: np.ndarray      # (2,) measured base position minus the CoM model's [m]
    ee: np.ndarray          # (Np+1, 2) nominal EE [m]
    Y_nom: np.ndarray       # (Np, 2) predicted EE at steps 1..Np [m]
    Gy: np.ndarray          # (2 Np, Nc n) d Y / d dU


@dataclass
class _Dampers:
    """The active damper rows of one step, in the increments dU: ``G dU + s >= lb``."""
    rows: np.ndarray        # (r,) full-layout row indices
    pairs: np.ndarray       # (r,) (obstacle, body) pair index
    G: np.ndarray           # (r, Nc n)
    lb: np.ndarray          # (r,)
    weight: np.ndarray      # (r,) exact-penalty weight of each row's slack [s/m]
    min_clearance: float    # smallest nominal clearance at the damper steps [m] (inf: none)
    dlin: Any = None        # dU -> smallest linearised clearance [m]


class NmpcController:
    """NMPC with velocity dampers for the planar FFSM (see module docstring).

    Parameters
    ----------
    model : FfsmModel     the controller's model (the plant may differ).
    config : NmpcConfig
    kernels : ``'auto'`` (compiled when numba is there, else numpy), ``'numba'`` or ``'numpy'``: who
        evaluates the model along the nominal, the output sensitivity, the damper rows (clearances,
        stopping distance, activation, gradients), the torque rows, the reference-shaping test, the
        row-generation seed and the QP's arrays (``kernels.py``; the numpy path is the reference, the
        two agree to rounding).
    """

    def __init__(self, model: FfsmModel, config: NmpcConfig | None = None, kernels: str = 'auto') -> None:
        self.model = model
        self.config = c = config or NmpcConfig()
        self.n = n = model.n
        self.bm = BarycentricModel(model)
        self._evaluate, self._clearances, self.kernels = _kernel_functions(self.bm, kernels)
        _, th_min, th_max, thd_max = c.joint_limits(n)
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
        # damper rows at every step 1..Nc, then every damper_stride-th step of the held input and the
        # last step; torque rows likewise with torque_stride (near-parallel rows of the held input)
        self.L = L = QpLayout.build(n, Np, Nc, c.torque_stride, c.damper_stride, c.max_obstacles, idx)
        nt = len(L.tau_steps)
        self._Psi_t = self.cm.Psi[L.tau_steps].reshape(nt, n, L.n_u)
        # The QP is solved in the absolute inputs U = [u_0 .. u_{Nc-1}] (better conditioned than
        # the increments): dU = D U - w, w = [u(k-1), 0, ..]. Everything is built in dU (Eq. 12-21)
        # and mapped with D.
        self._D = np.eye(L.n_u) - np.eye(L.n_u, k=-n)
        self._Th_bnd_D = self._Th[idx] @ self._D
        jj = np.arange(1, Np + 1)
        self._jj = jj
        self._wmask = np.where(jj[:, None] > jj[None, :], c.h,
                               np.where(jj[:, None] == jj[None, :], 0.5 * c.h, 0.0))[:, :, None]
        self._wmask2 = np.ascontiguousarray(self._wmask[:, :, 0])
        self._psi0_zero = np.zeros(Np + 1)
        self._apply_live(c)
        self._brake_rows = (np.arange(Np)[:, None] * 2 * n + n + np.arange(n)[None, :]).ravel()
        self._no_dampers = _Dampers(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, L.n_u)), np.zeros(0),
                                    np.zeros(0), math.inf, None)
        self.solver = make_backend(c.qp_solver, c)
        if c.qp_solver == 'daqp':
            self.solver.compiled = self.kernels == 'numba'     # the numpy path stays numpy throughout
        self.backstop = PiqpBackend() if c.qp_solver == 'daqp' else None
        # daqp: warm-start from the previous step's active set shifted by one horizon step, and with
        # more than generate_rows_above damper rows solve on the binding ones only
        # (qp.solve_generating_rows: the full QP's answer). Below 2 n_u rows one warm solve of every
        # row was faster (measured on the bench's QPs, Np 20 / Nc 10: 10-60 rows 0.11-0.41 vs
        # 0.17-0.51 ms mean; 80-200 rows 1.06-2.11 vs 0.60-0.91 ms; docs/controller.md). False /
        # False: one cold solve of every row (the former solve; the same answers to DAQP's tolerance)
        self.generate_rows = self.warm_start = c.qp_solver == 'daqp'
        self.generate_rows_above = 2 * L.n_u
        self.reset()

    def _apply_live(self, c: NmpcConfig) -> None:
        """The arrays derived from live parameters (``config.LIVE_PARAMS``): torque limits, weights."""
        self.tau_max = np.array(c.per_joint('tau_max', self.n), float)
        self._tmax_rows = np.tile(self.tau_max, len(self.L.tau_steps))
        self._T_eye = c.T * np.eye(self.L.n_u)
        wq = np.full(c.Np, c.Q)
        wq[-1] *= c.Q_terminal
        self._wq2 = np.repeat(wq, 2)

    def reconfigure(self, config: NmpcConfig) -> list[str]:
        """Switch to ``config`` from the next step on, keeping the plan and the counters.

        Only live parameters (``config.LIVE_PARAMS``) may differ from the current configuration;
        anything else raises ``ConfigError`` naming the first such parameter. Returns the names
        that changed.
        """
        changed = [f.name for f in fields(NmpcConfig) if getattr(config, f.name) != getattr(self.config, f.name)]
        for name in changed:
            if name not in LIVE_PARAMS:
                raise ConfigError(name, 'read at start only; restart the controller to change it',
                                  getattr(config, name))
        config.joint_limits(self.n)          # per-joint lengths, named on error
        self.config = config
        self._apply_live(config)
        return changed

    def reset(self) -> None:
        """Forget the plan and the counters (a new run)."""
        L = self.L
        self._dU = np.zeros(L.n_u)            # plan increments of the last step
        self._u_prev = np.zeros(self.n)       # u applied at the last step
        self._plan_valid = False
        self._plan_U: np.ndarray | None = None
        self._plan_shift = 0
        self._safe_steps = 0
        self.counters = {'steps': 0, 'fallback_shifted_plan': 0, 'fallback_zero_accel': 0,
                         'fallback_brake': 0, 'clamped': 0, 'qp_failed': 0, 'non_finite_input': 0,
                         'max_iter_accepted': 0, 'fallback_qp_iterate': 0, 'backstop_used': 0}
        self._working_set: np.ndarray | None = None   # DAQP's last, shifted to this step (qp.working_set)
        self.last_qp: dict[str, Any] | None = None
        self.record_qp = False     # keep the QP data of the last step in last_qp (tests, debugging)

    # ------------------------------------------------------------------ the step (Eq. 16-21)
    def step(self, t: float, q, qd, reference, obstacles=None, mode: str = 'track') -> StepResult:
        """One control step: nominal rollout, linearisation, cost, constraints, solve, torque.

        Parameters
        ----------
        t : float [s] time of the state (unused by the math; kept for the record).
        q, qd : (3+n,) full configuration and velocity [m, rad], [m/s, rad/s].
        reference : (Np, 2) EE reference r(k+1..k+Np) in ``world`` [m] (ignored in brake mode).
        obstacles : (m, 5) ``[x, y, vx, vy, radius]`` at time t [m, m/s]; None or empty: none.
        mode : ``'track'`` or ``'brake'`` (safe stop: drive the joint rates to zero).
        """
        t_start = time.perf_counter()
        c = self.config
        self.counters['steps'] += 1
        self._brake_mode = mode == 'brake'
        q = np.asarray(q, float).reshape(-1)
        qd = np.asarray(qd, float).reshape(-1)
        R = None if mode == 'brake' else np.asarray(reference, float).reshape(c.Np, 2)
        obs = np.zeros((0, 5)) if obstacles is None else np.asarray(obstacles, float).reshape(-1, 5)
        if not (np.isfinite(q).all() and np.isfinite(qd).all()
                and (R is None or np.isfinite(R).all()) and np.isfinite(obs).all()):
            self.counters['non_finite_input'] += 1
            return self._fallback(q, qd, t_start, STATUS_CODES['non_finite'], 0, 0)
        nom = self._nominal_rollout(q, qd)                     # Eq. 12
        self._linearise(nom, q)                                # Eq. 13-14 along the nominal
        shaped = np.zeros(c.Np, bool)
        if R is not None and c.ref_shaping and obs.shape[0] and (
                self.kernels != 'numba' or kernels.reference_hits(R, obs, c.h, c.ref_clearance, c.ref_slope)):
            shoulder = rotate(nom.psi, nom.ev['points'][0, 1]) + nom.offset
            R, shaped = shape_reference(R, obs, nom.ee[0], shoulder, c.h, c.ref_clearance, c.ref_slope)
        P_du, q_du = self._cost(nom, R)                        # Eq. 15-16
        damp = self._dampers(nom, obs)                         # Eq. 21
        qp = self._constraints(nom, P_du, q_du, damp)          # Eq. 17-20, in U
        if self.record_qp:
            self.last_qp = {'qp': qp, 'P_du': P_du, 'q_du': q_du, 'damp': damp}
        if not is_finite_qp(qp):
            return self._fallback(q, qd, t_start, STATUS_CODES['non_finite'], 0, 0, ev=nom.ev)
        sol, status = self._solve(qp, nom)
        return self._torque(q, qd, t_start, nom, qp, sol, status, damp, int(shaped.sum()))

    def _nominal_rollout(self, q: np.ndarray, qd: np.ndarray) -> _Nominal:
        """Eq. (12): the previous plan shifted by one step, rolled out exactly from the state."""
        c, n = self.config, self.n
        x0 = np.concatenate([q[3:], qd[3:]])
        dU_nom = np.zeros(self.L.n_u)
        if self._plan_valid:
            dU_nom[:-n] = self._dU[n:]
        u_prev = self._u_prev
        free = self._Phi @ x0 + self._Ups @ u_prev
        X = np.empty((c.Np + 1, 2 * n))
        X[0] = x0
        X[1:] = (free + self._Th @ dU_nom).reshape(c.Np, 2 * n)
        z = np.zeros(0)
        return _Nominal(x0, float(q[2]), u_prev, dU_nom, X, free, {}, z, z, z, z, z, z)

    def _linearise(self, nom: _Nominal, q: np.ndarray) -> None:
        """Eq. (13-14): H, c, the EE and its sensitivity (with the base attitude integrated along the
        horizon, d psi_j / d x_i) at every nominal point; fills ``nom`` in place."""
        c, n, Np = self.config, self.n, self.config.Np
        theta, theta_dot = nom.x0[:n], nom.x0[n:]
        th_all, thd_all = nom.X[:, :n], nom.X[:, n:]
        if c.relinearize:
            th_eval, thd_eval = th_all, thd_all
        else:
            th_eval = np.broadcast_to(theta, th_all.shape)
            thd_eval = np.broadcast_to(theta_dot, thd_all.shape)
        ev = self._evaluate(th_eval, thd_eval, self._psi0_zero, dynamics=True, da=True)
        if c.relinearize and self.kernels == 'numba':
            psi_all, Dpsi, offset, ee, Cy = kernels.linearise(ev, thd_all, nom.psi, q[0:2], c.h, self._wmask2)
            nom.ev, nom.psi_all, nom.Dpsi, nom.offset, nom.ee, nom.Y_nom = ev, psi_all, Dpsi, offset, ee, ee[1:]
            nom.Gy = Cy @ self._Th
            return
        a, da = ev['a'], ev['da']                                 # (Np+1, n), (Np+1, n, n)
        if c.relinearize:
            # psi along the horizon (trapezoid of psi_dot = a . theta_dot) and its sensitivity
            rate = np.einsum('ji,ji->j', a, thd_all)
            psi_all = np.empty(Np + 1)
            psi_all[0] = 0.0
            np.cumsum(0.5 * c.h * (rate[:-1] + rate[1:]), out=psi_all[1:])
            psi_all += nom.psi
            r_vec = np.empty((Np, 2 * n))                         # d rate_i / d x_i
            np.einsum('jim,ji->jm', da[1:], thd_all[1:], out=r_vec[:, :n])
            r_vec[:, n:] = a[1:]
            Dpsi = self._wmask * r_vec[None, :, :]                # (Np, Np, 2n)
        else:
            psi_all = np.full(Np + 1, nom.psi)
            Dpsi = np.zeros((Np, Np, 2 * n))
        pts0 = ev['points']                                       # psi0 = 0 frame
        offset = q[0:2] - rotate(nom.psi, pts0[0, 0])
        ee = rotate(psi_all[:, None], pts0[:, -1:, :])[:, 0] + offset          # (Np+1, 2)
        dee = rotate(psi_all[:, None], np.swapaxes(ev['dpoints'][:, -1], -1, -2))
        dee = np.swapaxes(dee, -1, -2)                            # (Np+1, 2, n)
        jj = self._jj
        if not c.relinearize:
            # frozen Jacobian at the current state: y_j = y_0 + J_g0 (theta_j - theta_0)
            Jg0 = dee[0] + perp(ee[0] - offset)[:, None] * a[0][None, :]
            Y_nom = ee[0] + (th_all[1:] - theta) @ Jg0.T
            Cy = np.zeros((Np, 2, Np, 2 * n))
            Cy[jj - 1, :, jj - 1, :n] = Jg0
        else:
            Y_nom = ee[1:]
            Cy = perp(ee[1:] - offset)[:, :, None, None] * Dpsi[:, None, :, :]   # (Np, 2, Np, 2n)
            Cy[jj - 1, :, jj - 1, :n] += dee[1:]
        nom.ev, nom.psi_all, nom.Dpsi, nom.offset, nom.ee, nom.Y_nom = ev, psi_all, Dpsi, offset, ee, Y_nom
        nom.Gy = Cy.reshape(2 * Np, Np * 2 * n) @ self._Th

    def _cost(self, nom: _Nominal, R: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (15-16) in the increments: ``1/2 dU' P dU + q' dU`` (Gauss-Newton about the nominal);
        brake mode (R None): ``brake_weight ||theta_dot||^2`` over the horizon."""
        c = self.config
        if R is None:
            Td = self._Th[self._brake_rows]
            P = c.brake_weight * Td.T @ Td + self._T_eye
            return P, c.brake_weight * Td.T @ nom.free[self._brake_rows]
        e = (nom.Y_nom - R).ravel() - nom.Gy @ nom.dU_nom
        GQ = nom.Gy.T * self._wq2
        return GQ @ nom.Gy + self._T_eye, GQ @ e

    def _constraints(self, nom: _Nominal, P_du: np.ndarray, q_du: np.ndarray, damp: _Dampers) -> Qp:
        """Eq. (17-20): torque rows with H_j, c_j at the nominal (the mean over each period, as
        applied), state bounds, the damper rows; the whole QP mapped to the inputs U."""
        c, L, n = self.config, self.L, self.n
        nt = len(L.tau_steps)
        ev = nom.ev
        if c.relinearize and self.kernels == 'numba':
            H = cc = None                              # kernels.torque_rows (below) takes the means
        elif c.relinearize:
            ts = L.tau_steps
            H = 0.5 * (ev['H'][ts] + ev['H'][ts + 1])
            cc = 0.5 * (ev['c'][ts] + ev['c'][ts + 1])
        else:
            H, cc = np.broadcast_to(ev['H'][0], (nt, n, n)), np.broadcast_to(ev['c'][0], (nt, n))
        # tau_j = H_j (u_prev + Psi_j dU) + c_j;  dU = D U - w  =>  tau_j = H_j Psi_j D U + c_j
        # (Psi_j w = u_prev for every j: the first block column of Psi_j is the identity)
        Dm, u_prev = self._D, nom.u_prev
        wv = np.zeros(L.n_u)
        wv[:n] = u_prev
        if c.relinearize and self.kernels == 'numba':
            A_tau, base = kernels.torque_rows(ev['H'], ev['c'], L.tau_steps, self._Psi_t, u_prev)
        else:
            A_tau = np.einsum('jab,jbk->jak', H, self._Psi_t).reshape(nt * n, L.n_u)
            base = (np.einsum('jab,b->ja', H, u_prev) + cc).ravel()
        shift_tau = A_tau @ wv
        A_tau_u = A_tau @ Dm
        tmax = self._tmax_rows
        l_tau, u_tau = -tmax - base + shift_tau, tmax - base + shift_tau
        if len(L.bound_state_idx):
            fb = nom.free[L.bound_state_idx] - self._Th[L.bound_state_idx] @ wv
            A_b, l_b, u_b = self._Th_bnd_D, self._bound_lo - fb, self._bound_hi - fb
        else:
            A_b, l_b, u_b = np.zeros((0, L.n_u)), np.zeros(0), np.zeros(0)
        G_u = damp.G @ Dm
        lb_u = damp.lb + damp.G @ wv
        P_u = Dm.T @ P_du @ Dm
        q_u = Dm.T @ (q_du - P_du @ wv)
        return assemble(L, P_u, q_u, A_tau_u, l_tau, u_tau, c.held_torque_weight, A_b, l_b, u_b,
                        damp.rows, G_u, lb_u, damp.weight, c.slack_quadratic, compiled=self.kernels == 'numba')

    def _solve(self, qp: Qp, nom: _Nominal) -> tuple[QpSolution, str]:
        """Solve; DAQP's backstop (PIQP) on anything but optimal; an iterate at the cap (OSQP, PIQP)
        is accepted when primal feasible to 1e-3 in the rows' units."""
        c, n = self.config, self.n
        z0 = None                            # the shifted plan: a warm start only OSQP uses
        if self.solver.name == 'osqp':
            z0 = np.zeros(qp.P.shape[0])
            z0[:self.L.n_u] = (nom.u_prev[None, :] + np.cumsum(nom.dU_nom.reshape(c.Nc, n), axis=0)).ravel()
        if self.solver.name == 'daqp':
            start = self._working_set if self.warm_start else None
            r, m = qp.n_damper, qp.A.shape[0]
            if self.generate_rows and r > self.generate_rows_above:
                seed = self.L.seed_damper_rows(qp.rows[m - 2 * r:m - r], compiled=self.kernels == 'numba')
                sol = solve_generating_rows(self.solver, qp, seed, start)
            else:
                sol = self.solver.solve(qp, start=start)
            self._working_set = None
            if sol.active_rows is not None:
                self._working_set = self.L.shift_working_set(sol.active_rows, sol.active_lower)
        else:
            sol = self.solver.solve(qp, z0)
        if sol.status != 'solved' and self.backstop is not None:
            self.counters['backstop_used'] += 1
            b = self.backstop.solve(qp, z0)
            sol = b._replace(iterations=sol.iterations + b.iterations,
                             solve_time_s=sol.solve_time_s + b.solve_time_s)
        status = sol.status
        if sol.z is not None and status in ('max_iter_reached', 'time_limit_reached'):
            if violation(qp, sol.z) <= 1e-3:
                self.counters['max_iter_accepted'] += 1
                status = 'accepted_' + status
        return sol, status

    def _torque(self, q, qd, t_start, nom: _Nominal, qp: Qp, sol: QpSolution, status_name: str,
                damp: _Dampers, shaped: int) -> StepResult:
        """Eq. (3): the torque of the mean of H and c over the period for the plan's u_0 (accepted
        solution), else the fallback; always finite and clamped to the limits."""
        c, L, n = self.config, self.L, self.n
        accepted = status_name.startswith('accepted_')
        status = STATUS_CODES[status_name.removeprefix('accepted_')]
        ok = sol.z is not None and np.isfinite(sol.z).all() and (
            accepted or status_name in ('solved', 'solved_inaccurate'))
        if not ok:
            self.counters['qp_failed'] += 1
            hint = None
            if sol.z is not None and np.isfinite(sol.z).all() and status_name in (
                    'max_iter_reached', 'time_limit_reached'):
                hint = sol.z[:n].copy()                  # the iterate's u_0 (not converged)
            return self._fallback(q, qd, t_start, status, sol.iterations, sol.raw_status,
                                  sol.solve_time_s, ev=nom.ev, rows=self._first_step_rows(damp, nom.u_prev),
                                  hint=hint, shaped=shaped)
        z = sol.z
        U = z[:L.n_u]
        dU = self._D @ U
        dU[:n] -= nom.u_prev
        u0 = U[:n].copy()
        ev = nom.ev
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
            return self._fallback(q, qd, t_start, STATUS_CODES['non_finite'], sol.iterations,
                                  sol.raw_status, sol.solve_time_s, ev=ev)
        # accept: store the plan
        self._dU = dU.copy()
        self._u_prev = u0.copy()
        self._plan_valid = True
        self._plan_U = (nom.u_prev[None, :] + (self._Psi @ dU).reshape(c.Np, n))
        self._plan_shift = 0
        self._safe_steps = 0
        Y = (nom.Y_nom.ravel() + nom.Gy @ (dU - nom.dU_nom)).reshape(c.Np, 2)
        dmin_lin = damp.dlin(dU) if damp.dlin is not None else damp.min_clearance
        slack = z[qp.slack_cols] if qp.slack_cols is not None else np.zeros(0)
        return StepResult(tau=tau, u=u0, status=status, fallback=FALLBACK_CODES['none'],
                          solve_time_s=sol.solve_time_s, iterations=int(sol.iterations),
                          active_dampers=int(damp.rows.size), min_predicted_clearance=float(dmin_lin),
                          clamped=clamped, predicted_ee=Y, osqp_status=int(sol.raw_status),
                          step_time_s=time.perf_counter() - t_start,
                          mode=MODE_CODES['brake' if self._brake_mode else 'track'],
                          max_slack=float(slack.max()) if slack.size else 0.0, shaped_points=shaped)

    # ------------------------------------------------------------------ dampers (Eq. 21)
    def _dampers(self, nom: _Nominal, obs: np.ndarray) -> _Dampers:
        """The active damper rows (Eq. 21) in dU, their lower bounds and the rows' slack weights."""
        c, L, n = self.config, self.L, self.n
        none = self._no_dampers
        if L.n_pairs == 0 or obs.shape[0] == 0:
            return none
        if self.kernels == 'numba':
            return self._dampers_compiled(nom, obs)
        ev, psi_all, Xall, Dpsi, dU_nom = nom.ev, nom.psi_all, nom.X, nom.Dpsi, nom.dU_nom
        steps = L.damp_steps
        nd = len(steps)
        d_u = c.d_uf + c.damper_margin
        # nearest obstacles first (clearance at the current state), at most max_obstacles
        if obs.shape[0] > 1:                  # (a single obstacle needs no ordering)
            ev_now = {k: ev[k][0:1] for k in ('points', 'dpoints', 'corners', 'a')}
            ob0 = np.concatenate([obs[:, 0:2] - nom.offset, obs[:, 4:5]], axis=1)
            cl0 = self._clearances(ev_now, psi_all[0:1], ob0[None])
            order = np.argsort(cl0.d[0].min(axis=1), kind='stable')[:L.n_obs]
            obs = obs[order]
        m = obs.shape[0]
        # obstacle centres at the damper steps (constant velocity), in the CoM frame
        tj = steps * c.h
        oc = obs[None, :, 0:2] + tj[:, None, None] * obs[None, :, 2:4] - nom.offset       # (nd, m, 2)
        ob = np.empty((nd, m, 3))
        ob[..., 0:2] = oc
        ob[..., 2] = obs[:, 4]
        # nominal clearances at the damper steps; the derivatives of d_dot (forward differences
        # below) are needed only where a row is active
        cl = self._clearances({key: ev[key][steps] for key in ('points', 'dpoints', 'corners', 'a')},
                        psi_all[steps], ob)
        speed = np.sqrt(obs[:, 2] * obs[:, 2] + obs[:, 3] * obs[:, 3])   # (m,)
        xi_e = np.maximum(c.xi, c.closing_gain * speed)
        # activation distance: the damper lets a body approach at xi_e and stops it over D_e, a
        # deceleration xi_e^2 / D_e <= brake_accel; and D_e is at least the distance the body,
        # closing in at its current speed, needs to stop with the deceleration its torques can give
        D_e = np.maximum(c.d_if - d_u, xi_e ** 2 / c.brake_accel)[:, None]            # (m, 1)
        a_brk = None
        if c.stopping_activation or c.damper_braking:
            stop, cap = self._stopping_distance(ev, cl, steps[0], obs, Xall[steps[0], n:], with_cap=True,
                                                psi=psi_all[steps[0]])
            a_brk = c.braking_share * np.minimum(c.brake_accel, cap)  # (m, B) [m/s^2]
        if c.stopping_activation:
            D_e = np.maximum(D_e, stop)
        else:
            D_e = np.broadcast_to(D_e, cl.d.shape[1:])
        dnom = cl.d                                                 # (nd, m, B)
        act = dnom <= (d_u + D_e)[None]
        dmin = float(dnom.min())
        if not act.any():
            return _Dampers(none.rows, none.pairs, none.G, none.lb, none.weight, dmin, None)
        # only the obstacles with an active row and the damper steps with one go on (the cost of
        # the rows then follows the active rows, not the obstacles in view)
        oa = np.flatnonzero(act.any(axis=(0, 2)))
        ks = np.flatnonzero(act.any(axis=(1, 2)))
        if ks.size == nd and oa.size == m:
            sub, act_s, ob_s = cl, act, ob
        else:
            ix = np.ix_(ks, oa)
            sub, act_s, ob_s = BodyClearance(*(f[ix] for f in cl)), act[ix], ob[ix]
        rows_idx, pairs, G, lb, d_r, Gd, braking = self._active_damper_rows(
            nom, sub, act_s, ks, oa, obs[oa], ob_s, xi_e[oa], D_e[oa], d_u,
            a_brk[oa] if c.damper_braking else None)
        w = row_weights(d_r, braking, c)
        rest = float(dnom[~act].min()) if (~act).any() else math.inf

        def dlin(dU: np.ndarray) -> float:
            # smallest linearised clearance of the active rows; the nominal one of the others
            return float(min(np.min(d_r + Gd @ (dU - dU_nom)), rest))
        return _Dampers(rows_idx, pairs, G, lb, w, dmin, dlin)

    def _dampers_compiled(self, nom: _Nominal, obs: np.ndarray) -> _Dampers:
        """``_dampers`` (with ``_stopping_distance`` and ``_active_damper_rows``) by two compiled calls
        (``kernels.damper_prepare``, ``kernels.damper_select``), which call the kernels the former
        compiled path called one by one (clearances, stopping distance, model, damper rows) with the
        same arguments; the products with BLAS (the closing speed, ``X Theta``, ``row_u dU_nom``) stay
        numpy's, on arrays of the same shapes and row order (BLAS rounds differently by position and
        shape), so the answer is the former compiled path's bit for bit, and the numpy path's to
        rounding (``tests/test_kernels.py``)."""
        c, L, n = self.config, self.L, self.n
        ev, steps, dU_nom = nom.ev, L.damp_steps, nom.dU_nom
        d_u = c.d_uf + c.damper_margin
        want_stop = c.stopping_activation or c.damper_braking
        obs_s, ob, cl, nJ, cap = kernels.damper_prepare(
            ev, nom.psi_all, nom.offset, np.ascontiguousarray(obs), steps, c.h, L.n_obs, want_stop, self.tau_max,
            c.stopping_decel_share, _BRAKE_FLOOR)
        stop = cap
        if want_stop:
            v = np.maximum(nJ @ nom.X[steps[0], n:] - np.einsum('mbx,mx->mb', cl.normal[0], obs_s[:, 2:4]), 0.0)
            stop = v * v / cap
            if c.stopping_swing:                  # as _stopping_distance (numpy, like the closing speed)
                s0 = steps[0]
                vs = swing_approach_speed(cl.normal[0], cl.jg[0], cl.d[0], ev['points'][s0], nom.psi_all[s0],
                                          ev['a'][s0], nom.X[s0, n:], obs_s)
                stop = np.maximum(stop, vs * vs / cap)
        X2, const, d_r, braking, rows, pairs, o, w, dmin, rest, any_rest = kernels.damper_select(
            self.bm, nom.X, ev, nom.psi_all, steps, nom.Dpsi, obs_s, ob, cl, stop, cap, c, d_u, 1e-6,
            L.rows_damp.start)
        if not rows.size:
            none = self._no_dampers
            return _Dampers(none.rows, none.pairs, none.G, none.lb, none.weight, dmin, None)
        r = rows.size
        both = X2 @ self._Th
        row_u, Gd = both[:r], both[r:]
        lb = -const + row_u @ dU_nom
        d_o, Gd_o = d_r[o], Gd[o]
        rest = rest if any_rest else math.inf

        def dlin(dU: np.ndarray) -> float:
            # smallest linearised clearance of the active rows; the nominal one of the others
            return float(min(np.min(d_o + Gd_o @ (dU - dU_nom)), rest))
        return _Dampers(rows[o], pairs[o], row_u[o], lb[o], w, dmin, dlin)

    def _stopping_distance(self, ev, cl, step, obs, thd, with_cap: bool = False, psi: float = 0.0):
        """(m, B) distance [m] each body needs to stop closing in on each obstacle at horizon ``step``:
        ``v^2 / a`` with ``v`` the closing speed ``-d_dot`` and ``a`` a share ``stopping_decel_share`` of the
        deceleration the torque limits can give its nearest point away from the obstacle. With
        ``stopping_swing`` ``v`` is, for a link whose nearest point is inside the segment and not
        moving away, the closing speed it reaches as it swings onto the obstacle
        (:func:`swing_approach_speed`; ``psi`` the base attitude at ``step``, which that test of the
        segment direction needs).

        With ``theta_ddot = H^-1 (tau - c)`` the normal acceleration of the point is ``-g (tau - c)``,
        ``g = nv^T J_g H^-1``; over the torque box its worst-case reach is ``sum |g_i| tau_max_i -
        |g c|`` (the bias may work against it; the velocity-product terms of ``J_g`` are left out).
        ``thd`` (n,) the joint rates at ``step``. ``v^2 / a`` (not ``v^2 / 2a``): the damper's exponential approach decelerates hardest at
        activation, ``xi^2 / D``, with ``xi >= v`` there. ``with_cap``: return ``(distance, a)``, ``a``
        (m, B) the deceleration [m/s^2] (used by ``damper_braking``).
        """
        H, cb = ev['H'][step], ev['c'][step]
        if self.kernels == 'numba':
            stop, cap = kernels.stopping_distance(H, cb, cl.normal[0], cl.jg[0], thd, obs[:, 2:4], self.tau_max,
                                                  self.config.stopping_decel_share, _BRAKE_FLOOR)
        else:
            nrm = cl.normal[0]
            nJ = np.einsum('mbx,mbxk->mbk', nrm, cl.jg[0])                   # (m, B, n)
            g = np.linalg.solve(H, nJ.reshape(-1, self.n).T).T.reshape(nJ.shape)   # nJ H^-1 (H sym.)
            cap = np.maximum(self.config.stopping_decel_share * (np.abs(g) @ self.tau_max - np.abs(g @ cb)),
                             _BRAKE_FLOOR)
            v = np.maximum(nJ @ thd - np.einsum('mbx,mx->mb', nrm, obs[:, 2:4]), 0.0)   # -d_dot
            stop = v * v / cap
        if self.config.stopping_swing:
            v = swing_approach_speed(cl.normal[0], cl.jg[0], cl.d[0], ev['points'][step], psi, ev['a'][step],
                                     thd, obs)
            stop = np.maximum(stop, v * v / cap)
        return (stop, cap) if with_cap else stop

    def _active_damper_rows(self, nom: _Nominal, cl: BodyClearance, act, ks, oa, obs, ob, xi_e, D_e, d_u,
                            a_brk=None):
        """The active damper rows: ``cl``, ``act`` (nk, ma, B), ``obs``, ``ob``, ``xi_e``, ``D_e`` of
        the damper steps ``steps[ks]`` and the obstacles ``oa`` with an active row; ``a_brk`` (ma, B)
        the braking deceleration of ``damper_braking`` (None: the constant gain ``xi_e / D_e``).

        Returns ``(rows, pairs, G, lb, d, Gd, braking)``: full-layout row index, (obstacle, body) pair
        index, ``G dU + s >= lb`` ((r, n_u), (r,)), the nominal clearance of each row [m], its gradient
        ``d d / d dU`` (r, n_u), and whether the row's gain is the braking curve's (``damper_braking``:
        ``braking_gain`` >= ``xi_e / D_e``), in the layout's row order.
        """
        c, L, n = self.config, self.L, self.n
        ev, psi_all, Xall, Dpsi, dU_nom = nom.ev, nom.psi_all, nom.X, nom.Dpsi, nom.dU_nom
        steps = L.damp_steps
        nd, B = len(steps), L.n_bodies
        sk = steps[ks]
        nk = len(ks)
        # one clearances call for the n theta-perturbed and the psi-perturbed states (forward
        # differences of d_dot below): batch axis p = [theta_1..n, psi]
        eps = 1e-6
        thj = Xall[sk, :n]
        thp = thj[:, None, :] + eps * np.eye(n)[None, :, :]      # (nk, n, n)
        evp = self._evaluate(thp, np.zeros_like(thp), np.zeros(thp.shape[:-1]), dynamics=False,
                               with_a=True)
        evb = {}
        for key in ('points', 'dpoints', 'corners', 'a'):
            nomv = ev[key][sk]
            arr = np.empty((nk, n + 1) + nomv.shape[1:])
            arr[:, :n] = evp[key]
            arr[:, n] = nomv
            evb[key] = arr
        psi_s = psi_all[sk]
        psib = np.empty((nk, n + 1))
        psib[:] = psi_s[:, None]
        psib[:, n] = psi_s + eps
        clb = self._clearances(evb, psib, np.broadcast_to(ob[:, None], (nk, n + 1) + ob.shape[1:]))
        # only the active (step, obstacle, body) rows from here on
        jk, om, bb = np.nonzero(act)
        s1 = sk[jk] - 1                                           # horizon index of the row's state
        thd = Xall[sk, n:][jk]                                    # (r, n)
        if self.kernels == 'numba':
            X2, d_r, ddot_nom, gain, braking = kernels.damper_rows(
                jk, om, bb, s1, thd, obs[:, 2:4], cl, clb, Dpsi, xi_e, D_e, a_brk, d_u, c.h, eps)
            both = X2 @ self._Th
        else:
            both, d_r, ddot_nom, gain, braking = self._damper_row_data(cl, clb, jk, om, bb, s1, thd, obs, Dpsi,
                                                                       xi_e, D_e, a_brk, d_u, eps)
        row_u, Gd = both[:jk.size], both[jk.size:]                # (r, n_u) each
        const = ddot_nom + gain * (d_r - d_u)                     # row . dX + const + s >= 0
        lb = -const + row_u @ dU_nom                              # row_u dU + s >= lb
        pairs = oa[om] * B + bb
        rows = L.rows_damp.start + pairs * nd + ks[jk]
        o = np.argsort(rows)                                      # the layout's row order
        return rows[o], pairs[o], row_u[o], lb[o], d_r[o], Gd[o], braking[o]

    def _damper_row_data(self, cl, clb, jk, om, bb, s1, thd, obs, Dpsi, xi_e, D_e, a_brk, d_u, eps):
        """The rows' gradients (numpy reference of ``kernels.damper_rows``): ``(both, d, d_dot, gain,
        braking)``, ``both`` (2r, n_u) the rows in dU stacked over their clearance gradients."""
        c, n = self.config, self.n
        # contiguous copies: the same memory layout (and so the same reduction order) as separate calls
        clp, clq = (BodyClearance(*(np.ascontiguousarray(f[:, sel]) for f in clb))
                    for sel in (slice(0, n), n))
        r_ = np.arange(jk.size)
        vo_ = obs[om, 2:4]                                        # (r, 2)
        nrm, jg = cl.normal[jk, om, bb], cl.jg[jk, om, bb]        # (r, 2), (r, 2, n)
        # velocity part: d_dot = nv^T (v_o - Jg theta_dot)
        nJ = np.einsum('rx,rxk->rk', nrm, jg)                     # (r, n)
        ddot_nom = np.einsum('rx,rx->r', nrm, vo_) - np.einsum('rk,rk->r', nJ, thd)
        # d_dot's own dependence on theta_j and psi_j (normal and J_g move): forward differences
        pn, pj = clp.normal[jk, :, om, bb], clp.jg[jk, :, om, bb]  # (r, n, 2), (r, n, 2, n)
        ddot_p = np.einsum('rpx,rx->rp', pn, vo_) - np.einsum('rpx,rpxk,rk->rp', pn, pj, thd)
        dddot_dth = (ddot_p - ddot_nom[:, None]) / eps            # (r, n)
        qn, qj = clq.normal[jk, om, bb], clq.jg[jk, om, bb]
        ddot_q = np.einsum('rx,rx->r', qn, vo_) - np.einsum('rx,rxk,rk->r', qn, qj, thd)
        dddot_dpsi = (ddot_q - ddot_nom) / eps
        # clearance gradient d d_j / d X: theta_j slot + psi sensitivity
        dd_dX = cl.dd_dpsi[jk, om, bb][:, None, None] * Dpsi[s1]   # (r, Np, 2n)
        dd_dX[r_, s1, :n] += cl.dd_dtheta[jk, om, bb]
        gain = xi_e[om] / D_e[om, bb]                              # (r,)
        d_r = cl.d[jk, om, bb]
        braking = np.zeros(jk.size, bool)
        if a_brk is not None:
            k_brk = braking_gain(d_r - d_u, a_brk[om, bb], c.h)
            braking = k_brk >= gain                                # the row is the braking curve
            gain = np.maximum(gain, k_brk)
        # row . dX = gain dd/dX - nJ (theta_dot_j slot) + d d_dot / d psi_j Dpsi_j + d d_dot / d theta_j
        row_x = gain[:, None, None] * dd_dX + dddot_dpsi[:, None, None] * Dpsi[s1]
        row_x[r_, s1, n:] -= nJ
        row_x[r_, s1, :n] += dddot_dth
        nX = c.Np * 2 * n
        both = np.concatenate([row_x.reshape(-1, nX), dd_dX.reshape(-1, nX)]) @ self._Th
        return both, d_r, ddot_nom, gain, braking

    # ------------------------------------------------------------------ fallbacks
    def _first_step_rows(self, damp: _Dampers, u_prev: np.ndarray):
        """The active damper rows of the first horizon step as ``G u_0 >= b`` (None: none)."""
        L = self.L
        if not damp.rows.size or L.damp_steps[0] != 1:
            return None
        first = (damp.rows - L.rows_damp.start) % len(L.damp_steps) == 0
        if not first.any():
            return None
        G = damp.G[first, :self.n]
        return G.copy(), damp.lb[first] + G @ u_prev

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
            self._dU = np.zeros(self.L.n_u)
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
            self._dU = np.zeros(self.L.n_u)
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


def warm_up_steps(model: FfsmModel, config: NmpcConfig) -> float:
    """Run a throwaway controller through a tracking step near an obstacle and a braking step, so
    the first control step of a run does not pay the process's first-call costs (the QP solver's
    first solve, the kernels' first dispatch, lazy imports: 17 ms measured on the node's first
    realtime step, against 0.8 ms after). The caller's own controller is untouched. Returns the
    wall time spent [s]."""
    from ffsm_model.model import configuration_at_rest, end_effector_position
    t0 = time.perf_counter()
    ctrl = NmpcController(model, config)
    q = configuration_at_rest(model, np.full(model.n, 0.5))
    qd = np.zeros(model.dof)
    ee = end_effector_position(model, q)
    R = np.tile(ee + 0.01, (config.Np, 1))
    obstacle = np.array([[ee[0] + 0.3, ee[1], -0.2, 0.0, 0.1]])
    ctrl.step(0.0, q, qd, R, obstacle)
    ctrl.step(config.h, q, qd, R, obstacle, mode='brake')
    return time.perf_counter() - t0
