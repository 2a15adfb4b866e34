"""Plant integrator: fixed-step RK4 of the full base + arm state under joint torques (pure numpy,
with a compiled twin of the constant-torque period in :mod:`ffsm_sim.plant_kernel`).

The state is ``(q, qd)`` of the full system, ``q = [x0, y0, psi0, theta_1..n]``; the base gets no
force or torque, so whatever the initial momentum, it is conserved up to the integrator error (no
zero-momentum assumption is built in: this is the reference the controller is judged in). The
controller must never import this module.

    plant = Plant(model, dt_substep=0.001, substeps=10, q0=configuration_at_rest(model, theta0))
    plant.step(tau)               # one control period (10 ms) with tau held constant (ZOH)
    q, qd = plant.state

Alongside ``(q, qd)`` the integrator carries the work done by the torques,
``W = int tau . theta_dot dt`` [J], with the same RK4 stages (so ``KE - KE0 - W`` measures the
integration error).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ffsm_model.errors import ConfigError
from ffsm_model.model import FfsmModel, forward_dynamics_single
from ffsm_sim import plant_kernel

__all__ = ['Plant', 'SimResult', 'simulate', 'rk4_step', 'TorqueFunction']

TorqueFunction = Callable[[float], Any]
"""``tau(t) -> (n,)`` [N m], a continuous torque for validation runs (t in [s])."""


def _deriv(model: FfsmModel, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """d/dt of the augmented state ``x = [q, qd, W]`` (2 (3+n) + 1,)."""
    dof = model.dof
    qd = x[dof:2 * dof]
    out = np.empty_like(x)
    out[:dof] = qd
    out[dof:2 * dof] = forward_dynamics_single(model, x[:dof], qd, tau)   # the lean one-state path
    out[-1] = float(np.dot(tau, qd[3:]))
    return out


def rk4_step(model: FfsmModel, x: np.ndarray, t: float, h: float,
             tau: np.ndarray | TorqueFunction) -> np.ndarray:
    """One classical RK4 step of the augmented state ``x = [q, qd, W]`` from t to t + h [s].

    ``tau`` is either a constant (n,) torque [N m] or a function ``tau(t)`` evaluated at the RK4
    stage times t, t + h/2, t + h.
    """
    if callable(tau):
        t0, t1, t2 = (np.asarray(tau(s), dtype=float) for s in (t, t + 0.5 * h, t + h))
    else:
        t0 = t1 = t2 = np.asarray(tau, dtype=float)
    k1 = _deriv(model, x, t0)
    k2 = _deriv(model, x + 0.5 * h * k1, t1)
    k3 = _deriv(model, x + 0.5 * h * k2, t1)
    k4 = _deriv(model, x + h * k3, t2)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _rk4_constant(model: FfsmModel, x: np.ndarray, h: float, k: int, tau: np.ndarray) -> np.ndarray:
    """``k`` steps of :func:`rk4_step` with a constant torque, bit for bit the same arithmetic
    (``tests/test_plant.py`` compares them), with less per-step Python: no torque-function check,
    the derivative assembled with one concatenate, and the lean LAPACK call of
    ``forward_dynamics_single`` under one ``errstate`` for the whole period (the plant's 40
    forward-dynamics calls per 10 ms period are most of the simulator's own CPU)."""
    dof = model.dof
    fd = forward_dynamics_single
    half, sixth = 0.5 * h, h / 6.0

    def deriv(x: np.ndarray) -> np.ndarray:
        qd = x[dof:2 * dof]
        return np.concatenate((qd, fd(model, x[:dof], qd, tau, lean_solve=True),
                               (float(np.dot(tau, qd[3:])),)))

    # invalid='ignore': a singular M makes the gufunc flag 'invalid' (np.linalg.solve turns that into
    # LinAlgError, which the fallback in forward_dynamics_single still raises); the one behaviour
    # difference is that an 'invalid value' RuntimeWarning of a diverged (NaN) state is not printed
    with np.errstate(invalid='ignore'):
        for _ in range(k):
            k1 = deriv(x)
            k2 = deriv(x + half * k1)
            k3 = deriv(x + half * k2)
            k4 = deriv(x + h * k3)
            x = x + sixth * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


class Plant:
    """The full base + arm system integrated with fixed-step RK4.

    Parameters
    ----------
    model : FfsmModel
    dt_substep : float [s]
        Integration step (> 0). A control period ``T`` is integrated in ``ceil(T / dt_substep - 1e-9)``
        equal substeps, so with ``T = substeps * dt_substep`` every substep is exactly ``dt_substep``.
    substeps : int
        Substeps per control period (>= 1); ``control_period = dt_substep * substeps``.
    q0, qd0 : (3+n,) initial state [m, rad], [m/s, rad/s]; default the zero-momentum rest
        configuration at theta = 0 (``qd0`` default zeros).
    t0 : float [s] initial time.
    kernel : ``'auto'`` (default: the compiled period of :mod:`ffsm_sim.plant_kernel` when numba
        is installed, else numpy), ``'numba'`` or ``'numpy'`` (the reference :func:`_rk4_constant`,
        bit for bit :func:`rk4_step`). Only the constant-torque step uses it; the two agree to
        rounding, and a period the kernel cannot integrate (singular M, a diverged state) is
        integrated again with numpy, which raises or returns as before.
    """

    KERNELS = ('auto', 'numba', 'numpy')

    def __init__(self, model: FfsmModel, dt_substep: float, substeps: int = 1,
                 q0: Any = None, qd0: Any = None, t0: float = 0.0, kernel: str = 'auto') -> None:
        if not (isinstance(dt_substep, (int, float)) and math.isfinite(dt_substep) and dt_substep > 0):
            raise ConfigError('dt_substep', 'must be a finite number > 0', dt_substep)
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ConfigError('substeps', 'must be an integer >= 1', substeps)
        if kernel not in self.KERNELS:
            raise ConfigError('kernel', f'must be one of {", ".join(self.KERNELS)}', kernel)
        if kernel == 'numba' and not plant_kernel.AVAILABLE:
            raise ConfigError('kernel', 'numba is not installed', kernel)
        if kernel == 'auto':
            kernel = 'numba' if plant_kernel.AVAILABLE else 'numpy'
        self.kernel = kernel
        self._consts = plant_kernel.constants(model) if self.kernel == 'numba' else None
        self.model = model
        self.dt_substep = float(dt_substep)
        self.substeps = int(substeps)
        if q0 is None:
            from ffsm_model.model import configuration_at_rest
            q0 = configuration_at_rest(model, np.zeros(model.n))
        self.set_state(q0, np.zeros(model.dof) if qd0 is None else qd0, t0)

    @property
    def control_period(self) -> float:
        """``dt_substep * substeps`` [s]."""
        return self.dt_substep * self.substeps

    def set_state(self, q: Any, qd: Any, t: float = 0.0) -> None:
        """Reset the state (and the work counter to 0)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        qd = np.asarray(qd, dtype=float).reshape(-1)
        dof = self.model.dof
        if q.shape != (dof,) or qd.shape != (dof,):
            raise ValueError(f'q and qd must have shape ({dof},), got {q.shape} and {qd.shape}')
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise ValueError('q and qd must be finite')
        self._x = np.concatenate([q, qd, [0.0]])
        self.t = float(t)

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of ``(q (3+n,), qd (3+n,))``."""
        dof = self.model.dof
        return self._x[:dof].copy(), self._x[dof:2 * dof].copy()

    @property
    def q(self) -> np.ndarray:
        return self._x[:self.model.dof].copy()

    @property
    def qd(self) -> np.ndarray:
        dof = self.model.dof
        return self._x[dof:2 * dof].copy()

    @property
    def work(self) -> float:
        """Work done by the joint torques since the last ``set_state`` [J]."""
        return float(self._x[-1])

    def step(self, tau: Any, period: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Integrate one control period and return the new ``(q, qd)``.

        Parameters
        ----------
        tau : (n,) torque held constant over the period (zero-order hold) [N m], or a function
            ``tau(t)`` (absolute time [s]) for a continuous torque.
        period : [s], default ``control_period``; split into equal substeps of at most ``dt_substep``.
        """
        T = self.control_period if period is None else float(period)
        if not (math.isfinite(T) and T > 0):
            raise ValueError(f'period must be finite and > 0, got {period!r}')
        if not callable(tau):
            tau = np.asarray(tau, dtype=float).reshape(-1)
            if tau.shape != (self.model.n,) or not np.all(np.isfinite(tau)):
                raise ValueError(f'tau must be {self.model.n} finite values, got {tau!r}')
        k = self.substeps if period is None else max(1, math.ceil(T / self.dt_substep - 1e-9))
        h = T / k
        x, t0 = self._x, self.t
        if callable(tau):
            for i in range(k):
                x = rk4_step(self.model, x, t0 + i * h, h, tau)
        elif self._consts is not None:
            out = np.empty_like(x)
            x = out if plant_kernel.rk4_period(self._consts, x, h, k, tau, out) else _rk4_constant(self.model, x, h, k, tau)
        else:
            x = _rk4_constant(self.model, x, h, k, tau)
        self._x = x
        self.t = t0 + T
        return self.state


@dataclass(frozen=True)
class SimResult:
    """Output of :func:`simulate`.

    Attributes:
        t: (K+1,) sample times [s].
        q, qd: (K+1, 3+n) states at those times.
        tau: (K, n) torque applied over each period (ZOH), or at the period start (continuous) [N m].
        work: (K+1,) work done by the torques since t[0] [J].
    """
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    work: np.ndarray


def simulate(model: FfsmModel, q0: Any, tau: Any, control_period: float, substeps: int = 10,
             steps: int | None = None, qd0: Any = None, t0: float = 0.0, kernel: str = 'auto') -> SimResult:
    """Simulate the plant under a torque sequence (ZOH) or a torque function.

    Parameters
    ----------
    model : FfsmModel
    q0 : (3+n,); qd0 : (3+n,), default zeros.
    tau : (K, n) one torque per control period (zero-order hold) [N m], or ``tau(t) -> (n,)``
        (continuous; ``steps`` required).
    control_period : [s] (> 0); substeps : RK4 steps per period.
    steps : number of periods K (default ``len(tau)``).
    kernel : the plant's (:class:`Plant`).

    Returns
    -------
    SimResult with K+1 samples.
    """
    plant = Plant(model, control_period / substeps, substeps, q0, qd0, t0, kernel)
    if callable(tau):
        if steps is None:
            raise ValueError('steps is required with a torque function')
        seq = None
    else:
        seq = np.asarray(tau, dtype=float).reshape(-1, model.n)
        steps = len(seq) if steps is None else int(steps)
        if steps > len(seq):
            raise ValueError(f'{steps} steps but only {len(seq)} torques')
    K = int(steps)
    dof = model.dof
    ts = np.empty(K + 1)
    qs = np.empty((K + 1, dof))
    qds = np.empty((K + 1, dof))
    taus = np.empty((K, model.n))
    works = np.empty(K + 1)
    ts[0], works[0] = plant.t, 0.0
    qs[0], qds[0] = plant.state
    for k in range(K):
        if seq is None:
            taus[k] = np.asarray(tau(plant.t), dtype=float)
            plant.step(tau)
        else:
            taus[k] = seq[k]
            plant.step(seq[k])
        ts[k + 1] = plant.t
        qs[k + 1], qds[k + 1] = plant.state
        works[k + 1] = plant.work
    return SimResult(ts, qs, qds, taus, works)
