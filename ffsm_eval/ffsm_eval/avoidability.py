"""Avoidability with evidence: did a collision-free motion exist at all, and how far must the EE
leave the reference for it? (pure: numpy + CasADi/IPOPT, no rclpy; docs/avoidability.md)

For a closed-loop run that came below ``d_uf``, :func:`check_avoidability` takes the plant state a
little before the contact and searches, offline and with full knowledge of the obstacle motion, for
a torque sequence over a long window (2-3 s) that keeps every body at least ``d_uf`` from every
obstacle:

* **model** -- the free-floating system reduced to the system CoM frame: the CoM moves at its
  constant velocity (linear momentum ``p`` is conserved, nothing pushes the base), the base
  attitude ``psi0`` is a state, and the joints obey Routh's reduction of the kinetic energy with the
  conserved angular momentum ``L`` about the CoM (``L = 0`` gives Eq. (3) of the paper exactly:
  ``tau = H theta_dd + c``). The symbolic kinetic energy is the IPOPT peer's
  (``peer_ipopt.SymbolicModel``, checked against ``ffsm_model.model``). State
  ``x = [theta (n), theta_dot (n), psi0]``; every world position is ``com(t) + R(psi0) s(theta)``,
  so the base translates and rotates as the plant's does;
* **transcription** -- multiple shooting, one torque per ``dt`` held constant (zero-order hold, like
  the plant), two RK4 steps per interval; torque bounds ``|tau_i| <= tau_max_i``;
* **clearance** -- exact planar geometry, checked at every node and every interval midpoint: links
  as segments (the distance to the clamped projection, continuously differentiable), the base as
  its rectangle (signed distance of the obstacle centre to the rotated box), obstacles as discs,
  ``clearance = distance - radius``;
* **phase 1 (feasibility)** from each initial guess (tracking, braking, the recorded torques, zero
  torque, an elbow flip, seeded random torques): maximise the smallest clearance ``z`` over the
  window (capped a little above ``d_uf``, with a small torque regulariser);
* **phase 2 (the yardstick for detours)** from every phase-1 motion that reached ``d_uf``: minimise
  the largest EE deviation ``max_k |ee_k - r_k|`` subject to clearance ``>= d_uf + margin``;
* **verification** -- every motion found is replayed on the real plant (``ffsm_sim.plant.Plant``,
  the full base + arm dynamics, RK4 at ``plant_substep``, the found torques held per ``dt``) and
  its clearance recomputed at every plant substep with an independent geometry
  (``ffsm_model.geometry`` on ``ffsm_model.model`` kinematics). Only a verified motion proves
  ``'avoidable'``; a motion the plant disagrees with is re-solved with a larger margin, then
  discarded.

A motion that keeps ``d_uf`` over the window may still run into trouble after it (nothing is
asked of the final state): the window should extend a second or more past the contact.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_model.clearance import body_clearances

__all__ = ['AvoidabilityResult', 'VerifiedMotion', 'check_avoidability', 'min_deviation',
           'verify_motion', 'clearance_history', 'reduced_state', 'GUESS_KINDS']

GUESS_KINDS = ('track', 'brake', 'recorded', 'elbow_flip', 'zero', 'random')
"""Initial guesses in the order they are tried (``recorded`` only when torques are given; then
``zero`` comes after ``elbow_flip``; ``random`` repeats with new seeds to fill ``n_guesses``)."""

_EPS_D2 = 1e-10           # [m^2] smoothing of sqrt at distance 0 (error <= 1e-5 m there only)


# --------------------------------------------------------------------------------------------
# results

@dataclass(frozen=True)
class VerifiedMotion:
    """A torque sequence replayed on the real plant, with the true geometry.

    Attributes:
        tau: (N, n) torques, each held over ``dt`` [N m].
        t: (K+1,) plant sample times (every plant substep) [s].
        q: (K+1, 3+n) plant states at ``t``.
        clearance: (K+1,) smallest clearance over bodies and obstacles at ``t`` [m] (inf: none).
        deviation: (K+1,) ``|ee(t) - reference(t)|`` [m].
        min_clearance: ``clearance.min()`` [m].  max_deviation: ``deviation.max()`` [m].
        clearance_by_body: (1+n,) min clearance of the base and of links 1..n [m].
        clearance_by_obstacle: (m,) min clearance per obstacle [m].
        ok: ``min_clearance >= d_uf`` and every value finite.
    """
    tau: np.ndarray
    t: np.ndarray
    q: np.ndarray
    clearance: np.ndarray
    deviation: np.ndarray
    min_clearance: float
    max_deviation: float
    clearance_by_body: np.ndarray
    clearance_by_obstacle: np.ndarray
    ok: bool


@dataclass(frozen=True)
class AvoidabilityResult:
    """Outcome of :func:`check_avoidability`.

    Attributes:
        verdict: ``'avoidable'`` (a motion with clearance >= d_uf over the window was found and
            verified on the plant) or ``'likely_unavoidable'`` (none from any guess).
        best_clearance_m: the largest verified min clearance over the window of all motions found
            [m] (phase 1 caps its objective a little above ``d_uf``, so for an avoidable case this
            is "at least d_uf", not the largest clearance possible).
        min_deviation_m: max |EE - reference| over the window of the verified collision-free
            motion closest to the reference [m] (nan if none). Includes the deviation at ``t0``.
        guesses_tried: initial guesses whose phase 1 was solved.
        solve_time_s: wall time of the whole call [s].
        t0, duration: the window [s] (``duration`` rounded to whole ``dt``).
        reason: ``'verified_motion'``, ``'no_feasible_motion'`` or
            ``'initial_clearance_below_d_uf'`` (then no motion can help: proven unavoidable).
        initial_clearance_m: true clearance at ``t0`` [m].
        detail: per-guess and per-phase records (status, optimiser objective, verified clearance
            and deviation, timings), margins, the model check; plain Python types.
        motion: the verified motion behind ``min_deviation_m`` (or the best phase-1 motion when no
            phase-2 solve verified), None when nothing verified.
    """
    verdict: str
    best_clearance_m: float
    min_deviation_m: float
    guesses_tried: int
    solve_time_s: float
    t0: float
    duration: float
    detail: dict = field(default_factory=dict)
    reason: str = ''
    initial_clearance_m: float = math.nan
    motion: VerifiedMotion | None = field(default=None, repr=False, compare=False)


# --------------------------------------------------------------------------------------------
# true geometry (independent of the CasADi model)

# Clearance of every body to every obstacle along a state history, q (K, 3+n), obstacles (K, m, 5) ->
# (K, m, 1+n) [m]: column 0 the base rectangle, 1..n the link segments (the one definition).
clearance_history = body_clearances


def verify_motion(model: fm.FfsmModel, q0: np.ndarray, qd0: np.ndarray, t0: float,
                  tau: np.ndarray, dt: float, obstacles: Callable[[float], np.ndarray],
                  reference: Callable[[float], np.ndarray], d_uf: float,
                  plant_substep: float = 0.002) -> VerifiedMotion:
    """Replay ``tau`` (N, n), each row held over ``dt`` [s], on ``ffsm_sim.plant.Plant`` from
    ``(q0, qd0)`` at ``t0`` and measure the true clearance and EE deviation at every plant substep
    (``dt`` split into equal RK4 steps of at most ``plant_substep`` [s])."""
    from ffsm_sim.plant import Plant     # the harness's plant; the optimiser never uses it

    tau = np.asarray(tau, float).reshape(-1, model.n)
    sub = max(1, math.ceil(dt / plant_substep - 1e-9))
    h = dt / sub
    plant = Plant(model, dt_substep=h, substeps=1, q0=q0, qd0=qd0, t0=t0)
    N = len(tau)
    K = N * sub
    ts = t0 + h * np.arange(K + 1)
    qs = np.empty((K + 1, model.dof))
    qs[0] = plant.q
    j = 0
    finite = True
    for k in range(N):
        for _ in range(sub):
            j += 1
            try:
                qs[j] = plant.step(tau[k])[0]
            except (ValueError, np.linalg.LinAlgError):
                qs[j:] = np.nan
                finite = False
                break
        if not finite:
            break
    finite = finite and bool(np.all(np.isfinite(qs)))
    obs = np.stack([_obstacles_at(obstacles, t) for t in ts])
    m = obs.shape[1]
    ref = np.stack([np.asarray(reference(t), float).reshape(2) for t in ts])
    if finite:
        C = clearance_history(model, qs, obs)
        dev = np.linalg.norm(fm.end_effector_position(model, qs) - ref, axis=1)
    else:
        C = np.full((K + 1, m, 1 + model.n), -np.inf)
        dev = np.full(K + 1, np.inf)
    cl = C.min(axis=(1, 2)) if m else np.full(K + 1, np.inf)
    by_body = C.min(axis=(0, 1)) if m else np.full(1 + model.n, np.inf)
    by_obs = C.min(axis=(0, 2)) if m else np.zeros(0)
    mc = float(cl.min())
    return VerifiedMotion(tau=tau.copy(), t=ts, q=qs, clearance=cl, deviation=dev, min_clearance=mc,
                          max_deviation=float(dev.max()), clearance_by_body=by_body,
                          clearance_by_obstacle=by_obs, ok=bool(finite and mc >= d_uf))


def _obstacles_at(obstacles: Callable[[float], np.ndarray], t: float) -> np.ndarray:
    o = np.asarray(obstacles(t), float)
    if o.size == 0:
        return np.zeros((0, 5))
    if o.ndim != 2 or o.shape[1] != 5:
        raise ConfigError('obstacles', f'must return an (m, 5) array [x, y, vx, vy, radius], '
                                       f'got shape {o.shape} at t = {t:.3f} s')
    if not np.all(np.isfinite(o)):
        raise ConfigError('obstacles', f'returned non-finite values at t = {t:.3f} s')
    if np.any(o[:, 4] < 0):
        raise ConfigError('obstacles', f'radius must be >= 0 at t = {t:.3f} s', o[:, 4].min())
    return o


# --------------------------------------------------------------------------------------------
# the reduced state of the plant

def reduced_state(model: fm.FfsmModel, q: np.ndarray, qd: np.ndarray):
    """``(x, L, com, v_com)`` of a plant state: ``x = [theta, theta_dot, psi0]``, the angular
    momentum about the system CoM ``L`` [kg m^2/s], the CoM position (2,) [m] and its (constant)
    velocity (2,) [m/s]."""
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    n = model.n
    px, py, lz = fm.momentum(model, q, qd)
    com = fm.system_com(model, q)
    L = float(lz - (com[0] * py - com[1] * px))
    v_com = np.array([px, py]) / model.total_mass
    x = np.concatenate([q[3:3 + n], qd[3:3 + n], [q[2]]])
    return x, L, com, v_com


# --------------------------------------------------------------------------------------------
# symbolic dynamics, geometry and the two NLPs (built once per model / size, then cached)

class _Dyn:
    """CasADi functions of the CoM-frame model (see the module docstring)."""

    def __init__(self, model: fm.FfsmModel) -> None:
        from ffsm_eval.symbolic import SymbolicModel, ensure_casadi
        ca = self.ca = ensure_casadi()
        self.model = model
        n = self.n = model.n
        self.nx = 2 * n + 1
        sm = self.sm = SymbolicModel(model)
        th = ca.SX.sym('theta', n)
        thd = ca.SX.sym('theta_dot', n)
        psi = ca.SX.sym('psi0')
        L = ca.SX.sym('L')
        tau = ca.SX.sym('tau', n)
        W00, W0 = sm.W_psi(th)
        H = sm.H(th)
        # Routhian of the cyclic psi0: R = 1/2 thd' H thd + L (W0 . thd) / W00 - L^2 / (2 W00);
        # d/dt dR/dthd - dR/dth = tau, with dR/dthd = H thd + L W0 / W00
        R = 0.5 * ca.dot(thd, ca.mtimes(H, thd)) + L * ca.dot(W0, thd) / W00 - L ** 2 / (2 * W00)
        p = ca.gradient(R, thd)
        thdd = ca.solve(H, tau + ca.gradient(R, th) - ca.jtimes(p, th, thd))
        psid = (L - ca.dot(W0, thd)) / W00
        x = ca.vertcat(th, thd, psi)
        xdot = ca.cse(ca.vertcat(thd, thdd, psid))
        f = ca.Function('f', [x, tau, L], [xdot])
        h = ca.SX.sym('h')

        def rk4(xx: Any) -> Any:
            k1 = f(xx, tau, L)
            k2 = f(xx + h / 2 * k1, tau, L)
            k3 = f(xx + h / 2 * k2, tau, L)
            k4 = f(xx + h * k3, tau, L)
            return xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x_mid = rk4(x)
        x_end = rk4(x_mid)
        # one shooting interval of length 2 h: (midpoint, end)
        self.step = ca.Function('step', [x, tau, L, h], [x_mid, x_end])
        self.f = f
        com = ca.SX.sym('com', 2)
        self.ee = ca.Function('ee', [x, com], [com + sm.ee(psi, th)])
        self.joints = ca.Function('joints', [x, com], [com + sm.joints(psi, th)])   # (2, n+1)
        # generalized Jacobian at L = 0 (for the tracking guess): d ee / d theta + d ee / d psi0 a'
        ee_rel = sm.ee(psi, th)
        Jg = ca.jacobian(ee_rel, th) + ca.mtimes(ca.jacobian(ee_rel, psi), sm.a(th).T)
        self.jg = ca.Function('jg', [x], [Jg])
        self.H = sm.H
        self.c = sm.c
        self._clear: dict[int, Any] = {}

    def clearance_fn(self, m: int) -> Any:
        """``(x, com (2,), obs (5 m,)) -> (m (1+n),)`` clearances, obstacle-major, body 0 the base."""
        if m in self._clear:
            return self._clear[m]
        ca, sm, n = self.ca, self.sm, self.n
        x = ca.SX.sym('x', self.nx)
        com = ca.SX.sym('com', 2)
        obs = ca.SX.sym('obs', 5 * m)
        th, psi = x[:n], x[2 * n]
        J = com + sm.joints(psi, th)
        bc = com + sm.base(psi, th)
        hw, hh = 0.5 * self.model.base_size[0], 0.5 * self.model.base_size[1]
        cp, sp = ca.cos(psi), ca.sin(psi)
        out = []
        for o in range(m):
            c = obs[5 * o:5 * o + 2]
            r = obs[5 * o + 4]
            d = c - bc
            lx = cp * d[0] + sp * d[1]
            ly = -sp * d[0] + cp * d[1]
            ex, ey = ca.fabs(lx) - hw, ca.fabs(ly) - hh
            d_out = ca.sqrt(ca.fmax(ex, 0) ** 2 + ca.fmax(ey, 0) ** 2 + _EPS_D2)
            d_in = ca.fmin(ca.fmax(ex, ey), 0)
            out.append(d_out + d_in - r)
            for i in range(n):
                a, b = J[:, i], J[:, i + 1]
                ab = b - a
                s = ca.fmin(ca.fmax(ca.dot(c - a, ab) / ca.dot(ab, ab), 0), 1)
                e = c - a - s * ab
                out.append(ca.sqrt(ca.dot(e, e) + _EPS_D2) - r)
        fn = ca.Function('clear', [x, com, obs], [ca.vertcat(*out)])
        self._clear[m] = fn
        return fn


class _Nlp:
    """Both phases for one (model, N, m, dt), Hermite-Simpson collocation with a torque held per
    interval. Decision vector ``w = [vec(X) (nx (N+1)), vec(Xm) (nx N), vec(Us) (n N), z]``:
    node states ``X_k`` at ``t0 + k dt``, midpoint states ``Xm_k`` at ``t0 + (k + 1/2) dt``,
    ``U = tau_max * Us``. Interval k: ``Xm_k = (X_k + X_k+1) / 2 + dt/8 (f(X_k) - f(X_k+1))``,
    ``X_k+1 = X_k + dt/6 (f(X_k) + 4 f(Xm_k) + f(X_k+1))``, every f with ``U_k``. Parameter
    vector ``P = [x0, L, com_mid (2 N), com_end (2 N), obs_mid (5 m N), obs_end (5 m N),
    ref_end (2 N), tau_max (n)]`` (``_end``: node k+1 of interval k)."""

    def __init__(self, dyn: _Dyn, N: int, m: int, dt: float, max_cpu_time: float,
                 max_iter: int, expand: bool = False) -> None:
        ca = dyn.ca
        n, nx = dyn.n, dyn.nx
        self.n, self.nx, self.N, self.m = n, nx, N, m
        mc = m * (1 + n)
        # one interval, symbolic
        xk, xm, x1 = (ca.SX.sym(s, nx) for s in ('xk', 'xm', 'x1'))
        u, L = ca.SX.sym('u', n), ca.SX.sym('L')
        cm, c1 = ca.SX.sym('cm', 2), ca.SX.sym('c1', 2)
        om, o1 = ca.SX.sym('om', 5 * m), ca.SX.sym('o1', 5 * m)
        r1 = ca.SX.sym('r1', 2)
        f0, fm, f1 = dyn.f(xk, u, L), dyn.f(xm, u, L), dyn.f(x1, u, L)
        defect = ca.vertcat(xm - (0.5 * (xk + x1) + dt / 8 * (f0 - f1)),
                            x1 - xk - dt / 6 * (f0 + 4 * fm + f1))
        if m:
            cf = dyn.clearance_fn(m)
            clear = ca.vertcat(cf(xm, cm, om), cf(x1, c1, o1))
        else:
            clear = ca.SX(0, 1)
        e = dyn.ee(x1, c1) - r1
        interval = ca.Function('interval', [xk, xm, x1, u, L, cm, c1, om, o1, r1],
                               [defect, clear, ca.dot(e, e)])
        sizes = dict(x0=nx, L=1, com_mid=2 * N, com_end=2 * N, obs_mid=5 * m * N,
                     obs_end=5 * m * N, ref_end=2 * N, tau_max=n)
        self.p_index: dict[str, slice] = {}
        i = 0
        for k, s in sizes.items():
            self.p_index[k] = slice(i, i + s)
            i += s
        self.np = i
        P = ca.MX.sym('P', i)
        pv = {k: P[s] for k, s in self.p_index.items()}
        X = ca.MX.sym('X', nx, N + 1)
        Xm = ca.MX.sym('Xm', nx, N)
        Us = ca.MX.sym('Us', n, N)
        z = ca.MX.sym('z')
        U = ca.repmat(pv['tau_max'], 1, N) * Us
        D, C, dev2 = interval.map(N)(X[:, :N], Xm, X[:, 1:], U, ca.repmat(pv['L'], 1, N),
                                     ca.reshape(pv['com_mid'], 2, N), ca.reshape(pv['com_end'], 2, N),
                                     ca.reshape(pv['obs_mid'], 5 * m, N), ca.reshape(pv['obs_end'], 5 * m, N),
                                     ca.reshape(pv['ref_end'], 2, N))
        g_dyn = ca.vec(D)
        C = ca.vec(C) if m else ca.MX(0, 1)
        dev2 = dev2.T                                                        # (N,)
        self.nc = mc * 2 * N
        reg_u = ca.sumsqr(Us) / N
        reg_du = ca.sumsqr(Us[:, 1:] - Us[:, :-1]) / N if N > 1 else 0
        w = ca.vertcat(ca.vec(X), ca.vec(Xm), ca.vec(Us), z)
        self.nw = int(w.size1())
        self.i_X = slice(0, nx * (N + 1))
        self.i_Xm = slice(nx * (N + 1), nx * (2 * N + 1))
        self.i_U = slice(nx * (2 * N + 1), nx * (2 * N + 1) + n * N)
        self.i_z = self.nw - 1
        opts = {'ipopt.print_level': 0, 'print_time': False, 'ipopt.sb': 'yes',
                'ipopt.max_iter': int(max_iter), 'ipopt.tol': 1e-6, 'ipopt.acceptable_tol': 1e-4,
                'ipopt.acceptable_iter': 10, 'ipopt.max_cpu_time': float(max_cpu_time),
                'ipopt.mu_strategy': 'adaptive', 'expand': bool(expand)}
        # phase 1: maximise the smallest clearance z (bounded above by ubx at call time); the
        # tracking and torque terms only tidy the motion (1 m^2 of mean squared deviation weighs as
        # much as 1 mm of clearance)
        f1 = -z + 1e-3 * ca.sum1(dev2) / N + 1e-4 * reg_u + 1e-4 * reg_du
        g1 = ca.vertcat(g_dyn, C - z)
        self.solver1 = ca.nlpsol('avoid_p1', 'ipopt', {'x': w, 'p': P, 'f': f1, 'g': g1}, opts)
        # phase 2: minimise the largest EE deviation z, clearance >= d_req (lbg at call time)
        f2 = z + ca.sum1(dev2) / N + 1e-4 * reg_du
        g2 = ca.vertcat(g_dyn, C, dev2 - z ** 2)
        self.solver2 = ca.nlpsol('avoid_p2', 'ipopt', {'x': w, 'p': P, 'f': f2, 'g': g2}, opts)
        self.ng_dyn = 2 * nx * N
        self.eval_C = ca.Function('C', [w, P], [C])
        self.eval_dev2 = ca.Function('dev2', [w, P], [dev2])


_DYN_CACHE: dict[Any, _Dyn] = {}
_NLP_CACHE: dict[Any, _Nlp] = {}


def _dyn(model: fm.FfsmModel) -> _Dyn:
    d = _DYN_CACHE.get(model)
    if d is None:
        d = _DYN_CACHE[model] = _Dyn(model)
    return d


def _nlp(model: fm.FfsmModel, N: int, m: int, dt: float, max_cpu_time: float, max_iter: int,
         expand: bool) -> _Nlp:
    key = (model, N, m, round(dt, 12), float(max_cpu_time), int(max_iter), bool(expand))
    p = _NLP_CACHE.get(key)
    if p is None:
        if len(_NLP_CACHE) > 16:
            _NLP_CACHE.clear()
        p = _NLP_CACHE[key] = _Nlp(_dyn(model), N, m, dt, max_cpu_time, max_iter, expand)
    return p


# --------------------------------------------------------------------------------------------
# initial guesses (rollouts of the CoM-frame model, so the states are consistent with the torques)

def _rollout(dyn: _Dyn, x0: np.ndarray, L: float, dt: float, N: int,
             law: Callable[[int, np.ndarray], np.ndarray],
             tau_max: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X = np.empty((dyn.nx, N + 1))
    Xm = np.empty((dyn.nx, N))
    U = np.empty((dyn.n, N))
    X[:, 0] = x0
    for k in range(N):
        u = np.clip(np.asarray(law(k, X[:, k]), float), -tau_max, tau_max)
        if not np.all(np.isfinite(u)):
            u = np.zeros(dyn.n)
        U[:, k] = u
        xm, xn = (np.asarray(v).ravel() for v in dyn.step(X[:, k], u, L, dt / 2))
        if not (np.all(np.isfinite(xn)) and np.all(np.isfinite(xm))) \
                or np.max(np.abs(xn[dyn.n:2 * dyn.n])) > 1e3:
            xm = xn = X[:, k].copy()
        X[:, k + 1] = xn
        Xm[:, k] = xm
    return X, Xm, U


def _guesses(dyn: _Dyn, kinds: Sequence[str], x0: np.ndarray, L: float, com: np.ndarray,
             t_nodes: np.ndarray, ref_nodes: np.ndarray, dt: float, tau_max: np.ndarray,
             recorded: np.ndarray | None, seed: int) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Guesses ``(name, X (nx, N+1), Xm (nx, N), U (n, N))``; ``com`` (2, N+1) and ``ref_nodes`` (N+1, 2) at
    ``t_nodes``."""
    n, N = dyn.n, len(t_nodes) - 1
    out = []
    rng = np.random.default_rng(seed)
    th0 = x0[:n]
    for kind in kinds:
        if kind == 'zero':
            law = lambda k, x: np.zeros(n)                                         # noqa: E731
        elif kind == 'brake':
            def law(k, x):
                th, thd = x[:n], x[n:2 * n]
                return (np.asarray(dyn.H(th)) @ (-thd / 0.15)).ravel() + np.asarray(dyn.c(th, thd)).ravel()
        elif kind == 'recorded':
            rec = np.asarray(recorded, float).reshape(-1, n)
            law = lambda k, x: rec[min(k, len(rec) - 1)]                           # noqa: E731
        elif kind == 'track':
            rdot = np.gradient(ref_nodes, dt, axis=0)
            rddot = np.gradient(rdot, dt, axis=0)

            def law(k, x):
                th, thd = x[:n], x[n:2 * n]
                ee = np.asarray(dyn.ee(x, com[:, k])).ravel()
                Jg = np.asarray(dyn.jg(x))
                e = ref_nodes[k] - ee
                ed = rdot[k] - Jg @ thd
                acc = rddot[k] + 400.0 * e + 40.0 * ed
                thdd = Jg.T @ np.linalg.solve(Jg @ Jg.T + 1e-4 * np.eye(2), acc) - 2.0 * (
                    thd - Jg.T @ np.linalg.solve(Jg @ Jg.T + 1e-4 * np.eye(2), Jg @ thd))
                return (np.asarray(dyn.H(th)) @ thdd).ravel() + np.asarray(dyn.c(th, thd)).ravel()
        elif kind == 'elbow_flip':
            if n < 2:
                continue
            la, lb = dyn.model.links[-2].length, dyn.model.links[-1].length
            alpha = math.atan2(lb * math.sin(th0[-1]), la + lb * math.cos(th0[-1]))
            target = th0.copy()
            target[-2] += 2 * alpha
            target[-1] = -th0[-1]
            T = max(min(1.0, 0.6 * N * dt), 2 * dt)

            def law(k, x, target=target, T=T):
                th, thd = x[:n], x[n:2 * n]
                s = min(k * dt / T, 1.0)
                b = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5                       # min-jerk
                bd = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T if s < 1 else 0.0
                th_d = th0 + b * (target - th0)
                thdd = 400.0 * (th_d - th) + 40.0 * (bd * (target - th0) - thd)
                return (np.asarray(dyn.H(th)) @ thdd).ravel() + np.asarray(dyn.c(th, thd)).ravel()
        elif kind == 'random':
            K = max(3, N // 25)
            knots = rng.uniform(-0.6, 0.6, (K + 1, n)) * tau_max
            grid = np.linspace(0, N, K + 1)
            seq = np.stack([np.interp(np.arange(N), grid, knots[:, i]) for i in range(n)], axis=1)
            law = lambda k, x, seq=seq: seq[k]                                      # noqa: E731
        else:
            raise ConfigError('guesses', f'unknown kind {kind!r}; known: ' + ', '.join(GUESS_KINDS))
        out.append((kind, *_rollout(dyn, x0, L, dt, N, law, tau_max)))
    return out


def _guess_order(n_guesses: int, have_recorded: bool, n: int) -> list[str]:
    order = ['track', 'brake'] + (['recorded'] if have_recorded else []) + \
        (['elbow_flip'] if n >= 2 else []) + ['zero']
    while len(order) < n_guesses:
        order.append('random')
    return order[:n_guesses]


# --------------------------------------------------------------------------------------------
# the check

def _validate(model: Any, q0: Any, qd0: Any, t0: Any, duration: Any, tau_max: Any, d_uf: Any,
              dt: Any, n_guesses: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    if not isinstance(model, fm.FfsmModel):
        raise ConfigError('model', 'expected an FfsmModel', type(model).__name__)
    q0 = np.asarray(q0, float).reshape(-1)
    qd0 = np.asarray(qd0, float).reshape(-1)
    if q0.shape != (model.dof,) or qd0.shape != (model.dof,):
        raise ConfigError('q0', f'q0 and qd0 must have {model.dof} values', (q0.shape, qd0.shape))
    if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(qd0))):
        raise ConfigError('q0', 'q0 and qd0 must be finite')
    for name, v in (('t0', t0), ('duration', duration), ('dt', dt), ('d_uf', d_uf)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                or not math.isfinite(v):
            raise ConfigError(name, 'must be a finite number', v)
    if not dt > 0:
        raise ConfigError('dt', 'must be > 0', dt)
    if not duration >= dt:
        raise ConfigError('duration', f'must be >= dt ({dt})', duration)
    if d_uf < 0:
        raise ConfigError('d_uf', 'must be >= 0', d_uf)
    tm = np.broadcast_to(np.asarray(tau_max, float), (model.n,)).astype(float) \
        if np.size(tau_max) in (1, model.n) else None
    if tm is None or not np.all(np.isfinite(tm)) or np.any(tm <= 0):
        raise ConfigError('tau_max', f'needs 1 or {model.n} finite values > 0', tau_max)
    if isinstance(n_guesses, bool) or not isinstance(n_guesses, (int, np.integer)) or n_guesses < 1:
        raise ConfigError('n_guesses', 'must be an integer >= 1', n_guesses)
    N = int(round(duration / dt))
    if N > 2000:
        raise ConfigError('duration', f'{N} intervals of dt; at most 2000', duration)
    return q0, qd0, tm, N


def check_avoidability(model: fm.FfsmModel, q0: np.ndarray, qd0: np.ndarray, t0: float, duration: float,
                       reference: Callable[[float], np.ndarray],
                       obstacles: Callable[[float], np.ndarray],
                       tau_max: np.ndarray, d_uf: float, *, dt: float = 0.02, n_guesses: int = 4,
                       seed: int = 0, recorded_tau: np.ndarray | None = None, margin: float = 0.002,
                       phase2: bool = True, plant_substep: float = 0.002,
                       max_cpu_time: float = 20.0, max_iter: int = 400, max_phase2: int = 2,
                       plant_model: fm.FfsmModel | None = None,
                       expand: bool = True) -> AvoidabilityResult:
    """Decide whether a motion keeping clearance >= ``d_uf`` over ``[t0, t0 + duration]`` existed,
    and find the one closest to the reference (module docstring for the method).

    Parameters
    ----------
    model : the system (the optimiser's model; also the verification plant unless ``plant_model``).
    q0, qd0 : (3+n,) plant state at ``t0`` [m, rad], [m/s, rad/s] (any momentum).
    t0, duration : the window [s]; ``duration`` is rounded to whole ``dt`` (>= 1 interval).
    reference : t -> (2,) EE reference in ``world`` [m].
    obstacles : t -> (m, 5) rows ``x, y, vx, vy, radius`` [m, m/s], the true motion (full
        knowledge; only positions and radii are used), m constant over the window.
    tau_max : (n,) or scalar torque limit [N m].
    d_uf : required clearance [m] (>= 0).
    dt : torque hold period of the optimised motion [s] (its zero-order hold on the plant).
    n_guesses : initial guesses tried in phase 1 (:data:`GUESS_KINDS` order).
    seed : seeds the random guesses.
    recorded_tau : (K, n) torques of the closed loop from ``t0``, one per ``dt`` (a guess).
    margin : extra clearance the optimiser keeps above ``d_uf`` [m] (covers the sampling between
        nodes and midpoints and the plant's integrator); doubled (twice) when the plant disagrees.
    phase2 : also solve for the minimum EE deviation.
    max_phase2 : phase 2 starts from at most this many distinct feasible phase-1 motions.
    plant_substep : RK4 step of the verification plant [s].
    max_cpu_time, max_iter : IPOPT limits per solve [s], [-].
    plant_model : the plant to verify on, when it differs from ``model`` (plant mismatch).
    expand : build the NLP as one SX graph (IPOPT iterations ~3x cheaper; the build, ~15 s of CPU
        for N = 100, is done once per process and (model, N, m, dt) and cached); False builds in
        ~0.3 s and solves slower.

    Returns
    -------
    AvoidabilityResult. Raises ConfigError (a ValueError) on invalid input.
    """
    wall0 = time.perf_counter()
    q0, qd0, tmax, N = _validate(model, q0, qd0, t0, duration, tau_max, d_uf, dt, n_guesses)
    if plant_model is not None and (not isinstance(plant_model, fm.FfsmModel) or plant_model.n != model.n):
        raise ConfigError('plant_model', f'expected an FfsmModel with {model.n} joints', plant_model)
    plant = plant_model or model
    t0, dt, d_uf = float(t0), float(dt), float(d_uf)
    dur = N * dt
    t_nodes = t0 + dt * np.arange(N + 1)
    t_mid = t0 + dt * (np.arange(N) + 0.5)
    obs_nodes = [_obstacles_at(obstacles, t) for t in t_nodes]
    m = obs_nodes[0].shape[0]
    if any(o.shape[0] != m for o in obs_nodes):
        raise ConfigError('obstacles', 'the number of obstacles must stay constant over the window')
    obs_mid = np.stack([_obstacles_at(obstacles, t) for t in t_mid]) if m else np.zeros((N, 0, 5))
    if obs_mid.shape[1] != m:
        raise ConfigError('obstacles', 'the number of obstacles must stay constant over the window')
    ref_nodes = np.stack([np.asarray(reference(t), float).reshape(2) for t in t_nodes])
    if not np.all(np.isfinite(ref_nodes)):
        raise ConfigError('reference', 'returned non-finite values')
    if recorded_tau is not None:
        recorded_tau = np.asarray(recorded_tau, float)
        if recorded_tau.ndim != 2 or recorded_tau.shape[1] != model.n or len(recorded_tau) == 0 \
                or not np.all(np.isfinite(recorded_tau)):
            raise ConfigError('recorded_tau', f'expected a finite (K, {model.n}) array', recorded_tau.shape)

    x0, L, com0, vcom = reduced_state(model, q0, qd0)
    com_nodes = com0[:, None] + vcom[:, None] * (t_nodes - t0)[None, :]
    com_mid = com0[:, None] + vcom[:, None] * (t_mid - t0)[None, :]
    init_cl = float(clearance_history(plant, q0[None], obs_nodes[0][None]).min()) if m else math.inf
    dyn = _dyn(model)
    # the CoM-frame model reproduces the plant state at t0 (a consistency check, recorded)
    base_err = float(np.linalg.norm(np.asarray(dyn.joints(x0, com0)).T - fm.joint_positions(model, q0)))

    detail: dict[str, Any] = {'N': N, 'dt': dt, 'm': m, 'margin': margin, 'L_about_com': L,
                              'v_com': vcom.tolist(), 'model_state_error_m': base_err,
                              'phase1': [], 'phase2': [], 'build_time_s': 0.0}
    tb = time.perf_counter()
    nlp = _nlp(model, N, m, dt, max_cpu_time, max_iter, expand)
    detail['build_time_s'] = time.perf_counter() - tb

    P = np.zeros(nlp.np)
    pi = nlp.p_index
    P[pi['x0']] = x0
    P[pi['L']] = L
    P[pi['com_end']] = com_nodes[:, 1:].T.ravel()
    P[pi['com_mid']] = com_mid.T.ravel()
    if m:
        P[pi['obs_end']] = np.stack(obs_nodes[1:]).reshape(N, 5 * m).ravel()
        P[pi['obs_mid']] = obs_mid.reshape(N, 5 * m).ravel()
    P[pi['ref_end']] = ref_nodes[1:].ravel()
    P[pi['tau_max']] = tmax

    def pack(X: np.ndarray, Xm: np.ndarray, U: np.ndarray, z: float) -> np.ndarray:
        return np.concatenate([X.T.ravel(), Xm.T.ravel(), (U / tmax[:, None]).T.ravel(), [z]])

    def unpack(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = w[nlp.i_X].reshape(N + 1, nlp.nx).T
        U = np.clip(w[nlp.i_U].reshape(N, nlp.n).T * tmax[:, None], -tmax[:, None], tmax[:, None])
        return X, U

    lbx = np.full(nlp.nw, -np.inf)
    ubx = np.full(nlp.nw, np.inf)
    lbx[:nlp.nx] = ubx[:nlp.nx] = x0                       # X[:, 0] is the plant state
    lbx[nlp.i_U] = -1.0
    ubx[nlp.i_U] = 1.0

    def verify(U: np.ndarray) -> VerifiedMotion:
        return verify_motion(plant, q0, qd0, t0, U.T, dt, obstacles, reference, d_uf, plant_substep)

    def solve(phase: int, w0: np.ndarray, marg: float) -> tuple[np.ndarray, dict]:
        d_req = d_uf + marg
        lo, hi = lbx.copy(), ubx.copy()
        if phase == 1:
            hi[nlp.i_z] = d_req + 0.01
            lbg = np.concatenate([np.zeros(nlp.ng_dyn), np.zeros(nlp.nc)])
            ubg = np.concatenate([np.zeros(nlp.ng_dyn), np.full(nlp.nc, np.inf)])
            solver = nlp.solver1
        else:
            lo[nlp.i_z] = 0.0
            lbg = np.concatenate([np.zeros(nlp.ng_dyn), np.full(nlp.nc, d_req), np.full(N, -np.inf)])
            ubg = np.concatenate([np.zeros(nlp.ng_dyn), np.full(nlp.nc, np.inf), np.zeros(N)])
            solver = nlp.solver2
        ts = time.perf_counter()
        sol = solver(x0=w0, p=P, lbx=lo, ubx=hi, lbg=lbg, ubg=ubg)
        st = solver.stats()
        w = np.asarray(sol['x']).ravel()
        g = np.asarray(sol['g']).ravel()
        info = {'status': str(st.get('return_status', '')), 'iterations': int(st.get('iter_count', -1)),
                'time_s': round(time.perf_counter() - ts, 3), 'margin': marg,
                'dyn_violation': float(np.max(np.abs(g[:nlp.ng_dyn]))) if nlp.ng_dyn else 0.0,
                'z': float(w[nlp.i_z])}
        if nlp.nc:
            info['model_min_clearance'] = float(np.min(np.asarray(nlp.eval_C(w, P)).ravel()))
        return w, info

    def record(info: dict, v: VerifiedMotion) -> dict:
        info.update(verified_clearance=v.min_clearance, verified_deviation=v.max_deviation, ok=v.ok)
        return info

    def solve_verified(phase: int, kind: str, w0: np.ndarray, marg: float):
        """Solve and replay on the plant; when the optimiser's motion keeps d_uf + margin but the
        plant disagrees, solve again with twice the margin (at most twice). Returns the last
        ``(w, VerifiedMotion, margin)``."""
        for _attempt in range(3):
            w, info = solve(phase, w0, marg)
            info['guess'] = kind
            v = verify(unpack(w)[1])
            detail[f'phase{phase}'].append(record(info, v))
            motions.append((f'phase{phase}:{kind}', v))
            reached = info.get('model_min_clearance', math.inf) >= d_uf + marg - 1e-6 \
                and info['dyn_violation'] < 1e-6
            if v.ok or not reached:                    # verified, or the optimiser found no motion
                break
            marg *= 2.0                                # the plant disagrees: keep more margin
            w0 = w
        return w, v, marg

    # ---- phase 1: feasibility from every guess
    kinds = _guess_order(int(n_guesses), recorded_tau is not None, model.n)
    guesses = _guesses(dyn, kinds, x0, L, com_nodes, t_nodes, ref_nodes, dt, tmax, recorded_tau, seed)
    motions: list[tuple[str, VerifiedMotion]] = []
    feasible: list[tuple[str, np.ndarray, float, VerifiedMotion]] = []   # (guess, w, margin, motion)
    tried = 0
    for kind, Xg, Xmg, Ug in guesses:
        if m and len(feasible) >= max(1, int(max_phase2)):
            break                                      # enough starting points for phase 2
        tried += 1
        w0 = pack(Xg, Xmg, Ug, 0.0)
        if not m:                                      # nothing to avoid: any motion will do
            motions.append((f'guess:{kind}', verify(Ug)))
            break
        w0[nlp.i_z] = float(np.min(np.asarray(nlp.eval_C(w0, P)).ravel()))
        v0 = verify(Ug)
        if v0.ok:                                      # the guess itself is a verified motion
            detail['phase1'].append(record({'status': 'guess_verified', 'guess': kind, 'time_s': 0.0,
                                            'margin': margin, 'z': w0[nlp.i_z]}, v0))
            motions.append((f'guess:{kind}', v0))
            feasible.append((kind, w0, margin, v0))
            continue
        w, v, marg = solve_verified(1, kind, w0, margin)
        if v.ok:
            feasible.append((kind, w, marg, v))

    # ---- phase 2: the collision-free motion closest to the reference
    best2: tuple[str, VerifiedMotion] | None = None
    if phase2 and (feasible or m == 0):
        # the tracking guess first (IPOPT from the reference's neighbourhood finds the small detour
        # even when the guess collides), then the distinct feasible phase-1 motions, closest to the
        # reference first (EE paths within 2 cm of a chosen one count as the same)
        track = next((g for g in guesses if g[0] == 'track'), guesses[0])
        starts: list[tuple[str, np.ndarray, float]] = [(track[0] + '(guess)', pack(*track[1:], 0.0), margin)]
        chosen_paths: list[np.ndarray] = []
        if m:
            tv = next((v for name, v in motions if name == 'guess:' + track[0]), None)
            if tv is not None:
                chosen_paths.append(fm.end_effector_position(plant, tv.q))
            for kind, w1, marg, v1 in sorted(feasible, key=lambda f: f[3].max_deviation):
                ee = fm.end_effector_position(plant, v1.q)
                if any(np.max(np.linalg.norm(ee - c, axis=1)) < 0.02 for c in chosen_paths):
                    continue
                chosen_paths.append(ee)
                starts.append((kind, w1, marg))
        starts = starts[:max(1, int(max_phase2))]
        for kind, w1, marg in starts:
            w0 = w1.copy()
            w0[nlp.i_z] = math.sqrt(max(float(np.max(np.asarray(nlp.eval_dev2(w0, P)))), 0.0))
            _, v, _ = solve_verified(2, kind, w0, marg)
            if v.ok and (best2 is None or v.max_deviation < best2[1].max_deviation):
                best2 = (kind, v)

    ok = [(name, v) for name, v in motions if v.ok]
    best_clear = max((v.min_clearance for _, v in motions), default=-math.inf)
    if ok:
        verdict, reason = 'avoidable', 'verified_motion'
        if best2 is not None:
            chosen = best2
            detail['min_deviation_from'] = 'phase2:' + best2[0]
        else:
            chosen = min(ok, key=lambda nv: nv[1].max_deviation)
            detail['min_deviation_from'] = chosen[0] + ' (no phase-2 motion verified: an upper bound)'
        min_dev = chosen[1].max_deviation
        motion = chosen[1]
    else:
        verdict = 'likely_unavoidable'
        reason = 'initial_clearance_below_d_uf' if init_cl < d_uf else 'no_feasible_motion'
        min_dev = math.nan
        motion = max(motions, key=lambda nv: nv[1].min_clearance)[1] if motions else None
    if m == 0:
        best_clear = math.inf
    detail['deviation_at_t0_m'] = float(np.linalg.norm(fm.end_effector_position(plant, q0) - ref_nodes[0]))
    return AvoidabilityResult(verdict=verdict, best_clearance_m=float(best_clear),
                              min_deviation_m=float(min_dev), guesses_tried=tried,
                              solve_time_s=time.perf_counter() - wall0, t0=t0, duration=dur,
                              detail=detail, reason=reason, initial_clearance_m=init_cl, motion=motion)


def min_deviation(model: fm.FfsmModel, q0: np.ndarray, qd0: np.ndarray, t0: float, duration: float,
                  reference: Callable[[float], np.ndarray], obstacles: Callable[[float], np.ndarray],
                  tau_max: np.ndarray, d_uf: float, **kw: Any) -> float:
    """The minimum over collision-free motions of the max EE deviation from the reference over the
    window [m] (nan when no collision-free motion was found): ``check_avoidability(...)
    .min_deviation_m`` (same arguments)."""
    return check_avoidability(model, q0, qd0, t0, duration, reference, obstacles, tau_max, d_uf,
                              **kw).min_deviation_m
