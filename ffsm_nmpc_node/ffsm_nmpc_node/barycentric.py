"""Fast zero-momentum kinematics and reduced dynamics for the controller (pure numpy).

The same physics as ``ffsm_model.model`` (and tested against it), written in the form the
controller evaluates at every horizon point, cheaply and vectorised: with zero linear momentum
and the system CoM at the ``world`` origin, every body-fixed point is a constant linear
combination of the unit vectors of the absolute body angles (Vafa and Dubowsky's "virtual
manipulator" / barycentric vectors)::

    phi_0 = psi0 + alpha          (base; alpha = direction of the joint-1 mount)
    phi_k = psi0 + theta_1 + .. + theta_k      (link k)
    p = sum_k W[p, k] e(phi_k),   e(phi) = (cos phi, sin phi)        [m]

so positions, their derivatives w.r.t. theta at fixed psi0, and the rotation about the CoM
(``dp/dpsi0 = perp(p)``) come out of one ``cos``/``sin`` evaluation. The kinetic energy is
``1/2 phid^T D(phi) phid`` with ``D = G o cos(phi_k - phi_l) + diag(I)`` (G constant), so:

- zero angular momentum: ``psi0_dot = a(theta) . theta_dot``, ``a = -(1^T D S) / (1^T D 1)``
  (S maps joint rates to link rates);
- ``phid = B theta_dot`` with ``B = S + 1 a``; the generalized inertia of Eq. (3) is
  ``H = B^T D B``;
- Lagrange in the absolute angles gives ``D phidd + h = E^T tau`` with
  ``h_k = sum_l G_kl sin(phi_k - phi_l) phid_l^2``; since ``B^T D 1 = 0`` the reduced Coriolis term of
  Eq. (3) is ``c = B^T h(phi, B theta_dot)``.
"""
from __future__ import annotations

import math

import numpy as np

from ffsm_model.model import FfsmModel

__all__ = ['BarycentricModel', 'perp']


def perp(v: np.ndarray) -> np.ndarray:
    """Rotate (..., 2) vectors by +90 deg."""
    out = np.empty(v.shape)
    np.negative(v[..., 1], out=out[..., 0])
    out[..., 1] = v[..., 0]
    return out


class BarycentricModel:
    """Constant barycentric coefficients of an ``FfsmModel``; evaluation is vectorised over batches.

    Points (rows of ``W``): ``0`` the base CoM, ``1..n`` joints 1..n, ``n+1`` the end effector.
    """

    def __init__(self, model: FfsmModel) -> None:
        n = model.n
        self.model = model
        self.n = n
        mx, my = model.mount
        self.mount_len = math.hypot(mx, my)
        self.alpha = math.atan2(my, mx) if self.mount_len > 0 else 0.0
        L = np.array([lk.length for lk in model.links])
        a = np.array([lk.a for lk in model.links])
        m = np.array([model.m0] + [lk.m for lk in model.links])
        # positions relative to the base CoM, coefficients on e(phi_0..phi_n)
        Pcom = np.zeros((n + 1, n + 1))
        Pjoint = np.zeros((n + 1, n + 1))       # joints 1..n and the EE
        for i in range(1, n + 1):
            Pcom[i, 0] = self.mount_len
            Pcom[i, 1:i] = L[:i - 1]
            Pcom[i, i] = a[i - 1]
        for i in range(n + 1):
            Pjoint[i, 0] = self.mount_len
            Pjoint[i, 1:i + 1] = L[:i]
        cbar = m @ Pcom / m.sum()
        Wcom = Pcom - cbar
        self.W = np.vstack([-cbar[None, :], Pjoint - cbar])              # (n+2, n+1)
        self.G = np.einsum('i,ik,il->kl', m, Wcom, Wcom)                  # (n+1, n+1)
        self.Idiag = np.array([model.I0] + [lk.I for lk in model.links])
        self._Imat = np.diag(self.Idiag)
        S = np.zeros((n + 1, n))
        for k in range(1, n + 1):
            S[k, :k] = 1.0
        self.S = S
        self.E = np.zeros((n, n + 1))
        for j in range(n):
            self.E[j, j + 1] = 1.0
            self.E[j, j] = -1.0
        w, hgt = model.base_size
        corners = np.array([[-w / 2, -hgt / 2], [w / 2, -hgt / 2], [w / 2, hgt / 2], [-w / 2, hgt / 2]])
        self.base_local = corners                                         # base frame (4, 2)

    # ------------------------------------------------------------------------------------------
    def angles(self, theta: np.ndarray, psi0: np.ndarray) -> np.ndarray:
        """Absolute angles phi (..., n+1) [rad]."""
        psi0 = np.asarray(psi0, float)
        theta = np.asarray(theta, float)
        out = np.empty(theta.shape[:-1] + (theta.shape[-1] + 1,))
        out[..., 0] = psi0 + self.alpha
        np.cumsum(theta, axis=-1, out=out[..., 1:])
        out[..., 1:] += psi0[..., None]
        return out

    def inertia_terms(self, phi: np.ndarray):
        """``D (..., n+1, n+1)``, ``a (..., n)``, ``B (..., n+1, n)``."""
        dphi = phi[..., :, None] - phi[..., None, :]
        D = self.G * np.cos(dphi) + self._Imat
        D1 = D.sum(axis=-2)                                   # 1^T D, (..., n+1)
        den = D1.sum(axis=-1)                                 # 1^T D 1
        a = -(D1 @ self.S) / den[..., None]
        B = self.S + a[..., None, :]
        return D, a, B, dphi, den

    def evaluate(self, theta: np.ndarray, theta_dot: np.ndarray, psi0: np.ndarray,
                 dynamics: bool = True, da: bool = False, with_a: bool = False) -> dict:
        """Everything the controller needs at a batch of states.

        Parameters
        ----------
        theta, theta_dot : (..., n) [rad, rad/s]; psi0 : (...) [rad]

        Returns
        -------
        dict with
          ``points`` (..., n+2, 2) base CoM, joints 1..n, EE [m] (CoM at the origin);
          ``dpoints`` (..., n+2, 2, n) d points / d theta at fixed psi0 [m/rad];
          ``corners`` (..., 4, 2) base corners [m];
          ``a`` (..., n) psi0_dot = a . theta_dot; ``H`` (..., n, n); ``c`` (..., n);
          ``da`` (..., n, n) with ``da[..., i, m] = d a_i / d theta_m`` (if requested).
        ``a`` is there with ``dynamics``, ``da`` or ``with_a``; ``H`` and ``c`` only with ``dynamics``.
        """
        phi = self.angles(theta, psi0)
        e = np.empty(phi.shape + (2,))                                    # (..., n+1, 2)
        np.cos(phi, out=e[..., 0])
        np.sin(phi, out=e[..., 1])
        pe = perp(e)
        points = np.einsum('pk,...kx->...px', self.W, e)
        # d p / d theta_j = sum_k W[p,k] perp(e_k) S[k,j]
        dpoints = np.einsum('pk,...kx,kj->...pxj', self.W, pe, self.S)
        c0, s0 = np.cos(psi0), np.sin(psi0)
        bl = self.base_local
        rot = np.empty(np.shape(c0) + bl.shape)
        rot[..., 0] = c0[..., None] * bl[:, 0] - s0[..., None] * bl[:, 1]
        rot[..., 1] = s0[..., None] * bl[:, 0] + c0[..., None] * bl[:, 1]
        out = {'points': points, 'dpoints': dpoints, 'corners': points[..., 0:1, :] + rot, 'phi': phi}
        if dynamics or da or with_a:
            D, a, B, dphi, den = self.inertia_terms(phi)
            out['a'] = a
            if dynamics:
                out['H'] = np.einsum('...ki,...kl,...lj->...ij', B, D, B)
                phid = np.einsum('...kj,...j->...k', B, theta_dot)
                hvec = np.einsum('...kl,...l->...k', self.G * np.sin(dphi), phid ** 2)
                out['c'] = np.einsum('...ki,...k->...i', B, hvec)
            if da:
                # directional derivatives of a along unit joint displacements (psi0 fixed)
                w = self.S.T                                              # (n, n+1): phi change per theta_m
                dw = w[:, :, None] - w[:, None, :]                        # (n, n+1, n+1)
                dD = -(self.G * np.sin(dphi))[..., None, :, :] * dw      # (..., n, n+1, n+1)
                dD1 = dD.sum(axis=-2)                                     # (..., n, n+1)
                D1 = D.sum(axis=-2)
                num = D1 @ self.S                                         # (..., n)
                dnum = dD1 @ self.S                                       # (..., n_m, n_i)
                dden = dD1.sum(axis=-1)                                   # (..., n_m)
                da_mi = -dnum / den[..., None, None] + num[..., None, :] * (dden / den[..., None] ** 2)[..., None]
                out['da'] = np.swapaxes(da_mi, -1, -2)                    # (..., i, m)
        return out
