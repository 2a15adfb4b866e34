"""Inverse kinematics at rest (pure): the configuration with the end effector on a target, zero
momentum, the system centre of mass at the origin. The one IK of the project: the closed loop,
the scenarios, the campaigns, the bench and the IPOPT peer all start from it (issue 18).

    q0 = initial_configuration(model, (1.0, 0.0))           # (3+n,) [x0, y0, psi0, theta]
    theta0 = initial_theta(model, (1.0, 0.0))               # (n,)
    theta = newton_rest_ik(ee, jac, theta_guess, target)    # any EE map (the peer's symbolic model)
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ffsm_model import model as fm

__all__ = ['newton_rest_ik', 'initial_configuration', 'initial_theta', 'elbow_guess']


def newton_rest_ik(ee: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], np.ndarray],
                   theta0: Any, target: Any, tol: float = 1e-13, iterations: int = 100) -> np.ndarray:
    """Newton (least squares) on ``ee(theta) = target`` from ``theta0``; ``jac(theta)`` (2, n).
    Raises ValueError if ``|ee - target| < tol`` [m] is not reached in ``iterations``."""
    theta = np.array(theta0, dtype=float)
    target = np.asarray(target, float)
    for _ in range(iterations):
        err = target - ee(theta)
        if np.linalg.norm(err) < tol:
            return theta
        theta = theta + np.linalg.lstsq(jac(theta), err, rcond=None)[0]
    raise ValueError(f'inverse kinematics: target {target} not reached')


def elbow_guess(n: int, elbow: float = 1) -> np.ndarray:
    """The start of the Newton iteration: ``theta_1 = -elbow``, ``theta_2 = 2.5 elbow`` (the rest 0)."""
    theta = np.zeros(n)
    if n >= 2:
        theta[0] = -elbow * 1.0
        theta[1] = elbow * 2.5
    return theta


def initial_configuration(model: fm.FfsmModel, xy, psi0: float = 0.0, elbow: int = 1,
                          tol: float = 1e-13) -> np.ndarray:
    """Rest configuration (CoM at the origin) with the end effector at ``xy`` [m].

    Inverse kinematics by Newton's method on ``theta`` (psi0 fixed; the base position follows from
    the CoM). ``elbow = +1`` starts from ``theta_2 > 0`` (elbow on the left of the base-to-EE line,
    seen from the base), ``-1`` the mirror solution. Only ``n = 2`` is guaranteed to pick the branch.
    Raises ValueError if the target is unreachable.
    """
    n = model.n

    def ee(theta: np.ndarray) -> np.ndarray:
        return fm.end_effector_position(model, fm.configuration_at_rest(model, theta, psi0))

    def jac(theta: np.ndarray) -> np.ndarray:
        q = fm.configuration_at_rest(model, theta, psi0)
        J = fm.generalized_jacobian(model, q, n, model.links[-1].length)
        # at rest the CoM-relative Jacobian at fixed psi0 equals J_g minus the base rotation part
        B = fm.base_attitude_rate_map(model, theta)
        return J - np.stack([-(fm.end_effector_position(model, q))[1],
                             fm.end_effector_position(model, q)[0]])[:, None] * B[None, :]

    try:
        theta = newton_rest_ik(ee, jac, elbow_guess(n, elbow), xy, tol)
    except ValueError:
        raise ValueError(f'initial_configuration: target {np.asarray(xy, float)} not reached') from None
    return fm.configuration_at_rest(model, theta, psi0)


def initial_theta(model: fm.FfsmModel, xy=(1.0, 0.0), psi0: float = 0.0, elbow: int = 1) -> np.ndarray:
    """Joint angles [rad] of :func:`initial_configuration`."""
    return initial_configuration(model, xy, psi0, elbow)[3:]
