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

from ffsm_model.geometry import nearest_point_on_convex_polygon, nearest_point_on_segment
from ffsm_nmpc_node.barycentric import perp

__all__ = ['BodyClearance', 'clearances', 'rotate']


def rotate(psi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(psi) v, psi (...), v (..., 2) (broadcast over trailing point dims by the caller)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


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
    R = lambda v: rotate(psi.reshape(psi.shape + (1,) * (v.ndim - psi.ndim - 1)), v)  # noqa: E731
    pts = R(ev['points'])                                        # (..., n+2, 2)
    dpts = np.moveaxis(R(np.moveaxis(ev['dpoints'], -1, -2)), -2, -1)     # (..., n+2, 2, n)
    corners = R(ev['corners'])                                   # (..., 4, 2)
    o = obstacles[..., 0:2]                                      # (..., m, 2)
    rad = obstacles[..., 2]
    n = dpts.shape[-1]
    # links: segment between point rows k and k+1 (joint k .. joint k+1 / EE), k = 1..n
    A = pts[..., None, 1:n + 1, :]                               # (..., 1, n, 2)
    Bp = pts[..., None, 2:n + 2, :]
    Pl, s = nearest_point_on_segment(A, Bp, o[..., :, None, :])  # (..., m, n, 2), (..., m, n)
    dA = dpts[..., None, 1:n + 1, :, :]
    dB = dpts[..., None, 2:n + 2, :, :]
    dPl = (1.0 - s)[..., None, None] * dA + s[..., None, None] * dB          # (..., m, n, 2, n)
    # base: nearest boundary point (a base-fixed point: d/dtheta at fixed psi = that of the base CoM)
    Pb, _ = nearest_point_on_convex_polygon(corners[..., None, :, :], o)     # (..., m, 2)
    dPb = np.broadcast_to(dpts[..., None, 0, :, :], Pb.shape[:-1] + (2, n))
    P = np.concatenate([Pl, Pb[..., None, :]], axis=-2)         # (..., m, n+1, 2)
    dP = np.concatenate([dPl, dPb[..., None, :, :]], axis=-3)   # (..., m, n+1, 2, n)
    diff = o[..., :, None, :] - P
    dist = np.linalg.norm(diff, axis=-1)
    nv = diff / np.maximum(dist, 1e-12)[..., None]
    # base inside-check: if the obstacle centre is inside the base, flip to a negative clearance
    d = dist - rad[..., None]
    inside = _inside(corners, o)
    d[..., n] = np.where(inside, -dist[..., n] - rad, d[..., n])
    nv[..., n, :] = np.where(inside[..., None], -nv[..., n, :], nv[..., n, :])
    dd_dtheta = -np.einsum('...x,...xj->...j', nv, dP)
    pP = perp(P)
    dd_dpsi = -np.einsum('...x,...x->...', nv, pP)
    a = ev['a']
    jg = dP + pP[..., :, None] * a[..., None, None, None, :]
    return BodyClearance(d, nv, P, dd_dtheta, dd_dpsi, jg)


def _inside(corners: np.ndarray, o: np.ndarray) -> np.ndarray:
    v = corners[..., None, :, :]
    e = np.roll(v, -1, axis=-2) - v
    w = o[..., None, :] - v
    cross = e[..., 0] * w[..., 1] - e[..., 1] * w[..., 0]
    return np.all(cross >= 0, axis=-1)
