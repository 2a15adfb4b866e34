"""Condensed prediction of the feedback-linearised joint dynamics (Eq. 11-12), pure numpy.

With ``x = [theta, theta_dot]`` (2n,) and ``u = theta_ddot`` (n,), the exact zero-order-hold model
of period ``h`` is the double integrator (Eq. 11)::

    x(k+1) = A_d x(k) + B_d u(k),   A_d = [[I, hI], [0, I]],   B_d = [[h^2/2 I], [h I]].

The input sequence is parametrised by its increments ``dU = [du(k), .., du(k+Nc-1)]`` (n Nc,):
``u(k+j) = u(k-1) + sum_{i <= min(j, Nc-1)} du(k+i)`` (held after Nc). Stacking the outputs
``Y = [y(k+1), .., y(k+Np)]`` with ``y = C x`` gives Eq. (12)::

    Y = Phi x(k) + Upsilon u(k-1) + Theta dU

with ``Phi`` rows ``C A^j``, ``Upsilon`` rows ``sum_{i<j} C A^i B`` and ``Theta`` block
lower-triangular (block ``(j, i)`` = ``sum_{l=0}^{j-1-i} C A^l B`` for ``i < Nc - 1``, the last
column collecting the held input). Also the input map ``U = Omega u(k-1) + Psi dU`` (Eq. 19).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['discrete_double_integrator', 'CondensedModel', 'condense', 'rollout']


def discrete_double_integrator(n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A_d (2n, 2n), B_d (2n, n))`` of Eq. (11), exact ZOH of ``theta_ddot = u`` with period h [s]."""
    I = np.eye(n)
    A = np.block([[I, h * I], [np.zeros((n, n)), I]])
    B = np.vstack([0.5 * h * h * I, h * I])
    return A, B


@dataclass(frozen=True)
class CondensedModel:
    """Matrices of Eq. (12) and (19) for the full state (``C = I``).

    Attributes
    ----------
    Phi : (Np, 2n, 2n)        x(k+j+1) = Phi[j] x(k) + ...
    Upsilon : (Np, 2n, n)
    Theta : (Np, 2n, Nc, n)   state response to dU
    Omega : (Np, n, n)        u(k+j) = Omega[j] u(k-1) + Psi[j] dU  (Omega[j] = I)
    Psi : (Np, n, Nc, n)
    """
    n: int
    h: float
    Np: int
    Nc: int
    Phi: np.ndarray
    Upsilon: np.ndarray
    Theta: np.ndarray
    Omega: np.ndarray
    Psi: np.ndarray

    def flat(self, C: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stacked ``(Phi (Np p, 2n), Upsilon (Np p, n), Theta (Np p, Nc n))`` for ``y = C x``
        (C (p, 2n), default the identity)."""
        if C is None:
            C = np.eye(2 * self.n)
        p = C.shape[0]
        Phi = np.einsum('ab,jbc->jac', C, self.Phi).reshape(self.Np * p, 2 * self.n)
        Ups = np.einsum('ab,jbc->jac', C, self.Upsilon).reshape(self.Np * p, self.n)
        Th = np.einsum('ab,jbic->jaic', C, self.Theta).reshape(self.Np * p, self.Nc * self.n)
        return Phi, Ups, Th


def condense(n: int, h: float, Np: int, Nc: int) -> CondensedModel:
    """Build the condensed matrices (vectorised; closed forms of the double-integrator powers).

    ``A^j = [[I, j h I], [0, I]]`` and ``sum_{l<m} A^l B = [[m^2 h^2 / 2 I], [m h I]]`` (the
    response to a unit input held for m steps), so every block is a scalar times the identity.
    """
    I = np.eye(n)
    j = np.arange(1, Np + 1)                                  # predicted step index k+j
    Phi = np.zeros((Np, 2 * n, 2 * n))
    Phi[:, :n, :n] = I
    Phi[:, n:, n:] = I
    Phi[:, :n, n:] = (j * h)[:, None, None] * I
    # response at step j to a unit input applied from step i on (held to the end): m = j - i steps
    def held(m: np.ndarray) -> np.ndarray:                    # (..., 2n, n)
        m = np.maximum(m, 0).astype(float)
        out = np.zeros(m.shape + (2 * n, n))
        out[..., :n, :] = (0.5 * h * h * m * m)[..., None, None] * I
        out[..., n:, :] = (h * m)[..., None, None] * I
        return out
    Upsilon = held(j)                                         # u(k-1) held from step 0
    i = np.arange(Nc)
    Theta = np.swapaxes(held(j[:, None] - i[None, :]), 1, 2)  # (Np, 2n, Nc, n)
    Omega = np.broadcast_to(I, (Np, n, n)).copy()
    jj = np.arange(Np)
    Psi = ((i[None, :] <= jj[:, None]).astype(float)[:, None, :, None] * I[None, :, None, :])
    return CondensedModel(n, float(h), Np, Nc, Phi, Upsilon, Theta, Omega, Psi)


def rollout(x0: np.ndarray, u_prev: np.ndarray, dU: np.ndarray, h: float, Np: int) -> tuple[np.ndarray, np.ndarray]:
    """Direct step-by-step simulation of Eq. (11) (the independent answer for the tests).

    Parameters
    ----------
    x0 : (2n,) [rad, rad/s]; u_prev : (n,) [rad/s^2]; dU : (Nc, n) [rad/s^2]

    Returns
    -------
    X : (Np, 2n) states x(k+1..k+Np); U : (Np, n) inputs u(k..k+Np-1).
    """
    n = x0.shape[0] // 2
    A, B = discrete_double_integrator(n, h)
    X = np.zeros((Np, 2 * n))
    U = np.zeros((Np, n))
    x, u = np.asarray(x0, float), np.asarray(u_prev, float).copy()
    for k in range(Np):
        if k < dU.shape[0]:
            u = u + dU[k]
        x = A @ x + B @ u
        X[k], U[k] = x, u
    return X, U
