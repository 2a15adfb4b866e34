"""The benchmark peer: a CasADi + IPOPT nonlinear MPC for the same tracking task.

This is the yardstick our QP-based NMPC (``ffsm_nmpc_node.mpc``) is measured against in
``./ffsm bench``: a full nonlinear solve of the tracking problem at every step, with no
linearisation, warm-started from the shifted previous solution. It shares no code with our
controller: the dynamics are derived symbolically from the kinetic energy
(``ffsm_eval.symbolic.SymbolicModel``); the numbers are those of the one model description, the
``ffsm_model.model.FfsmModel`` the peer is built from (``IpoptPeer(model, config)``).

Model (derived in :class:`SymbolicModel`, checked against ``ffsm_model.model`` in
``tests/test_peer_model.py``):

* planar base (body 0) + ``n`` revolute links, zero gravity, zero linear and angular momentum,
  the system centre of mass fixed at the world origin;
* the base position is eliminated by the fixed centre of mass; the base attitude ``psi0`` is kept
  as a state and follows ``psi0_dot = a(theta) . theta_dot`` from zero angular momentum;
* substituting the zero-momentum base velocity into the kinetic energy gives
  ``T* = 1/2 theta_dot^T H(theta) theta_dot`` with ``H`` the generalized inertia of Eq. (3); the
  reduced motion is the Euler-Lagrange equation of ``T*`` (exact at zero momentum):
  ``tau = H theta_dd + c``, ``c = (dH/dt) theta_dot - 1/2 d/dtheta (theta_dot^T H theta_dot)``;
* the output is the end-effector position in the world frame.

NMPC (built once by :class:`IpoptPeer`, an ``nlpsol('ipopt')`` with parameters for the state,
the previous torque, the reference and the obstacles):

* state ``x = [theta (n), theta_dot (n), psi0]``, input ``tau (n)`` held over each period ``h``;
* multiple shooting over ``Np`` intervals, one RK4 step per interval (``rk4_substeps`` to refine);
* cost ``sum_k q_weight ||ee(x_k) - r_k||^2 + sum_k r_weight ||tau_k - tau_{k-1}||^2``, ``k = 1..Np``;
* bounds ``|tau| <= tau_max``;
* obstacles as nonlinear distance constraints: every link is sampled at ``points_per_link``
  points evenly spaced at ``s`` (joint to joint, the EE included) and each sample must keep
  ``||p - o_k|| >= r_o + margin + s/2`` from the obstacle centre ``o_k`` (constant-velocity
  prediction ``o_k = o + k h v``). Since every point of a segment lies within ``s/2`` of a sample,
  this guarantees a segment clearance ``>= r_o + margin`` (sound, smooth, no min/clamp). The
  base is a disc of radius ``base_radius`` (circumscribed square by default). Each obstacle and
  step has one slack ``>= 0`` with an exact (L1) penalty so the NLP is always feasible.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ffsm_eval.closed_loop import ClosedLoop
from ffsm_eval.symbolic import SymbolicModel, ensure_casadi
from ffsm_model import model as fm
from ffsm_model.errors import ConfigError
from ffsm_model.model import FfsmModel
from ffsm_model.geometry import paper_circle
from ffsm_model.ik import initial_theta
from ffsm_nmpc_node.config import NmpcConfig

__all__ = ['SymbolicModel', 'PeerConfig',
           'PeerStep', 'IpoptPeer', 'PeerController', 'paper_circle', 'initial_state_on_circle', 'PeerRun',
           'reduced_state', 'run_peer_closed_loop', 'ensure_casadi']


# --------------------------------------------------------------------------------------------
# the NMPC

@dataclass(frozen=True)
class PeerConfig:
    """Configuration of the IPOPT peer.

    Attributes:
        h: control period [s].  Np: prediction horizon [steps].
        tau_max: symmetric torque limit [N m].
        q_weight: weight of the squared EE tracking error [1/m^2].
        r_weight: weight of the squared torque increment [1/(N m)^2].
        max_obstacles: obstacle slots in the NLP (unused slots are parked far away).
        points_per_link: collision samples per link (joint to joint).
        margin: extra clearance required beyond the obstacle radius [m].
        base_collision: include the base (circumscribed disc) in the obstacle constraints.
        slack_weight: exact-penalty weight of the obstacle slacks [1/m^2].
        rk4_substeps: RK4 steps per shooting interval.
        max_iter, tol: IPOPT limits.  max_cpu_time: IPOPT wall limit per solve [s].
    """
    h: float = 0.01
    Np: int = 20
    tau_max: float = 10.0
    q_weight: float = 1.0e4
    r_weight: float = 1.0e-4
    max_obstacles: int = 1
    points_per_link: int = 5
    margin: float = 0.05
    base_collision: bool = True
    slack_weight: float = 1.0e4
    rk4_substeps: int = 1
    max_iter: int = 100
    tol: float = 1.0e-8
    max_cpu_time: float = 5.0

    def __post_init__(self) -> None:
        if not self.h > 0:
            raise ConfigError('peer.h', 'must be > 0', self.h)
        if int(self.Np) != self.Np or self.Np < 1:
            raise ConfigError('peer.Np', 'must be an integer >= 1', self.Np)
        if not self.tau_max > 0:
            raise ConfigError('peer.tau_max', 'must be > 0', self.tau_max)
        if self.max_obstacles < 0:
            raise ConfigError('peer.max_obstacles', 'must be >= 0', self.max_obstacles)
        if self.points_per_link < 2:
            raise ConfigError('peer.points_per_link', 'must be >= 2', self.points_per_link)
        if self.max_iter < 1:
            raise ConfigError('peer.max_iter', 'must be >= 1', self.max_iter)


@dataclass(frozen=True)
class PeerStep:
    """Result of one peer step.

    Attributes:
        tau: (n,) torque to apply over the next period [N m].
        solve_time_s: wall time of the ``nlpsol`` call [s].  step_time_s: whole step [s].
        iterations: IPOPT iterations.  status: IPOPT return status string.  success: bool.
        predicted_ee: (Np, 2) predicted EE positions in ``world`` at t + k h, k = 1..Np [m].
        tau_plan: (Np, n) the planned torques [N m] (``tau == tau_plan[0]`` up to clipping).
        max_slack: largest obstacle slack [m^2] (0 when every distance constraint holds).
    """
    tau: np.ndarray
    solve_time_s: float
    step_time_s: float
    iterations: int
    status: str
    success: bool
    predicted_ee: np.ndarray
    max_slack: float
    tau_plan: np.ndarray


_FAR = 1.0e3  # parked obstacle position [m]


class IpoptPeer:
    """CasADi + IPOPT multiple-shooting NMPC (see the module docstring).

    ``step(x, tau_prev, reference, obstacles)`` solves one NLP warm-started from the shifted
    previous solution and returns the first torque.
    """

    def __init__(self, model: FfsmModel, config: PeerConfig = PeerConfig(),
                 symbolic: SymbolicModel | None = None) -> None:
        """``model``: the arm (the one ``FfsmModel``; its numbers go into the NLP through
        :class:`SymbolicModel`); ``symbolic``: an already derived ``SymbolicModel(model)`` to reuse."""
        ca = ensure_casadi()
        self.config = cfg = config
        if symbolic is not None and symbolic.model is not model:
            raise ConfigError('peer.symbolic', 'was derived from another model')
        self.model = sm = symbolic if symbolic is not None else SymbolicModel(model)
        n = sm.n
        nx = 2 * n + 1
        Np = int(cfg.Np)
        M = int(cfg.max_obstacles)
        self.n, self.nx, self.Np, self.M = n, nx, Np, M
        pts_fun, half = sm.collision_points(cfg.points_per_link)
        base_r = 0.5 * math.hypot(*model.base_size)       # the base as its circumscribed disc

        # parameters: x0 (nx), tau_prev (n), reference (2 Np), obstacles (5 M) [x y vx vy r]
        P_x0 = ca.SX.sym('x0', nx)
        P_tau = ca.SX.sym('tau_prev', n)
        P_ref = ca.SX.sym('ref', 2, Np)
        P_obs = ca.SX.sym('obs', 5, M) if M else ca.SX(5, 0)
        # decision vector, stage-ordered: [X0, (U_k, S_k, X_{k+1}) for k in 0..Np-1]
        X = [ca.SX.sym(f'X{k}', nx) for k in range(Np + 1)]
        U = [ca.SX.sym(f'U{k}', n) for k in range(Np)]
        S = [ca.SX.sym(f'S{k}', M) for k in range(Np)]
        w = [X[0]]
        for k in range(Np):
            w += [U[k], S[k], X[k + 1]]
        self._stage_w = n + M + nx
        dt = cfg.h / cfg.rk4_substeps
        J = 0
        g = [X[0] - P_x0]
        nrows_obs = 0
        for k in range(Np):
            xk = X[k]
            for _ in range(cfg.rk4_substeps):
                xk = sm.rk4(xk, U[k], dt)
            stage_g = [X[k + 1] - xk]
            psi_k, th_k = X[k + 1][2 * n], X[k + 1][:n]
            err = sm.ee(psi_k, th_k) - P_ref[:, k]
            du = U[k] - (P_tau if k == 0 else U[k - 1])
            J = J + cfg.q_weight * ca.dot(err, err) + cfg.r_weight * ca.dot(du, du)
            if M:
                pts = pts_fun(psi_k, th_k)
                base_c = sm.base(psi_k, th_k)
                rows = []
                for o in range(M):
                    oc = P_obs[0:2, o] + (k + 1) * cfg.h * P_obs[2:4, o]
                    r_req = P_obs[4, o] + cfg.margin + half
                    for j in range(pts.size2()):
                        d = pts[:, j] - oc
                        rows.append(ca.dot(d, d) - r_req ** 2 + S[k][o])
                    if cfg.base_collision:
                        d = base_c - oc
                        rb = P_obs[4, o] + cfg.margin + base_r
                        rows.append(ca.dot(d, d) - rb ** 2 + S[k][o])
                    J = J + cfg.slack_weight * S[k][o]
                stage_g += rows
                nrows_obs = len(rows)
            g += stage_g
        self._stage_g = nx + nrows_obs
        w = ca.vertcat(*w)
        g = ca.vertcat(*g)
        p = ca.vertcat(P_x0, P_tau, ca.vec(P_ref), ca.vec(P_obs))
        ee_pred = ca.horzcat(*[sm.ee(X[k + 1][2 * n], X[k + 1][:n]) for k in range(Np)])
        self._ee_pred = ca.Function('ee_pred', [w], [ee_pred])
        opts = {
            'ipopt.print_level': 0, 'print_time': False, 'ipopt.sb': 'yes',
            'ipopt.max_iter': int(cfg.max_iter), 'ipopt.tol': float(cfg.tol),
            'ipopt.max_cpu_time': float(cfg.max_cpu_time),
            'ipopt.warm_start_init_point': 'yes',
            'ipopt.warm_start_bound_push': 1e-8, 'ipopt.warm_start_mult_bound_push': 1e-8,
            'ipopt.warm_start_bound_frac': 1e-8, 'ipopt.warm_start_slack_bound_frac': 1e-8,
            'ipopt.mu_init': 1e-5,
        }
        self.solver = ca.nlpsol('peer', 'ipopt', {'x': w, 'p': p, 'f': J, 'g': g}, opts)
        nw, ng = int(w.size1()), int(g.size1())
        self.nw, self.ng = nw, ng
        lbw = -np.inf * np.ones(nw)
        ubw = np.inf * np.ones(nw)
        for k in range(Np):
            base = nx + k * self._stage_w
            lbw[base:base + n] = -cfg.tau_max
            ubw[base:base + n] = cfg.tau_max
            lbw[base + n:base + n + M] = 0.0
        self.lbw, self.ubw = lbw, ubw
        lbg = np.zeros(ng)
        ubg = np.zeros(ng)
        for k in range(Np):
            base = nx + k * self._stage_g
            ubg[base + nx:base + self._stage_g] = np.inf
        self.lbg, self.ubg = lbg, ubg
        self._w0: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start."""
        self._w0 = self._lam_x = self._lam_g = None

    def _cold_guess(self, x0: np.ndarray, tau_prev: np.ndarray) -> np.ndarray:
        w = np.zeros(self.nw)
        w[:self.nx] = x0
        for k in range(self.Np):
            base = self.nx + k * self._stage_w
            w[base:base + self.n] = tau_prev
            w[base + self.n + self.M:base + self._stage_w] = x0
        return w

    def _shift(self, v: np.ndarray, head: int, stage: int) -> np.ndarray:
        """Drop the first stage of a stage-ordered vector and repeat the last one."""
        out = v.copy()
        out[head:-stage] = v[head + stage:]
        return out

    def step(self, x: np.ndarray, tau_prev: np.ndarray, reference: np.ndarray,
             obstacles: np.ndarray | None = None) -> PeerStep:
        """One NMPC step.

        Parameters
        ----------
        x : (2n+1,) [theta [rad], theta_dot [rad/s], psi0 [rad]] current state.
        tau_prev : (n,) [N m] torque applied over the last period.
        reference : (Np, 2) [m] EE reference in ``world`` at t + k h, k = 1..Np.
        obstacles : (m, 5) [x, y, vx, vy, radius] in ``world`` [m, m/s], m <= max_obstacles.
        """
        t0 = time.perf_counter()
        x = np.asarray(x, dtype=float).reshape(self.nx)
        tau_prev = np.asarray(tau_prev, dtype=float).reshape(self.n)
        ref = np.asarray(reference, dtype=float).reshape(self.Np, 2)
        obs = np.zeros((5, self.M))
        obs[0, :] = _FAR
        obs[1, :] = _FAR * (1 + np.arange(self.M))
        if obstacles is not None and len(obstacles):
            o = np.asarray(obstacles, dtype=float).reshape(-1, 5)
            if len(o) > self.M:
                raise ConfigError('peer.max_obstacles', f'{len(o)} obstacles given', self.M)
            obs[:, :len(o)] = o.T
        p = np.concatenate([x, tau_prev, ref.T.reshape(-1, order='F'), obs.reshape(-1, order='F')])
        if self._w0 is None:
            w0 = self._cold_guess(x, tau_prev)
            args = dict(x0=w0, p=p, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg)
        else:
            w0 = self._shift(self._w0, self.nx, self._stage_w)
            w0[:self.nx] = x
            args = dict(x0=w0, p=p, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg,
                        lam_x0=self._shift(self._lam_x, self.nx, self._stage_w),
                        lam_g0=self._shift(self._lam_g, self.nx, self._stage_g))
        ts = time.perf_counter()
        sol = self.solver(**args)
        solve_time = time.perf_counter() - ts
        st = self.solver.stats()
        w = np.asarray(sol['x']).ravel()
        success = bool(st.get('success', False))
        status = str(st.get('return_status', ''))
        if np.all(np.isfinite(w)):
            self._w0 = w
            self._lam_x = np.asarray(sol['lam_x']).ravel()
            self._lam_g = np.asarray(sol['lam_g']).ravel()
        else:
            self.reset()
            w = w0
        tau = np.clip(w[self.nx:self.nx + self.n], -self.config.tau_max, self.config.tau_max)
        slacks = [w[self.nx + k * self._stage_w + self.n:self.nx + k * self._stage_w + self.n + self.M]
                  for k in range(self.Np)] if self.M else [np.zeros(1)]
        pred = np.asarray(self._ee_pred(w)).T
        plan = np.stack([w[self.nx + k * self._stage_w:self.nx + k * self._stage_w + self.n]
                         for k in range(self.Np)])
        return PeerStep(tau=tau, solve_time_s=solve_time, step_time_s=time.perf_counter() - t0,
                        iterations=int(st.get('iter_count', -1)), status=status, success=success,
                        predicted_ee=pred, max_slack=float(np.max(np.concatenate(slacks))),
                        tau_plan=plan)


# --------------------------------------------------------------------------------------------
# the task and a closed loop

def initial_state_on_circle(sm: SymbolicModel, elbow: float = 1.0,
                            target: Sequence[float] = (1.0, 0.0), psi0: float = 0.0) -> np.ndarray:
    """``x = [theta, 0, psi0]``: joint angles at rest with the EE on ``target`` (world) for base
    attitude ``psi0``, by the one IK at rest (``ffsm_model.ik.initial_theta``) on the model the
    peer's symbolic model was built from."""
    n = sm.n
    x = np.zeros(2 * n + 1)
    x[:n] = initial_theta(sm.model, target, psi0, int(math.copysign(1, elbow)))
    x[2 * n] = psi0
    return x


def reduced_state(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """The peer's state ``[theta (n), theta_dot (n), psi0]`` of a full plant state ``(q, qd)`` (3+n,)."""
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    return np.concatenate([q[3:], qd[3:], q[2:3]])


class PeerController:
    """The peer as a controller of the one closed loop (``ffsm_eval.closed_loop.ClosedLoop``):
    ``step(t, q, qd, reference, obstacles, mode)`` -> :class:`PeerStep`. It keeps the torque it
    applied last (the NLP's ``tau_prev``); ``mode`` is ignored (the peer has no brake mode: the
    benchmark task has no CF)."""

    def __init__(self, peer: IpoptPeer) -> None:
        self.peer = peer
        self.tau_prev = np.zeros(peer.n)
        self.counters: dict[str, int] = {}

    def reset(self) -> None:
        self.peer.reset()
        self.tau_prev = np.zeros(self.peer.n)

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, reference: np.ndarray, obstacles: np.ndarray,
             mode: str = 'track') -> PeerStep:
        res = self.peer.step(reduced_state(q, qd), self.tau_prev, reference, obstacles)
        self.tau_prev = res.tau
        return res


@dataclass
class PeerRun:
    """Measured closed-loop run of the peer (every array per control step)."""
    t: np.ndarray              # (K,) [s] time of the state the step was computed from
    ee: np.ndarray             # (K, 2) [m] EE position at t
    ref: np.ndarray            # (K, 2) [m] reference at t
    step_time_s: np.ndarray    # (K,) [s] whole peer step
    solve_time_s: np.ndarray   # (K,) [s] nlpsol call
    iterations: np.ndarray     # (K,)
    success: np.ndarray        # (K,) bool
    tau: np.ndarray            # (K, n) [N m]
    min_clearance: np.ndarray  # (K,) [m] true clearance of arm and base to the obstacle surfaces (inf if none)
    plant: str = ''
    notes: list[str] = field(default_factory=list)

    def error(self) -> np.ndarray:
        return np.linalg.norm(self.ee - self.ref, axis=1)

    def second_lap_rms(self, t_from: float = 2 * math.pi) -> float:
        sel = self.t >= t_from
        if not np.any(sel):
            return float('nan')
        return float(np.sqrt(np.mean(self.error()[sel] ** 2)))


def run_peer_closed_loop(peer: IpoptPeer, t_end: float, x0: np.ndarray | None = None,
                         obstacles_fn: Callable[[float], np.ndarray] | None = None,
                         model: FfsmModel | None = None, substep: float = 1e-3,
                         progress: Callable[[int, int], None] | None = None) -> PeerRun:
    """Closed loop of the peer on the plant, tracking :func:`paper_circle` for ``t_end`` [s].

    The one closed loop (``ffsm_eval.closed_loop.ClosedLoop``) with :class:`PeerController`: the
    plant is ``ffsm_sim.plant.Plant`` on ``model`` (default: the peer's own ``FfsmModel``) with RK4
    substeps of at most ``substep`` [s], starting at rest from ``x0`` (default
    :func:`initial_state_on_circle`); the reference and obstacles reach the peer through the same
    trackers as our controller; ``obstacles_fn(t) -> (m, 5)`` gives the obstacles at t.
    """
    cfg = peer.config
    sm = peer.model
    plant_model = sm.model if model is None else model
    n = sm.n
    if x0 is None:
        x0 = initial_state_on_circle(sm)
    x0 = np.asarray(x0, float)
    q0 = np.asarray(fm.configuration_at_rest(plant_model, x0[:n], psi0=float(x0[2 * n])), float)
    substeps = max(1, int(round(cfg.h / substep)))
    ctrl = PeerController(peer)
    ctrl.reset()
    loop = ClosedLoop(sm.model, NmpcConfig(h=cfg.h, Np=cfg.Np, Nc=min(NmpcConfig.Nc, cfg.Np)),
                      reference=paper_circle, obstacles=obstacles_fn, q0=q0, qd0=np.zeros_like(q0),
                      substeps=substeps, controller=ctrl, plant_model=plant_model)
    K = int(round(t_end / cfg.h))
    ticks = []
    for k in range(K):
        ticks.append(loop.tick())
        if progress is not None:
            progress(k + 1, K)
    res = [tk.result for tk in ticks]
    return PeerRun(t=np.array([tk.t for tk in ticks]), ee=np.array([tk.ee for tk in ticks]).reshape(K, 2),
                   ref=np.array([tk.ref for tk in ticks]).reshape(K, 2),
                   step_time_s=np.array([r.step_time_s for r in res]),
                   solve_time_s=np.array([r.solve_time_s for r in res]),
                   iterations=np.array([r.iterations for r in res], dtype=int),
                   success=np.array([r.success for r in res], dtype=bool),
                   tau=np.array([r.tau for r in res]).reshape(K, n),
                   min_clearance=np.array([tk.clearance for tk in ticks]),
                   plant='ffsm_sim.plant.Plant (full dynamics)', notes=[])
