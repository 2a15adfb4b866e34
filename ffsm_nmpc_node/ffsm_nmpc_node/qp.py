"""The QP of one control step (Eq. 17): decision vector, row layout and the solver backends (pure,
no rclpy).

    layout = QpLayout.build(n, Np, Nc, ...)            # once, at controller setup
    qp = assemble(layout, ...)                         # per step: the rows and columns that matter
    sol = backend.solve(qp, z0)                        # DaqpBackend (default) / OsqpBackend

**Decision vector** (full layout, ``QpLayout``; docs/controller.md, "The QP", is the same table)::

    z = [ U  (Nc n)      absolute joint accelerations u_0 .. u_{Nc-1} [rad/s^2], u held after Nc
          e  (n_e)       torque error of each held-input torque row (steps >= Nc) [N m]
          s  (n_s)       one exact-penalty slack per damper row [m/s] ]

**Rows**, in this order (``l <= A z <= u``):

1. torque, ``tau_min <= H_j u_j + c_j (- e) <= tau_max`` at the steps ``tau_steps`` (every step
   ``j < Nc``, then every ``torque_stride``-th step of the held input and the last one); the rows of
   the free inputs are hard, those of the held input carry their own ``e`` (cost
   ``held_torque_weight e^2``);
2. the finite joint-position and joint-rate bounds of the stacked state (Eq. 20);
3. velocity dampers (Eq. 21), row ``(o B + b) nd + k`` for obstacle ``o``, body ``b`` and damper step
   ``damp_steps[k]``: ``g z + s_r >= lb`` (``s_r`` the row's own slack, same index);
4. ``s >= 0``, one row per slack.

Cost ``1/2 z' P z + q' z``; a slack's cost is ``slack_quadratic s^2 / 2 + w s`` with ``w`` the
exact-penalty weight (``slack_weight_hard`` when the pair's nominal clearance is below ``d_sr`` or,
with ``braking_rows_hard``, the row's gain is the braking curve's; else ``slack_weight_soft``;
``mpc.row_weights``): whenever the damper rows can hold, the optimum has ``s = 0`` and is the
hard-constrained optimum; when they cannot, only the rows that cannot hold give way (an L1 penalty
per row: one slack shared by a pair's rows over the horizon let an infeasible row at the end of
the horizon relax the first steps' rows by the same amount, measured 0.8 m/s on a torque-saturated
approach).

Per step only the rows that can bind are passed to the solver (:func:`assemble`): a damper row whose
nominal clearance is beyond its activation distance is dropped with its slack (its optimum is 0). The
compact QP is dense and small (Nc n + n_e + active pairs columns), which is what a dense active-set
solver wants.

Backends (``qp_solver``): ``daqp`` (default) -- DAQP, a dual active-set solver that solves these
QPs exactly (``primal_tol`` 1e-9), warm-started from the previous step's active set shifted by one
horizon step (``QpLayout.shift_working_set``), with PIQP (interior point, bounded iteration count)
as the backstop when DAQP reports anything but optimal; ``osqp`` -- OSQP (ADMM), the former solver,
kept selectable.

**Row generation** (:func:`solve_generating_rows`, the controller uses it above ``2 n_u`` damper
rows): the damper rows of neighbouring horizon steps are near-duplicates (|cos| 0.9994-1), and most
never bind. DAQP gets a seed (``QpLayout.seed_damper_rows``: each pair's first two rows, every
sixth, its last, and the rows of the previous working set); every row the answer violates is added
and the QP solved again, warm, until none is. Each solve is a relaxation of the QP, so the answer is
exactly the full QP's (docs/controller.md has the measurements).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np

from ffsm_nmpc_node import kernels
from ffsm_nmpc_node.config import QP_SOLVERS

__all__ = ['QpLayout', 'Qp', 'QpSolution', 'assemble', 'solve_generating_rows', 'working_set', 'objective', 'violation', 'make_backend',
           'DaqpBackend', 'OsqpBackend', 'PiqpBackend', 'reference_solution', 'QP_SOLVERS']

_BIG = 1e30          # DAQP's infinity
_DAQP_ACTIVE, _DAQP_LOWER = 1, 2    # DAQP's constraint state bits (``sense``): in the working set, at its lower bound
# the rows a row-generation solve starts from (QpLayout.seed_damper_rows); measured on the bench's
# QPs (Np 20, Nc 10, 1 / 5 / 20 obstacles), docs/controller.md
SEED_DENSE, SEED_STRIDE = 2, 6


@dataclass(frozen=True)
class QpLayout:
    """Index ranges of the decision vector and the constraint rows (module docstring)."""
    n: int
    Np: int
    Nc: int
    tau_steps: np.ndarray         # horizon steps j (0..Np-1) with torque rows
    held_rows: np.ndarray         # row indices (into all rows) of the held-input torque rows
    bound_state_idx: np.ndarray   # indices into the stacked state X (Np 2n) with finite bounds
    damp_steps: np.ndarray        # horizon steps j (1..Np) with damper rows
    n_obs: int                    # obstacles handled per step
    n_bodies: int                 # links 1..n and the base
    cols_u: slice
    cols_e: slice
    cols_s: slice
    rows_tau: slice
    rows_bounds: slice
    rows_damp: slice
    rows_slack: slice

    @property
    def nz(self) -> int:
        return self.cols_s.stop

    @property
    def n_rows(self) -> int:
        return self.rows_slack.stop

    @property
    def n_u(self) -> int:
        return self.cols_u.stop

    @property
    def n_pairs(self) -> int:
        return self.n_obs * self.n_bodies

    @property
    def n_damp(self) -> int:
        return self.rows_damp.stop - self.rows_damp.start

    def damper_row(self, obstacle, body, k):
        """Row index of the damper of ``obstacle``, ``body`` at damper step index ``k``."""
        return self.rows_damp.start + (obstacle * self.n_bodies + body) * len(self.damp_steps) + k

    def seed_damper_rows(self, rows: np.ndarray, compiled: bool = False) -> np.ndarray:
        """(r,) bool: the damper rows (full-layout indices, layout order) a row-generation solve
        starts from (:func:`solve_generating_rows`): of each (obstacle, body) pair's rows, its first
        ``SEED_DENSE`` rows, every ``SEED_STRIDE``-th after them and its last one. The choice only sets
        how many solves it takes (the answer is the full QP's); measured on the bench's QPs
        (docs/controller.md). ``compiled``: by ``kernels.seed_rows`` (the same answer)."""
        if not rows.size:
            return np.zeros(0, bool)
        nd = len(self.damp_steps)
        if compiled:
            return kernels.seed_rows(rows, self.rows_damp.start, nd, SEED_DENSE, SEED_STRIDE)
        rel = rows - self.rows_damp.start
        pair, k = rel // nd, rel % nd
        start = np.r_[True, pair[1:] != pair[:-1]]
        end = np.r_[pair[1:] != pair[:-1], True]
        first = np.maximum.accumulate(np.where(start, np.arange(rows.size), 0))   # index of the pair's first row
        kk = k - k[first]
        return (kk < SEED_DENSE) | (kk % SEED_STRIDE == 0) | end

    def _shift_rows(self, rows: np.ndarray) -> np.ndarray:
        """Full-layout row indices one control step later (the horizon moves by one step): a row of
        horizon step j becomes the row of step j - 1 (``-1``: none, e.g. the first step's rows). The
        held input's torque rows and the state bounds stay where they are (their steps are not
        consecutive). Used to warm-start DAQP from the previous step's active set."""
        rows = np.asarray(rows, np.int64)
        out = np.full(rows.size, -1, np.int64)
        n, nd = self.n, len(self.damp_steps)
        # torque rows: j < Nc shift by one step, the held ones stay
        t = (rows >= self.rows_tau.start) & (rows < self.rows_tau.stop)
        jt = self.tau_steps[np.clip((rows - self.rows_tau.start) // n, 0, len(self.tau_steps) - 1)]
        free = t & (jt >= 1) & (jt < self.Nc)
        out[free] = rows[free] - n
        held = t & (jt >= self.Nc)
        out[held] = rows[held]
        b = (rows >= self.rows_bounds.start) & (rows < self.rows_bounds.stop)
        out[b] = rows[b]
        # damper rows and their slack rows: step k -> k - 1 when those are consecutive horizon steps
        consec = np.r_[False, np.diff(self.damp_steps) == 1]        # step k-1 is step k's predecessor
        for sl in (self.rows_damp, self.rows_slack):
            d = (rows >= sl.start) & (rows < sl.stop)
            k = (rows - sl.start) % nd
            ok = d & consec[np.where(d, k, 0)]
            out[ok] = rows[ok] - 1
        return out

    @cached_property
    def _shift_table(self) -> np.ndarray:
        return self._shift_rows(np.arange(self.n_rows))

    def shift_working_set(self, rows: np.ndarray, lower: np.ndarray) -> np.ndarray:
        """The working set ``rows`` / ``lower`` (DAQP's final one) one control step later, as DAQP's
        ``sense`` per full-layout row (:func:`working_set`): the rows that still exist, moved by one
        horizon step (:meth:`_shift_rows`)."""
        nxt = self._shift_table[rows]
        ok = nxt >= 0
        return working_set(nxt[ok], np.asarray(lower)[ok], self.n_rows)

    @classmethod
    def build(cls, n: int, Np: int, Nc: int, torque_stride: int, damper_stride: int, n_obs: int,
              bound_state_idx: np.ndarray) -> QpLayout:
        tau_steps = np.unique(np.concatenate([np.arange(min(Nc, Np)),
                                              np.arange(Nc - 1, Np, torque_stride), [Np - 1]]))
        damp_steps = np.unique(np.concatenate([np.arange(1, min(Nc, Np) + 1),
                                               np.arange(Nc, Np + 1, damper_stride), [Np]]))
        n_bodies = n + 1
        held_rows = np.flatnonzero(np.repeat(tau_steps >= Nc, n))
        n_u, n_e, n_s = Nc * n, len(held_rows), n_obs * n_bodies * len(damp_steps)
        r = np.cumsum([0, len(tau_steps) * n, len(bound_state_idx), n_s, n_s])
        return cls(n, Np, Nc, tau_steps, held_rows, np.asarray(bound_state_idx), damp_steps, n_obs,
                   n_bodies, slice(0, n_u), slice(n_u, n_u + n_e), slice(n_u + n_e, n_u + n_e + n_s),
                   slice(r[0], r[1]), slice(r[1], r[2]), slice(r[2], r[3]), slice(r[3], r[4]))


@dataclass
class Qp:
    """``min 1/2 z' P z + q' z  s.t.  l <= A z <= u`` (dense); ``cols`` / ``rows`` map the compact
    problem's columns / rows to the full layout's (``cols`` None: the full problem)."""
    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    l: np.ndarray
    u: np.ndarray
    cols: np.ndarray | None = None
    rows: np.ndarray | None = None
    slack_cols: np.ndarray | None = None   # compact columns that are damper slacks
    finite: bool | None = None             # is_finite_qp, when the assembly knows it (None: not checked)

    @property
    def n_damper(self) -> int:
        """Damper rows of this (compact, :func:`assemble`) QP: rows ``[m - 2 r, m - r)``, slack
        columns ``slack_cols``, ``s >= 0`` rows last."""
        return 0 if self.slack_cols is None else int(self.slack_cols.size)

    def expand(self, z: np.ndarray, nz: int) -> np.ndarray:
        """The compact solution in the full decision vector (dropped columns are 0)."""
        if self.cols is None:
            return z
        full = np.zeros(nz)
        full[self.cols] = z
        return full


class QpSolution(NamedTuple):
    z: np.ndarray | None        # compact solution (None: no answer)
    status: str                 # a key of mpc.STATUS_CODES
    iterations: int
    solve_time_s: float
    raw_status: int             # the solver's own status / exit flag
    backend: str
    active_rows: np.ndarray | None = None    # DAQP: full-layout indices of the rows in its final working set
    active_lower: np.ndarray | None = None   # ... and whether each is at its lower bound
    solves: int = 1                          # QPs solved for this answer (row generation: > 1)


def assemble(layout: QpLayout, P_u: np.ndarray, q_u: np.ndarray, A_tau: np.ndarray, l_tau: np.ndarray,
             u_tau: np.ndarray, held_weight: float, A_bnd: np.ndarray, l_bnd: np.ndarray,
             u_bnd: np.ndarray, damp_rows: np.ndarray, G: np.ndarray, lb: np.ndarray,
             row_weight: np.ndarray, slack_quadratic: float, compiled: bool = False) -> Qp:
    """The compact QP of one step in the layout's order, from its blocks in the input coordinates U.

    P_u (n_u, n_u), q_u (n_u,): the input part of the cost; A_tau (n_tau, n_u), l_tau, u_tau: all
    torque rows; A_bnd, l_bnd, u_bnd: the state-bound rows; damp_rows (r,) the full-layout row
    indices of the active damper rows, G (r, n_u), lb (r,): ``G U + s >= lb``; row_weight (r,) the
    exact-penalty weight of each row's slack. Only the active rows get a slack column and a
    ``s >= 0`` row (module docstring). ``compiled``: the same arrays filled by
    ``kernels.assemble_arrays`` (one call instead of ~25 numpy calls).
    """
    L = layout
    n_u, n_e = L.n_u, L.cols_e.stop - L.cols_e.start
    nr = G.shape[0]
    nz = n_u + n_e + nr
    if compiled:
        P, q, A, l, u, cols, rows, finite = kernels.assemble_arrays(L, P_u, q_u, A_tau, l_tau, u_tau, held_weight,
                                                                    A_bnd, l_bnd, u_bnd, damp_rows, G, lb, row_weight,
                                                                    slack_quadratic)
        return Qp(P, q, A, l, u, cols, rows, np.arange(n_u + n_e, nz), finite)
    nt, nb = A_tau.shape[0], A_bnd.shape[0]
    m = nt + nb + 2 * nr
    P = np.zeros((nz, nz))
    P[:n_u, :n_u] = P_u
    ie = np.arange(n_u, n_u + n_e)
    P[ie, ie] = held_weight
    isl = np.arange(n_u + n_e, nz)
    P[isl, isl] = slack_quadratic
    q = np.zeros(nz)
    q[:n_u] = q_u
    q[isl] = row_weight
    A = np.zeros((m, nz))
    l = np.empty(m)
    u = np.empty(m)
    A[:nt, :n_u] = A_tau
    A[L.held_rows, ie] = -1.0
    l[:nt], u[:nt] = l_tau, u_tau
    r0 = nt
    A[r0:r0 + nb, :n_u] = A_bnd
    l[r0:r0 + nb], u[r0:r0 + nb] = l_bnd, u_bnd
    r0 += nb
    A[r0:r0 + nr, :n_u] = G
    A[r0 + np.arange(nr), isl] = 1.0
    l[r0:r0 + nr], u[r0:r0 + nr] = lb, np.inf
    r0 += nr
    A[r0 + np.arange(nr), isl] = 1.0
    l[r0:], u[r0:] = 0.0, np.inf
    damp_idx = damp_rows - L.rows_damp.start
    cols = np.concatenate([np.arange(n_u + n_e), L.cols_s.start + damp_idx])
    rows = np.concatenate([np.arange(nt), L.rows_bounds.start + np.arange(nb), damp_rows,
                           L.rows_slack.start + damp_idx])
    return Qp(P, q, A, l, u, cols, rows, isl)


def objective(qp: Qp, z: np.ndarray) -> float:
    return float(0.5 * z @ qp.P @ z + qp.q @ z)


def violation(qp: Qp, z: np.ndarray) -> float:
    """Largest violation of ``l <= A z <= u``, in the rows' own units (N m, rad, rad/s, m/s)."""
    if not qp.A.shape[0]:
        return 0.0
    r = qp.A @ z
    return float(np.max(np.maximum(np.maximum(qp.l - r, r - qp.u), 0.0)))


# ------------------------------------------------------------------------------------ backends

class DaqpBackend:
    """DAQP (dual active set, exact): ``primal_tol`` 1e-9 (its default 1e-6 left objective gaps of
    several units on these QPs). The slacks go first, their ``s >= 0`` rows become DAQP's simple
    bounds (no row in its factorisation).

    ``solve(qp, start=sense)`` starts from a working set: ``sense`` an int array indexed by
    full-layout row (``qp.rows``), DAQP's state bits of each row (``_DAQP_ACTIVE``, plus
    ``_DAQP_LOWER`` at its lower bound; e.g. the previous step's active set shifted by one horizon
    step, ``QpLayout.shift_working_set``); None: cold. The answer carries its final working set
    (``active_rows``, ``active_lower``). ``solve_subset`` solves the QP on a subset of its damper
    rows (:func:`solve_generating_rows`). ``compiled``: DAQP's arrays filled by
    ``kernels.daqp_problem`` (None: when numba is there), else by numpy (the same values)."""
    name = 'daqp'

    def __init__(self, primal_tol: float = 1e-9, iter_limit: int = 2000, compiled: bool | None = None) -> None:
        import daqp
        self._daqp = daqp
        self.primal_tol, self.iter_limit = primal_tol, iter_limit
        self.compiled = kernels.AVAILABLE if compiled is None else bool(compiled)

    def solve(self, qp: Qp, z0: np.ndarray | None = None, start: np.ndarray | None = None) -> QpSolution:
        return self.solve_subset(qp, None, start)

    @staticmethod
    def problem(qp: Qp, ks: np.ndarray, start: np.ndarray | None):
        """DAQP's ``(H, f, A, bu, bl, sense, rows)`` for the compact ``qp`` (:func:`assemble`: the
        slacks are its last columns, each in its own damper row with coefficient 1 and in its
        ``s >= 0`` row, and in no other row or cost term) with only the damper rows ``ks``:
        variables ``[s_ks, the other columns]``, constraints ``[s_ks >= 0 (simple bounds), the rows
        before the dampers, the damper rows ks]``; ``rows`` their full-layout indices; ``sense``
        from the working set ``start``. Numpy reference of ``kernels.daqp_problem``."""
        nz, m = qp.P.shape[0], qp.A.shape[0]
        r = qp.n_damper
        nx, d0 = nz - r, m - 2 * r
        k = ks.size
        ik = np.arange(k)
        H = np.zeros((k + nx, k + nx))
        H[ik, ik] = qp.P[nx + ks, nx + ks]
        H[k:, k:] = qp.P[:nx, :nx]
        f = np.concatenate([qp.q[nx + ks], qp.q[:nx]])
        A = np.zeros((d0 + k, k + nx))
        A[:d0, k:] = qp.A[:d0, :nx]
        A[d0 + ik, ik] = 1.0
        A[d0:, k:] = qp.A[d0 + ks, :nx]
        bu = np.concatenate([np.full(k, _BIG), np.minimum(qp.u[:d0], _BIG), np.full(k, _BIG)])
        bl = np.concatenate([np.zeros(k), np.maximum(qp.l[:d0], -_BIG), qp.l[d0 + ks]])
        rows = np.concatenate([qp.rows[d0 + r + ks], qp.rows[:d0], qp.rows[d0 + ks]])
        sense = np.zeros(bu.size, np.int32)
        if start is not None:
            inside = rows < start.size
            sense[inside] = start[rows[inside]]
        return H, f, A, bu, bl, sense, rows

    def solve_subset(self, qp: Qp, keep: np.ndarray | None = None, start: np.ndarray | None = None) -> QpSolution:
        """Solve ``qp`` with only the damper rows ``keep`` ((r,) bool; None: all) and their slacks;
        the answer is in ``qp``'s columns, the dropped slacks 0."""
        nz, r = qp.P.shape[0], qp.n_damper
        if r and not (qp.slack_cols[0] == nz - r and qp.slack_cols[-1] == nz - 1):
            raise ValueError('DaqpBackend: the damper slacks must be the last columns (qp.assemble)')
        if qp.rows is None:
            raise ValueError('DaqpBackend: the QP needs its full-layout rows (qp.assemble)')
        nx = nz - r
        ks = np.arange(r) if keep is None else np.flatnonzero(keep)
        k = ks.size
        if self.compiled:
            H, f, A, bu, bl, sense, rows = kernels.daqp_problem(qp, ks, start, _BIG)
        else:
            H, f, A, bu, bl, sense, rows = self.problem(qp, ks, start)
        t0 = time.perf_counter()
        x, _, flag, info = self._daqp.solve(H, f, A, bu, bl, sense, primal_tol=self.primal_tol,
                                            iter_limit=self.iter_limit)
        dt = time.perf_counter() - t0
        flag = int(flag)
        status = {1: 'solved', 2: 'solved', -1: 'primal_infeasible', -3: 'dual_infeasible',
                  -4: 'max_iter_reached'}.get(flag, 'other_failure')
        z = act_rows = act_lower = None
        if status == 'solved':
            x = np.asarray(x)
            z = np.zeros(nz)
            z[:nx] = x[k:]
            z[nx + ks] = x[:k]
            lam = np.asarray(info['lam'])
            if lam.size == bu.size:
                on = np.flatnonzero(lam)
                act_rows, act_lower = rows[on], lam[on] < 0
        return QpSolution(z, status, int(info['iterations']), dt, flag, self.name, act_rows, act_lower)


def working_set(rows: np.ndarray, lower: np.ndarray, size: int) -> np.ndarray:
    """DAQP's ``sense`` per full-layout row (``size`` rows) for the working set ``rows`` / ``lower``."""
    sense = np.zeros(size, np.int32)
    sense[rows] = np.where(lower, _DAQP_ACTIVE | _DAQP_LOWER, _DAQP_ACTIVE)
    return sense


def solve_generating_rows(backend: DaqpBackend, qp: Qp, seed: np.ndarray, start: np.ndarray | None = None,
                          tol: float = 1e-9, max_solves: int = 8) -> QpSolution:
    """The exact solution of ``qp`` (compact, :func:`assemble`), solving it on a subset of its damper
    rows (constraint generation): start from the rows ``seed`` ((r,) bool) and those in the working
    set ``start`` (:class:`DaqpBackend`); solve; add every dropped row the answer violates (``G x -
    lb < -tol`` with its slack at 0), warm-started from the last working set, until none is. Each
    solve is a relaxation of ``qp``, so the last one's answer (dropped slacks 0) is feasible for
    ``qp`` and optimal: the same answer as one solve of every row. Near-duplicate rows of
    neighbouring horizon steps (issue 13: |cos| 0.9994-1) reach DAQP only when they bind. The
    ``max_solves``-th solve takes every row. ``iterations``, ``solve_time_s`` summed over the
    solves, ``solves`` their number."""
    r = qp.n_damper
    if not r:
        return backend.solve_subset(qp, None, start)
    nz, m = qp.P.shape[0], qp.A.shape[0]
    nx, d0 = nz - r, m - 2 * r
    rows_d = qp.rows[d0:d0 + r]
    keep = np.array(seed, bool)
    if start is not None:
        inside = rows_d < start.size
        keep[inside] |= start[rows_d[inside]] != 0
    Ad, ld = qp.A[d0:d0 + r, :nx], qp.l[d0:d0 + r]
    size = int(qp.rows[-1]) + 1               # the s >= 0 rows come last in the layout
    its, dt, solves = 0, 0.0, 0
    while True:
        full = bool(keep.all()) or solves + 1 >= max_solves
        sol = backend.solve_subset(qp, None if full else keep, start)
        its, dt, solves = its + sol.iterations, dt + sol.solve_time_s, solves + 1
        if sol.z is None or full:
            return sol._replace(iterations=its, solve_time_s=dt, solves=solves)
        viol = ~keep & (Ad @ sol.z[:nx] - ld < -tol)
        if not viol.any():
            return sol._replace(iterations=its, solve_time_s=dt, solves=solves)
        keep |= viol
        start = None if sol.active_rows is None else working_set(sol.active_rows, sol.active_lower, size)


class PiqpBackend:
    """PIQP (proximal interior point, dense): the bounded-time backstop of DAQP (``max_iter``
    interior-point iterations of one n x n factorisation each)."""
    name = 'piqp'

    def __init__(self, eps: float = 1e-9, max_iter: int = 60) -> None:
        import piqp
        self._piqp = piqp
        self.eps, self.max_iter = eps, max_iter

    def solve(self, qp: Qp, z0: np.ndarray | None = None) -> QpSolution:
        piqp = self._piqp
        s = piqp.DenseSolver()
        s.settings.eps_abs = self.eps
        s.settings.eps_rel = self.eps
        s.settings.max_iter = self.max_iter
        s.settings.verbose = False
        A = np.asfortranarray(qp.A) if qp.A.shape[0] else None
        t0 = time.perf_counter()
        s.setup(np.asfortranarray(qp.P), qp.q, None, None, A,
                qp.l if A is not None else None, qp.u if A is not None else None)
        st = s.solve()
        dt = time.perf_counter() - t0
        status = ('solved' if st == piqp.PIQP_SOLVED else 'max_iter_reached'
                  if st == piqp.PIQP_MAX_ITER_REACHED else 'primal_infeasible'
                  if st == piqp.PIQP_PRIMAL_INFEASIBLE else 'dual_infeasible'
                  if st == piqp.PIQP_DUAL_INFEASIBLE else 'other_failure')
        z = np.array(s.result.x, float)
        return QpSolution(z if np.isfinite(z).all() else None, status, int(s.result.info.iter), dt,
                          int(st.value) if hasattr(st, 'value') else int(st), self.name)


_OSQP_STATUS = {
    'solved': 'solved', 'solved inaccurate': 'solved_inaccurate',
    'maximum iterations reached': 'max_iter_reached', 'run time limit reached': 'time_limit_reached',
    'primal infeasible': 'primal_infeasible', 'primal infeasible inaccurate': 'primal_infeasible',
    'dual infeasible': 'dual_infeasible', 'dual infeasible inaccurate': 'dual_infeasible',
}


class OsqpBackend:
    """OSQP (ADMM) on the same QP, set up per step (the compact QP's size changes), warm-started from
    ``z0``. The damper slacks are carried in scaled units ``s / slack_scale`` (the exact-penalty
    weights would otherwise dominate OSQP's cost scaling, docs/controller.md). An ADMM iterate at
    the cap is returned with status ``max_iter_reached``: the caller decides whether to use it."""
    name = 'osqp'

    def __init__(self, config: Any) -> None:
        import osqp
        import scipy.sparse as sp
        self._osqp, self._sp = osqp, sp
        c = config
        self.kw: dict[str, Any] = dict(
            verbose=False, eps_abs=c.osqp_eps_abs, eps_rel=c.osqp_eps_rel, max_iter=c.osqp_max_iter,
            rho=c.osqp_rho, warm_starting=True, polishing=c.osqp_polish, adaptive_rho=True,
            adaptive_rho_interval=c.osqp_adaptive_rho_interval,
            check_termination=c.osqp_check_termination)
        if c.osqp_time_limit > 0:
            self.kw['time_limit'] = c.osqp_time_limit
        self.slack_scale = c.slack_scale

    def solve(self, qp: Qp, z0: np.ndarray | None = None) -> QpSolution:
        sp = self._sp
        nz = qp.P.shape[0]
        d = np.ones(nz)
        if qp.slack_cols is not None:
            d[qp.slack_cols] = self.slack_scale          # z = D z~
        P = qp.P * d[:, None] * d[None, :]
        A = qp.A * d[None, :]
        solver = self._osqp.OSQP()
        t0 = time.perf_counter()
        solver.setup(P=sp.triu(P, format='csc'), q=qp.q * d, A=sp.csc_matrix(A),
                     l=qp.l, u=qp.u, **self.kw)
        if z0 is not None:
            solver.warm_start(x=z0 / d)
        res = solver.solve(raise_error=False)
        dt = time.perf_counter() - t0
        status = _OSQP_STATUS.get(res.info.status, 'other_failure')
        z = None
        if res.x is not None and np.all(np.isfinite(res.x)):
            z = np.asarray(res.x) * d
        return QpSolution(z, status, int(res.info.iter), dt, int(res.info.status_val), self.name)


def make_backend(name: str, config: Any):
    """The backend of ``qp_solver`` (``QP_SOLVERS``)."""
    if name == 'daqp':
        return DaqpBackend()
    if name == 'osqp':
        return OsqpBackend(config)
    raise ValueError(f'unknown qp_solver {name!r} (one of {", ".join(QP_SOLVERS)})')


def reference_solution(qp: Qp, tol: float = 1e-7) -> np.ndarray:
    """A high-accuracy solution, independent of DAQP and OSQP, for tests: PIQP at 1e-10, then the
    equality-constrained KKT system of the rows it finds active (within ``tol``) solved exactly."""
    sol = PiqpBackend(eps=1e-10, max_iter=500).solve(qp)
    if sol.z is None:
        raise RuntimeError(f'reference solve failed: {sol.status}')
    z = sol.z
    if not qp.A.shape[0]:
        return np.linalg.solve(qp.P, -qp.q)
    r = qp.A @ z
    scale = np.maximum(1.0, np.abs(r))
    lo_act = np.isfinite(qp.l) & (np.abs(r - qp.l) <= tol * scale)
    hi_act = np.isfinite(qp.u) & (np.abs(r - qp.u) <= tol * scale) & ~lo_act
    act = np.flatnonzero(lo_act | hi_act)
    b = np.where(lo_act, qp.l, qp.u)[act]
    Aa = qp.A[act]
    # independent active rows only (a degenerate vertex can carry more active rows than columns)
    if act.size:
        _, R_, piv = __import__('scipy.linalg', fromlist=['qr']).qr(Aa.T, pivoting=True, mode='economic')
        rank = int(np.sum(np.abs(np.diag(R_)) > 1e-10 * max(1.0, abs(R_[0, 0]))))
        keep = np.sort(piv[:rank])
        Aa, b = Aa[keep], b[keep]
    nz, na = qp.P.shape[0], Aa.shape[0]
    K = np.zeros((nz + na, nz + na))
    K[:nz, :nz] = qp.P
    K[:nz, nz:] = Aa.T
    K[nz:, :nz] = Aa
    x = np.linalg.solve(K, np.concatenate([-qp.q, b]))[:nz]
    # keep the polished point only if it is at least as good: no more infeasible than PIQP's (to
    # rounding) and not worse. The tolerance must stay at rounding level: a slack pushed 1e-11 below
    # its bound "gains" 1e9 * 1e-11 = 0.01 of objective through the exact-penalty weight (measured on
    # the braking_rows_hard QPs with a 1e-9 tolerance: a reference 1e-6 better than PIQP and DAQP)
    if violation(qp, x) <= violation(qp, z) + 1e-13 and objective(qp, x) <= objective(qp, z) + 1e-9 * (
            1 + abs(objective(qp, z))):
        return x
    return z


def is_finite_qp(qp: Qp) -> bool:
    """Finite P, q, A and no NaN in l, u (``qp.finite`` when the compiled assembly checked it)."""
    if qp.finite is not None:
        return qp.finite
    return bool(np.isfinite(qp.P).all() and np.isfinite(qp.q).all() and np.isfinite(qp.A).all()
                and not np.isnan(qp.l).any() and not np.isnan(qp.u).any())
