"""Kinematics and dynamics of the planar free-floating satellite manipulator (pure numpy).

The system: a rigid base (body 0, a rectangle) floating in the plane with zero gravity, carrying a
serial arm of ``n >= 1`` revolute joints (bodies 1..n). Joint 1 is fixed on the base at ``mount``
(base frame); link i has its CoM at distance ``a_i`` from joint i and the next joint (or, for the
last link, the end effector) at distance ``a_i + b_i``.

Coordinates (docs/ARCHITECTURE.md):

- ``q = [x0, y0, psi0, theta_1 .. theta_n]`` [m, m, rad, rad...] -- base CoM position in ``world``,
  base attitude, joint angles; ``qd`` its time derivative.
- absolute angle of link i: ``phi_i = psi0 + theta_1 + ... + theta_i`` [rad]; with all angles zero
  the arm points along the base x axis.

Every function accepts leading batch dimensions (``q`` of shape ``(..., 3+n)``) and is vectorised
over them (loops run over the n links only). Equation numbers refer to the paper
(``shared/paper/ffsm_nmpc_paper.md``):

- Eq. (1)-(2): full dynamics ``M(q) qdd + c(q, qd) = [0, 0, 0, tau]`` (no force on the base).
- Eq. (3): with zero linear and angular momentum the arm obeys
  ``tau = H(theta) theta_dd + c(theta, theta_d)``, ``H = H_m - H_bm^T H_b^-1 H_bm``.
- The end-effector velocity under zero momentum is ``J_g(q) theta_d`` (generalized Jacobian,
  Umetani and Yoshida), which includes the base's reaction motion.

Derivation used here (a Newton-Euler projection, see docs/model.md): every body's CoM velocity is
``J_v,i(q) qd`` and its angular velocity ``J_w,i qd`` (``J_w`` constant: ones for psi0 and the joints
up to i). Then ``M = sum m_i J_v,i^T J_v,i + I_i J_w,i^T J_w,i`` and, since planar angular velocity
Jacobians are constant and ``w x I w = 0`` in the plane, ``c = sum m_i J_v,i^T (dJ_v,i/dt qd)``, where
``dJ_v,i/dt qd`` is the CoM acceleration at ``qdd = 0``: the sum of centripetal terms
``-phid_j^2 L_j e(phi_j)`` along the chain.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ffsm_model.errors import ConfigError, closest_key

__all__ = [
    'LinkParams', 'FfsmModel', 'default_model', 'model_from_dict', 'model_to_dict',
    'joint_positions', 'end_effector_position', 'link_com_positions', 'base_corners', 'system_com',
    'point_position', 'point_jacobian', 'mass_matrix', 'coriolis_vector', 'forward_dynamics',
    'forward_dynamics_single',
    'generalized_inertia', 'generalized_coriolis', 'reduced_dynamics_terms', 'base_velocity',
    'base_velocity_map', 'base_attitude_rate_map', 'generalized_jacobian', 'momentum',
    'kinetic_energy', 'configuration_at_rest', 'base_position_from_com',
]


# ----------------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinkParams:
    """One rigid link.

    Attributes:
        a: joint i to the link CoM, along the link [m] (> 0 not required, >= 0).
        b: link CoM to the next joint / end effector [m] (>= 0). Link length ``a + b`` > 0.
        m: mass [kg] (> 0).
        I: moment of inertia about the link CoM, z axis [kg m^2] (> 0).
    """
    a: float
    b: float
    m: float
    I: float  # noqa: E741  (the paper's symbol)

    def __post_init__(self) -> None:
        for key in ('a', 'b', 'm', 'I'):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ConfigError(key, 'expected a number', v)
            if not np.isfinite(v):
                raise ConfigError(key, 'must be finite', v)
            object.__setattr__(self, key, float(v))
        if self.a < 0 or self.b < 0:
            raise ConfigError('a' if self.a < 0 else 'b', 'must be >= 0', self.a if self.a < 0 else self.b)
        if self.a + self.b <= 0:
            raise ConfigError('a', 'link length a + b must be > 0', self.a + self.b)
        if self.m <= 0:
            raise ConfigError('m', 'must be > 0', self.m)
        if self.I <= 0:
            raise ConfigError('I', 'must be > 0', self.I)

    @property
    def length(self) -> float:
        """Joint to next joint (or EE) [m]."""
        return self.a + self.b


@dataclass(frozen=True)
class FfsmModel:
    """Immutable parameters of the planar FFSM.

    Attributes:
        m0: base mass [kg].
        I0: base moment of inertia about its CoM [kg m^2].
        base_size: (width along base x, height along base y) of the base rectangle [m].
        mount: position of joint 1 in the base frame (origin at the base CoM) [m].
        links: the n links, joint 1 first.
    """
    m0: float = 40.0
    I0: float = 6.667
    base_size: tuple[float, float] = (1.0, 1.0)
    mount: tuple[float, float] = (0.5, 0.0)
    links: tuple[LinkParams, ...] = field(default_factory=lambda: (
        LinkParams(0.5, 0.5, 4.0, 0.333), LinkParams(0.5, 0.5, 3.0, 0.25)))

    def __post_init__(self) -> None:
        for key in ('m0', 'I0'):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not np.isfinite(v) or v <= 0:
                raise ConfigError(key, 'must be a finite number > 0', v)
            object.__setattr__(self, key, float(v))
        for key in ('base_size', 'mount'):
            v = getattr(self, key)
            try:
                t = tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise ConfigError(key, 'expected two numbers', v) from None
            if len(t) != 2 or not all(np.isfinite(t)):
                raise ConfigError(key, 'expected two finite numbers', v)
            if key == 'base_size' and min(t) <= 0:
                raise ConfigError(key, 'both sides must be > 0', v)
            object.__setattr__(self, key, t)
        links = tuple(self.links)
        if len(links) < 1:
            raise ConfigError('links', 'need at least one link', links)
        for i, lk in enumerate(links):
            if not isinstance(lk, LinkParams):
                raise ConfigError(f'links[{i}]', 'expected LinkParams', lk)
        object.__setattr__(self, 'links', links)

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.links)

    @property
    def dof(self) -> int:
        """Generalized coordinates of the full system, ``3 + n``."""
        return 3 + len(self.links)

    @property
    def total_mass(self) -> float:
        """[kg]"""
        return self.m0 + sum(lk.m for lk in self.links)

    # constant arrays, computed on demand (cheap; n is small)
    @property
    def _a(self) -> np.ndarray:
        return np.array([lk.a for lk in self.links])

    @property
    def _L(self) -> np.ndarray:
        return np.array([lk.length for lk in self.links])

    @property
    def _m(self) -> np.ndarray:
        return np.array([lk.m for lk in self.links])

    @property
    def _I(self) -> np.ndarray:
        return np.array([lk.I for lk in self.links])


def default_model() -> FfsmModel:
    """The paper's system (Table 2 as read in shared/paper/NOTES.md): m0 = 40 kg, I0 = 6.667 kg m^2,
    1 m x 1 m base, joint 1 at 0.5 m on the base x axis; links 0.5 + 0.5 m, 4 kg / 0.333 kg m^2 and
    3 kg / 0.25 kg m^2; end effector at the tip of link 2."""
    return FfsmModel()


_MODEL_KEYS = ('m0', 'I0', 'base_size', 'mount', 'links')
_LINK_KEYS = ('a', 'b', 'm', 'I')


def model_from_dict(d: Mapping[str, Any] | None) -> FfsmModel:
    """Build a model from a plain dict (scenario files); missing keys take the defaults.

    ``{'m0': 40, 'I0': 6.667, 'base_size': [1, 1], 'mount': [0.5, 0],
    'links': [{'a': .5, 'b': .5, 'm': 4, 'I': .333}, ...]}``. Unknown keys and invalid values raise
    ``ConfigError`` named ``model.<key>`` (``model.links[1].m``).
    """
    d = dict(d or {})
    for k in d:
        if k not in _MODEL_KEYS:
            raise ConfigError(f'model.{k}', f'unknown key{closest_key(k, _MODEL_KEYS)}; known: ' + ', '.join(_MODEL_KEYS))
    kw: dict[str, Any] = {}
    if 'links' in d:
        raw = d['links']
        if not isinstance(raw, (list, tuple)) or len(raw) < 1:
            raise ConfigError('model.links', 'expected a non-empty list of {a, b, m, I}', raw)
        links = []
        for i, ld in enumerate(raw):
            if not isinstance(ld, Mapping):
                raise ConfigError(f'model.links[{i}]', 'expected a mapping with a, b, m, I', ld)
            for k in ld:
                if k not in _LINK_KEYS:
                    raise ConfigError(f'model.links[{i}].{k}', f'unknown key{closest_key(k, _LINK_KEYS)}; known: a, b, m, I')
            missing = [k for k in _LINK_KEYS if k not in ld]
            if missing:
                raise ConfigError(f'model.links[{i}].{missing[0]}', 'is required')
            try:
                links.append(LinkParams(**{k: ld[k] for k in _LINK_KEYS}))
            except ConfigError as exc:
                raise ConfigError(f'model.links[{i}].{exc.name}', str(exc).split(': ', 1)[1]) from None
        kw['links'] = tuple(links)
    for k in ('m0', 'I0', 'base_size', 'mount'):
        if k in d:
            kw[k] = d[k]
    try:
        return FfsmModel(**kw)
    except ConfigError as exc:
        if exc.name.startswith('model.'):
            raise
        raise ConfigError(f'model.{exc.name}', str(exc).split(': ', 1)[1]) from None


def model_to_dict(model: FfsmModel) -> dict[str, Any]:
    """Inverse of :func:`model_from_dict` (plain Python types)."""
    return {'m0': model.m0, 'I0': model.I0, 'base_size': list(model.base_size),
            'mount': list(model.mount),
            'links': [{'a': lk.a, 'b': lk.b, 'm': lk.m, 'I': lk.I} for lk in model.links]}


# ----------------------------------------------------------------------------------------------
# Internal helpers
# ----------------------------------------------------------------------------------------------

def _check_q(model: FfsmModel, q: Any, name: str = 'q') -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] != model.dof:
        raise ValueError(f'{name} must have shape (..., {model.dof}), got {q.shape}')
    return q


def _check_theta(model: FfsmModel, theta: Any, name: str = 'theta') -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    if theta.ndim < 1 or theta.shape[-1] != model.n:
        raise ValueError(f'{name} must have shape (..., {model.n}), got {theta.shape}')
    return theta


def _perp(v: np.ndarray) -> np.ndarray:
    """Rotate (..., 2) vectors by +90 deg: (x, y) -> (-y, x)."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def _unit(phi: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(phi), np.sin(phi)], axis=-1)


def _rot_apply(psi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(psi) v for batch psi (...) and v (..., 2) (broadcast)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def _link_angles(model: FfsmModel, q: np.ndarray) -> np.ndarray:
    """phi_i = psi0 + theta_1 + ... + theta_i, (..., n) [rad]."""
    return q[..., 2:3] + np.cumsum(q[..., 3:], axis=-1)


def _chain(model: FfsmModel, q: np.ndarray):
    """Base position (...,2), joint points (..., n+1, 2) (joints 1..n and the tip), link angles."""
    r0 = q[..., 0:2]
    phi = _link_angles(model, q)
    p1 = r0 + _rot_apply(q[..., 2], np.asarray(model.mount))
    steps = model._L[:, None] * _unit(phi)                          # (..., n, 2)
    pts = p1[..., None, :] + np.concatenate(
        [np.zeros_like(steps[..., :1, :]), np.cumsum(steps, axis=-2)], axis=-2)
    return r0, pts, phi


def _zero_base(theta: np.ndarray) -> np.ndarray:
    """q = [0, 0, 0, theta] (H, c, the base-rate map are invariant to the base pose)."""
    return np.concatenate([np.zeros(theta.shape[:-1] + (3,)), theta], axis=-1)


# ----------------------------------------------------------------------------------------------
# Kinematics
# ----------------------------------------------------------------------------------------------

def joint_positions(model: FfsmModel, q: Any) -> np.ndarray:
    """Positions of joints 1..n and of the end effector (tip of link n).

    Parameters
    ----------
    q : (..., 3+n) [m, m, rad, rad...]

    Returns
    -------
    (..., n+1, 2) [m] in ``world``; row n is the end effector.
    """
    q = _check_q(model, q)
    return _chain(model, q)[1]


def end_effector_position(model: FfsmModel, q: Any) -> np.ndarray:
    """End-effector position, (..., 2) [m] in ``world``."""
    return joint_positions(model, q)[..., -1, :]


def link_com_positions(model: FfsmModel, q: Any) -> np.ndarray:
    """CoM of every link, (..., n, 2) [m] in ``world``."""
    q = _check_q(model, q)
    _, pts, phi = _chain(model, q)
    return pts[..., :-1, :] + model._a[:, None] * _unit(phi)


def base_corners(model: FfsmModel, q: Any) -> np.ndarray:
    """Corners of the base rectangle, counter-clockwise from (-w/2, -h/2) in the base frame.

    Returns (..., 4, 2) [m] in ``world``.
    """
    q = _check_q(model, q)
    w, h = model.base_size
    local = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    return q[..., None, 0:2] + _rot_apply(q[..., 2:3], local)


def system_com(model: FfsmModel, q: Any) -> np.ndarray:
    """Centre of mass of base + arm, (..., 2) [m] in ``world``."""
    q = _check_q(model, q)
    com = link_com_positions(model, q)
    return (model.m0 * q[..., 0:2] + np.einsum('i,...ik->...k', model._m, com)) / model.total_mass


def point_position(model: FfsmModel, q: Any, body: int, local: Any) -> np.ndarray:
    """Position of a point fixed on a body.

    Parameters
    ----------
    q : (..., 3+n)
    body : 0 = base, i in 1..n = link i.
    local : base: (..., 2) base-frame coordinates [m]; link i: (...) distance from joint i along the
        link [m] (``a_i`` is the CoM, ``a_i + b_i`` the next joint). Broadcast against the batch.

    Returns
    -------
    (..., 2) [m] in ``world``.
    """
    q = _check_q(model, q)
    _check_body(model, body)
    if body == 0:
        return q[..., 0:2] + _rot_apply(q[..., 2], np.asarray(local, dtype=float))
    _, pts, phi = _chain(model, q)
    s = np.asarray(local, dtype=float)
    return pts[..., body - 1, :] + s[..., None] * _unit(phi[..., body - 1])


def _check_body(model: FfsmModel, body: int) -> None:
    if not (isinstance(body, (int, np.integer)) and 0 <= body <= model.n):
        raise ValueError(f'body must be an integer in 0..{model.n}, got {body!r}')


def point_jacobian(model: FfsmModel, q: Any, body: int, local: Any) -> np.ndarray:
    """Jacobian of a body-fixed point's world position w.r.t. the full ``q``.

    ``v_point = J(q) qd``. Columns: d/dx0 = (1, 0), d/dy0 = (0, 1), d/dpsi0 = perp(r - r0),
    d/dtheta_k = perp(r - p_k) for joints k <= body (p_k joint k), 0 for k > body.

    Parameters
    ----------
    q : (..., 3+n)
    body, local : as in :func:`point_position`.

    Returns
    -------
    (..., 2, 3+n) [m/rad or 1]
    """
    q = _check_q(model, q)
    _check_body(model, body)
    r = point_position(model, q, body, local)
    _, pts, _ = _chain(model, q)
    batch = r.shape[:-1]
    J = np.zeros(batch + (2, model.dof))
    J[..., 0, 0] = 1.0
    J[..., 1, 1] = 1.0
    J[..., :, 2] = _perp(r - np.broadcast_to(q[..., 0:2], r.shape))
    if body >= 1:
        d = r[..., None, :] - np.broadcast_to(pts[..., :body, :], batch + (body, 2))
        J[..., :, 3:3 + body] = np.swapaxes(_perp(d), -1, -2)
    return J


@functools.lru_cache(maxsize=64)
def _tril_mask(n: int) -> np.ndarray:
    """(n, n) mask, 1 where joint k (column) is at or before link i (row)."""
    mask = np.tril(np.ones((n, n)))
    mask.flags.writeable = False
    return mask


def _rigid_terms(model: FfsmModel, q: np.ndarray, qd: np.ndarray | None = None, want_ctx: bool = False):
    """Shared work of the dynamics: link CoM Jacobians stacked ``(..., 2n, 3+n)`` (rows x_1, y_1,
    x_2, ...) and, if ``qd`` is given, the CoM accelerations at ``qdd = 0`` stacked ``(..., 2n)``.

    Positions are taken relative to the base CoM (translation invariance); the columns are
    d/dx0, d/dy0 = identity, d/dpsi0 = perp(c_i - r0), d/dtheta_k = perp(c_i - p_k) for k <= i.
    """
    n = model.n
    psi = q[..., 2]
    phi = psi[..., None] + np.cumsum(q[..., 3:], axis=-1)               # (..., n)
    e = np.stack([np.cos(phi), np.sin(phi)], axis=-1)                   # (..., n, 2)
    cp, sp = np.cos(psi), np.sin(psi)
    mx, my = model.mount
    mw = np.stack([cp * mx - sp * my, sp * mx + cp * my], axis=-1)     # (..., 2) joint 1 - r0
    steps = model._L[:, None] * e                                       # (..., n, 2)
    cs = np.cumsum(steps, axis=-2)
    rel_j = mw[..., None, :] + (cs - steps)                             # joints 1..n - r0
    rel_c = rel_j + model._a[:, None] * e                               # CoMs - r0
    D = (rel_c[..., :, None, :] - rel_j[..., None, :, :]) * _tril_mask(n)[:, :, None]   # (..., n, n, 2)
    batch = q.shape[:-1]
    J = np.zeros(batch + (n, 2, 3 + n))
    J[..., 0, 0] = 1.0
    J[..., 1, 1] = 1.0
    J[..., 0, 2] = -rel_c[..., 1]
    J[..., 1, 2] = rel_c[..., 0]
    J[..., 0, 3:] = -D[..., 1]
    J[..., 1, 3:] = D[..., 0]
    J = J.reshape(batch + (2 * n, 3 + n))
    if want_ctx:
        return J, (mw, steps, e)
    if qd is None:
        return J, None
    return J, _bias_acc(model, (mw, steps, e), qd)


def _bias_acc(model: FfsmModel, ctx, qd: np.ndarray) -> np.ndarray:
    """Link CoM accelerations at qdd = 0 (centripetal terms), stacked (..., 2n) [m/s^2]."""
    mw, steps, e = ctx
    phid = qd[..., 2:3] + np.cumsum(qd[..., 3:], axis=-1)               # (..., n)
    w2 = (phid ** 2)[..., None]
    chain = w2 * steps                                                  # full links
    acc = -(qd[..., 2] ** 2)[..., None, None] * mw[..., None, :] - (np.cumsum(chain, axis=-2) - chain) \
        - w2 * model._a[:, None] * e
    return acc.reshape(acc.shape[:-2] + (2 * model.n,))


def _com_jacobians(model: FfsmModel, q: np.ndarray) -> np.ndarray:
    """CoM Jacobians of the links, (..., n, 2, 3+n)."""
    J, _ = _rigid_terms(model, q)
    return J.reshape(q.shape[:-1] + (model.n, 2, model.dof))


def _angular_jacobians(model: FfsmModel) -> np.ndarray:
    """Angular-velocity Jacobians of the links, (n, 3+n): ones at psi0 and joints 1..i."""
    n = model.n
    Jw = np.zeros((n, model.dof))
    Jw[:, 2] = 1.0
    for i in range(n):
        Jw[i, 3:4 + i] = 1.0
    return Jw


@functools.lru_cache(maxsize=64)
def _constant_inertia(model: FfsmModel) -> np.ndarray:
    """The configuration-independent part of M: base mass/inertia and link rotational inertia."""
    Jw = _angular_jacobians(model)
    C = (Jw.T * model._I) @ Jw
    C[0, 0] += model.m0
    C[1, 1] += model.m0
    C[2, 2] += model.I0
    C.flags.writeable = False
    return C


def _mass_and_bias(model: FfsmModel, q: np.ndarray, qd: np.ndarray | None):
    J, acc = _rigid_terms(model, q, qd)
    mrow = np.repeat(model._m, 2)                                       # (2n,)
    JtW = np.swapaxes(J, -1, -2) * mrow                                 # (..., 3+n, 2n)
    M = JtW @ J + _constant_inertia(model)
    c = None if acc is None else (JtW @ acc[..., None])[..., 0]
    return M, c


# ----------------------------------------------------------------------------------------------
# Dynamics of the full system (Eq. 1-2)
# ----------------------------------------------------------------------------------------------

def mass_matrix(model: FfsmModel, q: Any) -> np.ndarray:
    """Full mass matrix ``M(q)`` of base + arm, ``KE = 1/2 qd^T M qd`` (Eq. 1):
    ``M = sum m_i J_v,i^T J_v,i + I_i J_w,i^T J_w,i`` (+ base mass and inertia).

    Returns (..., 3+n, 3+n), symmetric positive definite [kg, kg m, kg m^2].
    """
    q = _check_q(model, q)
    return _mass_and_bias(model, q, None)[0]


def coriolis_vector(model: FfsmModel, q: Any, qd: Any) -> np.ndarray:
    """Coriolis / centrifugal vector ``c(q, qd)`` of the full system (Eq. 1).

    ``c = sum_i m_i J_v,i^T (dJ_v,i/dt qd)`` (planar: constant angular Jacobians, ``w x I w = 0``).

    Returns (..., 3+n) [N, N, N m, N m...].
    """
    q = _check_q(model, q)
    qd = _check_q(model, qd, 'qd')
    q, qd = np.broadcast_arrays(q, qd)
    return _mass_and_bias(model, q, qd)[1]


def forward_dynamics(model: FfsmModel, q: Any, qd: Any, tau: Any) -> np.ndarray:
    """Accelerations of the full system under joint torques, no momentum assumption.

    Solves ``M(q) qdd = [0, 0, 0, tau] - c(q, qd)``.

    Parameters
    ----------
    q, qd : (..., 3+n)
    tau : (..., n) joint torques [N m] (broadcast against the batch).

    Returns
    -------
    qdd : (..., 3+n)
    """
    q = _check_q(model, q)
    qd = _check_q(model, qd, 'qd')
    tau = np.asarray(tau, dtype=float)
    if q.ndim == 1 and qd.ndim == 1 and tau.shape == (model.n,):
        return forward_dynamics_single(model, q, qd, tau)       # one state: the lean path
    q, qd = np.broadcast_arrays(q, qd)
    M, c = _mass_and_bias(model, q, qd)
    rhs = np.concatenate([np.zeros(tau.shape[:-1] + (3,)), tau], axis=-1) - c
    return np.linalg.solve(M, rhs[..., None])[..., 0]


def _single_constants(model: FfsmModel):
    """Per-model constants of :func:`forward_dynamics_single`, cached on the (frozen) instance:
    plain Python floats for the chain, the constant part of M and the row weights."""
    cached = model.__dict__.get('_fd_single')
    if cached is None:
        cached = (tuple(lk.a for lk in model.links), tuple(lk.length for lk in model.links),
                  tuple(lk.m for lk in model.links), model.mount,
                  np.array(_constant_inertia(model)), np.repeat(model._m, 2))
        object.__setattr__(model, '_fd_single', cached)      # not a field: eq/hash/repr unchanged
    return cached


try:                                    # the gufunc np.linalg.solve calls for a 1-D right-hand side
    from numpy.linalg import _umath_linalg as _ul
    _SOLVE1 = _ul.solve1
except (ImportError, AttributeError):   # pragma: no cover - another numpy layout
    _SOLVE1 = None


def _single_terms(model: FfsmModel, q: np.ndarray, qd: np.ndarray | None):
    """One state's link CoM Jacobians J (2n, 3+n) and, with ``qd``, their accelerations at qdd = 0
    (2n,) (else None), with the constant part of M and the row weights: the scalar form of
    :func:`_rigid_terms` shared by :func:`forward_dynamics_single` and :func:`base_velocity_single`."""
    import math
    a, L, _m, (mx, my), C, mrow = _single_constants(model)
    n = len(a)
    dof = 3 + n
    psi = float(q[2])
    cp, sp = math.cos(psi), math.sin(psi)
    jx, jy = cp * mx - sp * my, sp * mx + cp * my                   # joint 1 - r0 (world)
    psid = float(qd[2]) if qd is not None else 0.0
    w0 = psid * psid
    J = np.zeros((2 * n, dof))
    acc = np.empty(2 * n)
    jxs, jys = [], []                                               # joints 1..i - r0
    phi, phid = psi, psid
    ax, ay = -w0 * jx, -w0 * jy                                     # acceleration of joint i (qdd = 0)
    for i in range(n):
        phi += float(q[3 + i])
        if qd is not None:
            phid += float(qd[3 + i])
        ex, ey = math.cos(phi), math.sin(phi)
        jxs.append(jx)
        jys.append(jy)
        cx, cy = jx + a[i] * ex, jy + a[i] * ey                     # CoM i - r0
        rx, ry = 2 * i, 2 * i + 1
        Jr, Js = J[rx], J[ry]
        Jr[0] = 1.0
        Js[1] = 1.0
        Jr[2] = -cy
        Js[2] = cx
        for k in range(i + 1):
            Jr[3 + k] = jys[k] - cy
            Js[3 + k] = cx - jxs[k]
        w2 = phid * phid
        acc[rx] = ax - w2 * a[i] * ex
        acc[ry] = ay - w2 * a[i] * ey
        ax -= w2 * L[i] * ex
        ay -= w2 * L[i] * ey
        jx += L[i] * ex
        jy += L[i] * ey
    return J, (acc if qd is not None else None), C, mrow


def base_velocity_single(model: FfsmModel, q: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
    """:func:`base_velocity` for one state (q (3+n,), theta_dot (n,), not checked), from the
    scalar Jacobians of :func:`_single_terms`: the same M, summed by one small matmul instead of
    the batched one, so equal to rounding (``tests/test_model.py``), at a fraction of the cost
    (the controller node's per-step base velocity)."""
    J, _, C, mrow = _single_terms(model, q, None)
    JtW = J[:, :3].T * mrow
    Mb = JtW @ J
    Mb += C[:3]
    return -np.linalg.solve(Mb[:, :3], Mb[:, 3:] @ np.asarray(theta_dot, float))


def forward_dynamics_single(model: FfsmModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray,
                            lean_solve: bool = False) -> np.ndarray:
    """:func:`forward_dynamics` for one state, without input checks (the plant's inner loop).

    The same Newton-Euler projection as :func:`mass_matrix` / :func:`coriolis_vector` (module
    docstring), written with scalar math over the n links instead of batched numpy, so one call
    costs a few small numpy operations (build J (2n, 3+n), ``M = J^T W J + C``, solve).

    Parameters
    ----------
    q, qd : (3+n,) float arrays; tau : (n,) [N m]. Not checked.
    lean_solve : call the LAPACK gufunc of ``np.linalg.solve`` directly (the same computation, bit
        for bit, without the wrapper's checks and ``errstate``: ~3 of its ~4 us). For a caller that
        has set ``np.errstate(invalid='ignore')`` around its loop (the plant's RK4); a result that is not finite is computed again with
        ``np.linalg.solve``, so a singular or non-finite M raises LinAlgError as before.

    Returns
    -------
    qdd : (3+n,)
    """
    J, acc, C, mrow = _single_terms(model, q, qd)
    JtW = J.T * mrow
    M = JtW @ J
    M += C
    rhs = -(JtW @ acc)
    rhs[3:] += tau
    if lean_solve and _SOLVE1 is not None:
        r = _SOLVE1(M, rhs, signature='dd->d')
        if r.dtype == np.float64 and np.isfinite(r).all():
            return r
    return np.linalg.solve(M, rhs)


# ----------------------------------------------------------------------------------------------
# Zero momentum: base reaction, reduced dynamics (Eq. 3), generalized Jacobian
# ----------------------------------------------------------------------------------------------

def base_velocity_map(model: FfsmModel, q: Any) -> np.ndarray:
    """``B(q) = -H_b^-1 H_bm``: base velocities ``[x0d, y0d, psi0d] = B theta_d`` under zero
    linear and angular momentum.

    Returns (..., 3, n).
    """
    q = _check_q(model, q)
    M = mass_matrix(model, q)
    return -np.linalg.solve(M[..., :3, :3], M[..., :3, 3:])


def base_velocity(model: FfsmModel, q: Any, theta_dot: Any) -> np.ndarray:
    """Base velocities implied by zero linear and angular momentum.

    Parameters
    ----------
    q : (..., 3+n); theta_dot : (..., n) [rad/s]

    Returns
    -------
    (..., 3) ``[x0d, y0d, psi0d]`` [m/s, m/s, rad/s] in ``world``.
    """
    theta_dot = _check_theta(model, theta_dot, 'theta_dot')
    return np.einsum('...ij,...j->...i', base_velocity_map(model, q), theta_dot)


def base_attitude_rate_map(model: FfsmModel, theta: Any) -> np.ndarray:
    """Row ``a(theta)`` with ``psi0_dot = a(theta) . theta_dot`` under zero momentum.

    Independent of the base pose. Returns (..., n) [1].
    """
    theta = _check_theta(model, theta)
    return base_velocity_map(model, _zero_base(theta))[..., 2, :]


def reduced_dynamics_terms(model: FfsmModel, theta: Any, theta_dot: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(H, c)`` of Eq. (3) in one evaluation (what the controller needs at every horizon point).

    Returns H (..., n, n) [kg m^2], c (..., n) [N m].
    """
    theta = _check_theta(model, theta)
    theta_dot = _check_theta(model, theta_dot, 'theta_dot')
    theta, theta_dot = np.broadcast_arrays(theta, theta_dot)
    q = _zero_base(theta)
    J, ctx = _rigid_terms(model, q, want_ctx=True)
    JtW = np.swapaxes(J, -1, -2) * np.repeat(model._m, 2)
    M = JtW @ J + _constant_inertia(model)
    Hb, Hbm, Hm = M[..., :3, :3], M[..., :3, 3:], M[..., 3:, 3:]
    X = np.linalg.solve(Hb, Hbm)                                       # H_b^-1 H_bm, (..., 3, n)
    H = Hm - np.swapaxes(Hbm, -1, -2) @ X
    H = 0.5 * (H + np.swapaxes(H, -1, -2))
    base_d = -np.einsum('...ij,...j->...i', X, theta_dot)
    qd = np.concatenate([base_d, theta_dot], axis=-1)
    cf = (JtW @ _bias_acc(model, ctx, qd)[..., None])[..., 0]
    cb, cm = cf[..., :3], cf[..., 3:]
    c = cm - np.einsum('...ji,...j->...i', X, cb)
    return H, c


def generalized_inertia(model: FfsmModel, theta: Any) -> np.ndarray:
    """Generalized inertia ``H(theta) = H_m - H_bm^T H_b^-1 H_bm`` of Eq. (3).

    Independent of the base pose. Returns (..., n, n) SPD [kg m^2].
    """
    theta = _check_theta(model, theta)
    return reduced_dynamics_terms(model, theta, np.zeros_like(theta))[0]


def generalized_coriolis(model: FfsmModel, theta: Any, theta_dot: Any) -> np.ndarray:
    """``c(theta, theta_dot) = c_m - H_bm^T H_b^-1 c_b`` of Eq. (3), the full-system Coriolis terms
    evaluated with the base velocities that zero momentum implies.

    Returns (..., n) [N m].
    """
    return reduced_dynamics_terms(model, theta, theta_dot)[1]


def generalized_jacobian(model: FfsmModel, q: Any, body: int, local: Any) -> np.ndarray:
    """Generalized Jacobian (Umetani and Yoshida) of a body-fixed point: ``v = J_g(q) theta_d`` under
    zero momentum, base reaction included: ``J_g = J_arm + J_base B(q)``.

    Parameters
    ----------
    q : (..., 3+n); body, local : as in :func:`point_position` (EE: ``body=n, local=a_n+b_n``).

    Returns
    -------
    (..., 2, n) [m/rad] in ``world``.
    """
    q = _check_q(model, q)
    J = point_jacobian(model, q, body, local)
    B = base_velocity_map(model, q)
    return J[..., :, 3:] + J[..., :, :3] @ B


def momentum(model: FfsmModel, q: Any, qd: Any) -> np.ndarray:
    """Total linear momentum and angular momentum about the ``world`` origin.

    Returns (..., 3) ``[px, py, Lz]`` [kg m/s, kg m/s, kg m^2/s].
    """
    q = _check_q(model, q)
    qd = _check_q(model, qd, 'qd')
    g = np.einsum('...ij,...j->...i', mass_matrix(model, q)[..., :3, :], qd)   # p, L about base CoM
    px, py, L0 = g[..., 0], g[..., 1], g[..., 2]
    Lz = L0 + q[..., 0] * py - q[..., 1] * px
    return np.stack([px, py, Lz], axis=-1)


def kinetic_energy(model: FfsmModel, q: Any, qd: Any) -> np.ndarray:
    """``1/2 qd^T M(q) qd``, (...) [J]."""
    q = _check_q(model, q)
    qd = _check_q(model, qd, 'qd')
    return 0.5 * np.einsum('...i,...ij,...j->...', qd, mass_matrix(model, q), qd)


def base_position_from_com(model: FfsmModel, theta: Any, psi0: Any = 0.0) -> np.ndarray:
    """Base CoM position that puts the system CoM at the ``world`` origin.

    Parameters
    ----------
    theta : (..., n) [rad]; psi0 : (...) [rad], broadcast.

    Returns
    -------
    (..., 2) [m]
    """
    theta = _check_theta(model, theta)
    psi0 = np.asarray(psi0, dtype=float)
    theta = np.broadcast_to(theta, np.broadcast_shapes(theta.shape[:-1], psi0.shape) + (model.n,))
    psi0 = np.broadcast_to(psi0, theta.shape[:-1])
    q = np.concatenate([np.zeros(theta.shape[:-1] + (2,)), psi0[..., None], theta], axis=-1)
    return -system_com(model, q)


def configuration_at_rest(model: FfsmModel, theta: Any, psi0: Any = 0.0) -> np.ndarray:
    """``q = [x0, y0, psi0, theta]`` with the base placed so the system CoM is at the origin.

    Together with ``qd = 0`` this is a state of zero momentum whose CoM stays at the origin.
    Returns (..., 3+n).
    """
    theta = _check_theta(model, theta)
    r0 = base_position_from_com(model, theta, psi0)
    psi0 = np.broadcast_to(np.asarray(psi0, dtype=float), r0.shape[:-1])
    theta = np.broadcast_to(theta, r0.shape[:-1] + (model.n,))
    return np.concatenate([r0, psi0[..., None], theta], axis=-1)
