"""Compiled twin of the plant's control period (numba, pure, no rclpy).

    ok = rk4_period(consts, x, h, k, tau, out)     # = plant._rk4_constant(model, x, h, k, tau)

One call integrates ``k`` classical RK4 steps of the augmented state ``x = [q, qd, W]`` under a
constant torque: the arithmetic of :func:`ffsm_sim.plant._rk4_constant` and of
:func:`ffsm_model.model.forward_dynamics_single` (the same Newton-Euler projection, ``M = J^T W J + C``,
``rhs = [0, 0, 0, tau] - J^T W a``) written element by element, with M solved by Cholesky (M is
symmetric positive definite) instead of LAPACK's LU. The two paths agree to rounding
(``tests/test_plant.py``: 1e-12 over a long run). Why: the plant's 40 forward-dynamics calls per
10 ms period were most of the simulator's CPU and sit on the lockstep graph's critical path
(issue 16; ``tools/profile_graph.py plant`` measures both).

``rk4_period`` returns False, and leaves ``out`` undefined, when a Cholesky pivot is not positive
and finite or the result is not finite (a singular M, a diverged state): the plant then integrates
the same period with the numpy path, which raises or returns exactly as before.
"""
from __future__ import annotations

import math

import numpy as np

from ffsm_model.jit import AVAILABLE, jit
from ffsm_model.model import FfsmModel, _constant_inertia

__all__ = ['AVAILABLE', 'constants', 'rk4_period', 'warm_up']


def constants(model: FfsmModel) -> tuple:
    """The model's arrays the kernel takes: a, L, m per link; the mount (2,); the constant part of
    M (3+n, 3+n); the row weights (2n,)."""
    a = np.array([lk.a for lk in model.links], dtype=float)
    L = np.array([lk.length for lk in model.links], dtype=float)
    m = np.array([lk.m for lk in model.links], dtype=float)
    return (a, L, np.array(model.mount, dtype=float), np.array(_constant_inertia(model)), np.repeat(m, 2))


@jit
def _qdd(a, L, mount, C, mrow, x, tau, J, acc, M, rhs, out, o):
    """Forward dynamics at the augmented state ``x``: qdd into ``out[o:o + 3 + n]``; False if the
    Cholesky factorisation of M fails."""
    n = a.shape[0]
    dof = 3 + n
    psi = x[2]
    cp, sp = math.cos(psi), math.sin(psi)
    jx = cp * mount[0] - sp * mount[1]
    jy = sp * mount[0] + cp * mount[1]
    psid = x[dof + 2]
    w0 = psid * psid
    J[:, :] = 0.0
    jxs = np.empty(n)
    jys = np.empty(n)
    phi, phid = psi, psid
    ax, ay = -w0 * jx, -w0 * jy
    for i in range(n):
        phi += x[3 + i]
        phid += x[dof + 3 + i]
        ex, ey = math.cos(phi), math.sin(phi)
        jxs[i] = jx
        jys[i] = jy
        cx, cy = jx + a[i] * ex, jy + a[i] * ey
        rx, ry = 2 * i, 2 * i + 1
        J[rx, 0] = 1.0
        J[ry, 1] = 1.0
        J[rx, 2] = -cy
        J[ry, 2] = cx
        for k in range(i + 1):
            J[rx, 3 + k] = jys[k] - cy
            J[ry, 3 + k] = cx - jxs[k]
        w2 = phid * phid
        acc[rx] = ax - w2 * a[i] * ex
        acc[ry] = ay - w2 * a[i] * ey
        ax -= w2 * L[i] * ex
        ay -= w2 * L[i] * ey
        jx += L[i] * ex
        jy += L[i] * ey
    rows = 2 * n
    for r in range(dof):
        s = 0.0
        for j in range(rows):
            s += J[j, r] * mrow[j] * acc[j]
        rhs[r] = -s
        for c in range(r + 1):
            s = 0.0
            for j in range(rows):
                s += J[j, r] * mrow[j] * J[j, c]
            M[r, c] = s + C[r, c]
    for i in range(n):
        rhs[3 + i] += tau[i]
    # Cholesky M = G G^T in the lower triangle of M (the upper one is never read)
    for j in range(dof):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        if not (d > 0.0 and d < math.inf):
            return False
        d = math.sqrt(d)
        M[j, j] = d
        for i in range(j + 1, dof):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s / d
    for i in range(dof):                              # G y = rhs
        s = rhs[i]
        for k in range(i):
            s -= M[i, k] * rhs[k]
        rhs[i] = s / M[i, i]
    for i in range(dof - 1, -1, -1):                  # G^T qdd = y
        s = rhs[i]
        for k in range(i + 1, dof):
            s -= M[k, i] * rhs[k]
        rhs[i] = s / M[i, i]
    for i in range(dof):
        out[o + i] = rhs[i]
    return True


@jit
def _deriv(a, L, mount, C, mrow, x, tau, J, acc, M, rhs, out):
    n = a.shape[0]
    dof = 3 + n
    for i in range(dof):
        out[i] = x[dof + i]
    w = 0.0
    for i in range(n):
        w += tau[i] * x[dof + 3 + i]
    out[2 * dof] = w
    return _qdd(a, L, mount, C, mrow, x, tau, J, acc, M, rhs, out, dof)


@jit
def _stage(x, c, k, out):
    """An RK4 stage's state ``out = x + c k`` (numpy's ``x + c * k``, element by element)."""
    for i in range(x.shape[0]):
        out[i] = x[i] + c * k[i]


@jit
def _rk4_kernel(a, L, mount, C, mrow, x0, h, steps, tau, out):
    n = a.shape[0]
    dof = 3 + n
    nx = x0.shape[0]
    J = np.empty((2 * n, dof))
    acc = np.empty(2 * n)
    M = np.empty((dof, dof))
    rhs = np.empty(dof)
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    xs = np.empty(nx)
    half, sixth = 0.5 * h, h / 6.0
    for i in range(nx):
        out[i] = x0[i]
    for _ in range(steps):
        if not _deriv(a, L, mount, C, mrow, out, tau, J, acc, M, rhs, k1):
            return False
        _stage(out, half, k1, xs)
        if not _deriv(a, L, mount, C, mrow, xs, tau, J, acc, M, rhs, k2):
            return False
        _stage(out, half, k2, xs)
        if not _deriv(a, L, mount, C, mrow, xs, tau, J, acc, M, rhs, k3):
            return False
        _stage(out, h, k3, xs)
        if not _deriv(a, L, mount, C, mrow, xs, tau, J, acc, M, rhs, k4):
            return False
        for i in range(nx):
            out[i] = out[i] + sixth * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i])
    for i in range(nx):
        if not math.isfinite(out[i]):
            return False
    return True


def rk4_period(consts: tuple, x: np.ndarray, h: float, steps: int, tau: np.ndarray, out: np.ndarray) -> bool:
    """``steps`` RK4 steps of ``h`` [s] from ``x`` (2 (3+n) + 1,) under the constant ``tau`` (n,)
    [N m], into ``out`` (same shape as ``x``). False: not integrable here (see the module)."""
    a, L, mount, C, mrow = consts
    return bool(_rk4_kernel(a, L, mount, C, mrow, x, float(h), int(steps), tau, out))


def warm_up(model: FfsmModel) -> None:
    """Compile (or load from the cache) the kernel with the argument types the plant passes."""
    from ffsm_model.model import configuration_at_rest
    n = model.n
    x = np.concatenate([configuration_at_rest(model, np.zeros(n)), np.zeros(3 + n), [0.0]])
    rk4_period(constants(model), x, 0.001, 1, np.zeros(n), np.empty_like(x))
