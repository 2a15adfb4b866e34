"""Velocity-damper anti-collision data (Eq. 4-7, 21), vectorised over horizon steps and obstacles.

For every obstacle (a disc ``[x, y, vx, vy, radius]``) and every body -- link segments 1..n and
the base rectangle -- the nearest point ``P`` of the body to the obstacle centre ``o`` gives the
clearance ``d = |o - P| - radius`` and the unit normal ``nv = (o - P) / |o - P|`` (body to
obstacle). With the zero-momentum kinematics (``ffsm_nmpc_node.barycentric``) ``P = R(psi0)
g_P(theta)`` about the system CoM, so

- ``dd/dtheta |psi0 = -nv^T R dg_P`` and ``dd/dpsi0 = -nv^T perp(P)``;
- ``d_dot = nv^T (v_o - J_g theta_dot)`` (Eq. 4 with the misprint fixed), ``J_g = R dg_P +
  perp(P) a(theta)^T`` the generalized Jacobian (base reaction included).

The damper of Eq. (5) ``d_dot >= -xi (d - d_u) / (d_act - d_u)`` is linear in ``theta_dot`` and,
linearised, in ``theta`` and ``psi0`` (Eq. 7). ``mpc.py`` stacks these rows over the horizon.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ['BodyClearance', 'clearances', 'rotate']


def rotate(psi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(psi) v, psi (...), v (..., 2) (broadcast over trailing point dims by the caller)."""
    c, s = np.cos(psi), np.sin(psi)
    x, y = v[..., 0], v[..., 1]
    rx = c * x - s * y
    out = np.empty(rx.shape + (2,))
    out[..., 0] = rx
    out[..., 1] = s * x + c * y
    return out


class BodyClearance(NamedTuple):
    """Clearances of B bodies (link 1..n, then the base) to m obstacles, at a batch of states.

    Shapes with batch ``(...)``: ``d`` (..., m, B) [m]; ``normal`` (..., m, B, 2); ``point``
    (..., m, B, 2) [m]; ``dd_dtheta`` (..., m, B, n) at fixed psi0 [m/rad]; ``dd_dpsi``
    (..., m, B) [m/rad]; ``jg`` (..., m, B, 2, n) generalized Jacobian of the nearest point.
    """
    d: np.ndarray
    normal: np.ndarray
    point: np.ndarray
    dd_dtheta: np.ndarray
    dd_dpsi: np.ndarray
    jg: np.ndarray


def clearances(ev: dict, psi: np.ndarray, obstacles: np.ndarray) -> BodyClearance:
    """Nearest points, clearances and their derivatives.

    Parameters
    ----------
    ev : ``BarycentricModel.evaluate`` output at ``psi0 = 0`` for a batch (...) of joint states
        (``points`` (..., n+2, 2), ``dpoints`` (..., n+2, 2, n), ``corners`` (..., 4, 2), ``a``).
    psi : (...) base attitudes [rad]; the geometry is rotated by R(psi) about the CoM.
    obstacles : (..., m, 3) obstacle centre [m] and radius [m] at the same instants.
    """
    pts0, dpts0, cor0 = ev['points'], ev['dpoints'], ev['corners']
    n = dpts0.shape[-1]
    B = n + 1
    # Everything below works on x / y components to keep the number of numpy calls small; the
    # arithmetic is term for term that of rotate / nearest_point_on_segment / np.linalg.norm.
    psi = np.asarray(psi, dtype=float)
    c, s = np.cos(psi)[..., None], np.sin(psi)[..., None]
    v = np.concatenate([pts0, cor0], axis=-2)                    # (..., n+6, 2): points, corners
    vx, vy = v[..., 0], v[..., 1]
    px, py = c * vx - s * vy, s * vx + c * vy                    # rotated by R(psi)
    c2, s2 = c[..., None], s[..., None]
    dx, dy = dpts0[..., 0, :], dpts0[..., 1, :]
    dpts = np.empty(dpts0.shape)                                 # (..., n+2, 2, n)
    dpts[..., 0, :] = c2 * dx - s2 * dy
    dpts[..., 1, :] = s2 * dx + c2 * dy
    # segments: links k = 1..n (point rows k .. k+1), then the base edges (corner i .. i+1)
    ia, ib = _segment_index(n)
    ax, ay = px[..., None, ia], py[..., None, ia]               # (..., 1, n+4)
    abx, aby = px[..., None, ib] - ax, py[..., None, ib] - ay
    ox, oy = obstacles[..., 0:1], obstacles[..., 1:2]            # (..., m, 1)
    rad = obstacles[..., 2]
    wx, wy = ox - ax, oy - ay                                    # (..., m, n+4)
    den = abx * abx + aby * aby
    num = wx * abx + wy * aby
    pos = den > 0
    t = np.clip(np.where(pos, num / np.where(pos, den, 1.0), 0.0), 0.0, 1.0)
    Px, Py = ax + t * abx, ay + t * aby
    ex, ey = ox - Px, oy - Py
    dist_all = np.sqrt(ex * ex + ey * ey)
    # base: nearest of its edges; inside when left of every (counter-clockwise) edge
    kb = np.argmin(dist_all[..., n:], axis=-1)                  # (..., m)
    nseg = dist_all.shape[-1]
    flat = np.arange(0, kb.size * nseg, nseg).reshape(kb.shape) + (n + kb)   # into f.ravel()
    cross = abx[..., n:] * wy[..., n:] - aby[..., n:] * wx[..., n:]
    inside = cross.min(axis=-1) >= 0                             # (..., m); NaN -> False as before
    # links keep their own segment, the base takes its nearest edge: one gather for the five fields
    F = np.empty((5,) + dist_all.shape[:-1] + (B,))
    for i, f in enumerate((Px, Py, ex, ey, dist_all)):
        F[i, ..., :n] = f[..., :n]
        F[i, ..., n] = f.ravel()[flat]
    Px, Py, ex, ey, dist = F                                     # (..., m, B)
    tl = t[..., :n]
    # body to obstacle normal and clearance; the base flips when the centre is inside it
    sc = np.maximum(dist, 1e-12)
    nv = np.empty(dist.shape + (2,))
    np.divide(ex, sc, out=nv[..., 0])
    np.divide(ey, sc, out=nv[..., 1])
    nx, ny = nv[..., 0], nv[..., 1]
    d = dist - rad[..., None]
    if inside.any():
        d[..., n] = np.where(inside, -dist[..., n] - rad, d[..., n])
        nx[..., n] = np.where(inside, -nx[..., n], nx[..., n])
        ny[..., n] = np.where(inside, -ny[..., n], ny[..., n])
    # d P / d theta (fixed psi): links interpolate their end points; base: the base CoM's
    dP = np.empty(d.shape + (2, n))                              # (..., m, B, 2, n)
    dP[..., :n, :, :] = ((1.0 - tl)[..., None, None] * dpts[..., None, 1:n + 1, :, :]
                         + tl[..., None, None] * dpts[..., None, 2:n + 2, :, :])
    dP[..., n, :, :] = dpts[..., None, 0, :, :]
    P = np.empty(dist.shape + (2,))
    P[..., 0] = Px
    P[..., 1] = Py
    dd_dtheta = -(nx[..., None] * dP[..., 0, :] + ny[..., None] * dP[..., 1, :])
    dd_dpsi = -(nx * -Py + ny * Px)
    a = ev['a']
    pP = np.empty(dist.shape + (2,))
    pP[..., 0] = -Py
    pP[..., 1] = Px
    jg = dP + pP[..., :, None] * a[..., None, None, None, :]
    return BodyClearance(d, nv, P, dd_dtheta, dd_dpsi, jg)


_SEGMENTS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _segment_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Start / end rows of the n link segments and the 4 base edges in ``[points, corners]``."""
    if n not in _SEGMENTS:
        corner = n + 2 + np.arange(4)
        _SEGMENTS[n] = (np.concatenate([np.arange(1, n + 1), corner]),
                        np.concatenate([np.arange(2, n + 2), np.roll(corner, -1)]))
    return _SEGMENTS[n]
