"""Controller parameters: the ``NMPC_PARAMS`` ParamSpec table and the frozen ``NmpcConfig``.

Pure module (no rclpy). The node declares its ROS parameters from ``NMPC_PARAMS``; scenarios and
tests build a config with :func:`config_from_dict`. Every invalid value raises
``ffsm_model.errors.ConfigError`` naming the parameter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_model.errors import ConfigError

__all__ = ['NMPC_PARAMS', 'LIVE_PARAMS', 'NmpcConfig', 'config_from_dict', 'PREDICTOR_TYPES', 'QP_SOLVERS']

PREDICTOR_TYPES = ('auto', 'poly', 'circle', 'conic', 'harmonic', 'lissajous', 'fourier', 'cv', 'ca',
                   'hold')  # predictor.PREDICTOR_KINDS
QP_SOLVERS = ('daqp', 'osqp')

_INF = math.inf

#: What may change on a running controller (``set_parameters``, applied at the next step, see
#: ``NmpcController.reconfigure``): weights, limits, damper and reference-shaping gains, the CF
#: settings and the predictor choice. Everything that sizes the QP or the buffers (h, Np, Nc,
#: strides, max_obstacles, predictor_N/K/history, joint position bounds), the solver and its
#: settings are read at start only.
LIVE_PARAMS = frozenset({
    'Q', 'Q_terminal', 'T', 'tau_max', 'xi', 'd_if', 'd_sr', 'd_uf', 'damper_margin', 'brake_accel',
    'closing_gain', 'stopping_activation', 'stopping_swing', 'damper_braking', 'braking_share', 'stopping_decel_share',
    'held_torque_weight', 'slack_weight_soft', 'slack_weight_hard', 'slack_quadratic', 'ref_shaping',
    'ref_clearance', 'ref_slope', 'brake_weight', 'cf_timeout', 'cf_clear_count', 'predictor',
    'max_prediction_horizon', 'prediction_trust_max', 'trusted_prediction_horizon', 'rejoin',
    'rejoin_accel', 'rejoin_speed', 'rejoin_threshold', 'obstacle_timeout', 'obstacle_margin_rate',
})

_NMPC_PARAMS: tuple[ParamSpec, ...] = (
    # --- horizon and cost (Eq. 10-16)
    ParamSpec('h', 'float', 0.01, 'control period / prediction step [s]', min=1e-4, max=1.0),
    ParamSpec('Np', 'int', 20, 'prediction horizon [steps]', min=1, max=200),
    ParamSpec('Nc', 'int', 5, 'control horizon [steps], inputs held after Nc (<= Np)', min=1, max=200),
    ParamSpec('Q', 'float', 1.0e6, 'weight on the EE position error, Q(i) of Eq. (10) [1/m^2]',
              min=0.0, exclusive_min=True),
    ParamSpec('Q_terminal', 'float', 1.0, 'multiplier of Q at the last horizon step [1]', min=0.0),
    ParamSpec('T', 'float', 1.0e-2, 'weight on the input increments, T(i) of Eq. (10) [s^4/rad^2]',
              min=0.0, exclusive_min=True),
    ParamSpec('relinearize', 'bool', True,
              'linearise the EE output and the constraint data along the predicted trajectory '
              '(true) or freeze them at the current state (false, for comparison)'),
    # --- limits (Eq. 18-20)
    ParamSpec('tau_max', 'float_list', [10.0], 'joint torque limit |tau_i| <= tau_max_i [N m] '
              '(one value for all joints or one per joint)', min=0.0, exclusive_min=True, min_len=1),
    ParamSpec('theta_min', 'float_list', [-_INF], 'lower joint position bound [rad] (-inf: '
              'continuous joint)', allow_inf=True, min_len=1),
    ParamSpec('theta_max', 'float_list', [_INF], 'upper joint position bound [rad] (inf: continuous '
              'joint)', allow_inf=True, min_len=1),
    ParamSpec('theta_dot_max', 'float_list', [_INF], 'joint rate bound |theta_dot_i| [rad/s]',
              min=0.0, exclusive_min=True, allow_inf=True, min_len=1),
    # --- velocity dampers (Eq. 5, 7, 21)
    ParamSpec('xi', 'float', 0.5, 'velocity-damper convergence gain xi of Eq. (5) [m/s]',
              min=0.0, exclusive_min=True),
    ParamSpec('d_if', 'float', 0.3, 'influence distance d_if (minimum activation distance) [m]',
              min=0.0, exclusive_min=True),
    ParamSpec('d_sr', 'float', 0.1, 'security distance: damper rows are hard below it [m]',
              min=0.0, exclusive_min=True),
    ParamSpec('d_uf', 'float', 0.05, 'unsafe distance that the clearance must never cross [m]',
              min=0.0, exclusive_min=True),
    ParamSpec('damper_margin', 'float', 0.01, 'extra clearance the damper keeps above d_uf '
              '(covers the discretisation between steps) [m]', min=0.0),
    ParamSpec('brake_accel', 'float', 2.0, 'relative deceleration the arm can safely achieve along '
              'an obstacle normal, sets the activation distance [m/s^2]', min=0.0, exclusive_min=True),
    ParamSpec('closing_gain', 'float', 1.5, 'the damper gain is at least closing_gain times the '
              'obstacle speed [1]', min=1.0),
    ParamSpec('stopping_activation', 'bool', True, "damper activation distance at least each body's "
              'torque-limited stopping distance (closing speed^2 over the deceleration its torques can '
              'give along the obstacle normal): weak arms start avoiding earlier'),
    ParamSpec('damper_braking', 'bool', True, 'damper gain per row at least the chord of the braking '
              'curve sqrt(2 a (d - d_u)) at its nominal clearance (a = min(brake_accel, the torque-limited '
              'deceleration)): the body may close in as fast as it can still stop, instead of the '
              'exponential approach of the constant gain xi_e / D_e; with qp_solver osqp set it false: ADMM does '
              'not converge on the stiff rows)'),
    ParamSpec('braking_share', 'float', 0.5, 'damper_braking: share of min(brake_accel, the torque-limited '
              'deceleration) the braking curve assumes [1]', min=0.0, exclusive_min=True, max=1.0),
    ParamSpec('braking_rows_hard', 'bool', True, 'damper_braking: every active row whose gain is the '
              'braking curve\'s carries the hard exact-penalty weight slack_weight_hard (it is the '
              "body's stopping condition), not only the rows below d_sr (false: the former split at d_sr)"),
    ParamSpec('stopping_swing', 'bool', True, 'stopping_activation: for a link whose nearest point is '
              'inside the segment and not moving away, the stopping distance from the closing speed it '
              'reaches as it swings onto the obstacle, sqrt(v^2 + (omega (d + r))^2) (omega its absolute '
              'rate, d + r the distance to the obstacle centre), not only from the closing speed v '
              '(false: v alone)'),
    ParamSpec('stopping_decel_share', 'float', 1.0, 'share of that torque-limited deceleration the '
              'stopping distance assumes [1]', min=0.0, exclusive_min=True, max=1.0),
    ParamSpec('max_obstacles', 'int', 1, 'obstacles handled per step (fixed QP size; the nearest '
              'ones are kept)', min=0, max=16),
    ParamSpec('damper_stride', 'int', 1, 'damper rows at every step j < Nc (the free inputs), then at '
              'every damper_stride-th step of the held input and at the last step (1: every step)',
              min=1, max=50),
    ParamSpec('torque_stride', 'int', 5, 'torque rows at every step j < Nc (the free inputs), then '
              'at every torque_stride-th step of the held input and at the last step (near-parallel '
              'rows of the held input slow the QP down) [steps]', min=1, max=200),
    ParamSpec('held_torque_weight', 'float', 1.0e2, 'the torque rows of the held input (steps >= Nc) '
              'are soft: quadratic cost of their violation [1/(N m)^2] (the rows of the free inputs are '
              'hard)', min=0.0, exclusive_min=True),
    ParamSpec('slack_weight_soft', 'float', 1.0e5, 'linear penalty on a damper slack between d_sr '
              'and the activation distance (0: purely quadratic) [s/m]', min=0.0),
    ParamSpec('slack_weight_hard', 'float', 1.0e9, 'linear penalty on a damper slack below d_sr '
              '(exact penalty: the row holds whenever it can) [s/m]', min=0.0, exclusive_min=True),
    ParamSpec('slack_quadratic', 'float', 1.0e4, 'quadratic penalty on every damper slack '
              '(conditioning) [s^2/m^2]', min=0.0, exclusive_min=True),
    ParamSpec('ref_shaping', 'bool', True, 'reference shaping: horizon points of the EE reference '
              'inside an obstacle disc inflated by ref_clearance are moved to its boundary (tracking '
              'then does not fight the dampers; false: the raw reference)'),
    ParamSpec('ref_clearance', 'float', 0.07, 'clearance between the shaped EE reference and an '
              'obstacle disc [m]', min=0.0),
    ParamSpec('ref_slope', 'float', 0.5, 'reference shaping: largest slope of the shaped path against '
              'the raw one (the inflated disc becomes its convex hull with two points along the path, '
              'so the detour starts earlier instead of at a right angle; inf: the plain disc) [1]',
              min=0.0, exclusive_min=True, allow_inf=True),
    ParamSpec('slack_scale', 'float', 1.0e-3, 'qp_solver osqp: the QP carries the damper slacks in '
              'scaled units s / slack_scale (same problem; keeps the large exact-penalty weights from '
              "dominating OSQP's cost scaling) [1]", min=0.0, exclusive_min=True, max=1.0),
    # --- QP solver
    ParamSpec('qp_solver', 'str', 'daqp', 'QP solver: daqp (dense dual active set, exact; PIQP as its '
              'bounded-time backstop) or osqp (ADMM, the former solver)', choices=QP_SOLVERS),
    # --- OSQP (qp_solver: osqp)
    ParamSpec('osqp_max_iter', 'int', 1000, 'OSQP iteration limit per solve', min=1, max=100000),
    ParamSpec('osqp_time_limit', 'float', 0.0, 'OSQP wall-time limit per solve [s] (0: none; '
              'nonzero makes runs depend on the machine load)', min=0.0),
    ParamSpec('osqp_eps_abs', 'float', 1.0e-6, 'OSQP absolute tolerance', min=0.0, exclusive_min=True),
    ParamSpec('osqp_eps_rel', 'float', 1.0e-6, 'OSQP relative tolerance', min=0.0, exclusive_min=True),
    ParamSpec('osqp_rho', 'float', 0.01, 'OSQP initial ADMM step rho', min=0.0, exclusive_min=True),
    ParamSpec('osqp_adaptive_rho_interval', 'int', 25, 'OSQP adapts rho every this many '
              'iterations (0: OSQP chooses from the measured setup time, which makes runs depend on '
              'the machine load)', min=0, max=100000),
    ParamSpec('osqp_polish', 'bool', False, 'OSQP solution polishing'),
    ParamSpec('osqp_check_termination', 'int', 10, 'OSQP checks termination every this many '
              'iterations', min=1, max=1000),
    ParamSpec('brake_weight', 'float', 1.0e3, 'weight on joint rates in the brake (safe stop) mode '
              '[s^2/rad^2]', min=0.0, exclusive_min=True),
    # --- communication failure (Section 4.3)
    ParamSpec('cf_timeout', 'float', 0.05, 'CF when the newest reference is older than this [s]',
              min=0.0, exclusive_min=True),
    ParamSpec('cf_clear_count', 'int', 3, 'fresh reference messages needed to clear a CF '
              '(hysteresis)', min=1, max=1000),
    ParamSpec('predictor', 'str', 'auto', 'reference predictor during CF (auto: model selection)',
              choices=PREDICTOR_TYPES),
    ParamSpec('predictor_K', 'int', 5, 'polynomial degree K of Eq. (23)', min=0, max=12),
    ParamSpec('predictor_N', 'int', 40, 'samples N of the fit window', min=1, max=10000),
    ParamSpec('max_prediction_horizon', 'float', 3.0, 'longest CF that is bridged by the predictor; '
              'beyond it the arm is brought to rest [s]', min=0.0, exclusive_min=True),
    ParamSpec('predictor_history', 'float', 8.0, 'received reference kept for the auto predictor '
              '(its long-window models: circle, conic, Fourier) [s]', min=0.0, exclusive_min=True,
              max=600.0),
    ParamSpec('predictor_holdout', 'float', 1.0, 'auto predictor: newest part of the history held '
              'out to score the candidate models (at most a quarter of the history) [s]', min=0.0,
              exclusive_min=True),
    ParamSpec('prediction_trust_max', 'float', 0.1, "brake when the predictor's trust bound at the "
              'end of the horizon exceeds this (auto predictor; inf: never) [m]', min=0.0,
              exclusive_min=True, allow_inf=True),
    ParamSpec('trusted_prediction_horizon', 'float', 10.0, 'longest CF bridged by a predictor that '
              'reports a trust bound (auto) while the bound stays under prediction_trust_max; the '
              'others stop at max_prediction_horizon [s]', min=0.0, exclusive_min=True),
    ParamSpec('rejoin', 'bool', False, 'after a CF that braked (or left the EE farther than '
              'rejoin_threshold from the reference), re-time the reference along the path from the '
              "point nearest the arm until it catches up with real time (false: chase r(t))"),
    ParamSpec('rejoin_accel', 'float', 1.0, 'rejoin: bound on the acceleration of the re-timing '
              'along the path (|s\'\'| times the path speed) [m/s^2]', min=0.0, exclusive_min=True),
    ParamSpec('rejoin_speed', 'float', 1.5, "rejoin: bound on the re-timed path's rate s' (times "
              'the leader speed) while catching up', min=1.0, exclusive_min=True, max=10.0),
    ParamSpec('rejoin_threshold', 'float', 0.005, 'a CF ends with a rejoin only if the EE is '
              'farther than this from the reference [m]', min=0.0),
    # --- obstacle tracking
    ParamSpec('obstacle_timeout', 'float', 0.05, 'obstacle state older than this is extrapolated '
              'with a growing margin [s]', min=0.0, exclusive_min=True),
    ParamSpec('obstacle_margin_rate', 'float', 0.2, 'growth rate of the radius of an extrapolated '
              'obstacle [m/s]', min=0.0),
)
NMPC_PARAMS: tuple[ParamSpec, ...] = tuple(replace(s, live=s.name in LIVE_PARAMS) for s in _NMPC_PARAMS)
assert LIVE_PARAMS <= {s.name for s in NMPC_PARAMS}, LIVE_PARAMS - {s.name for s in NMPC_PARAMS}


#: the default of every parameter, from its spec (lists as tuples: the config is frozen)
_D = {s.name: tuple(s.default) if isinstance(s.default, list) else s.default for s in NMPC_PARAMS}


@dataclass(frozen=True)
class NmpcConfig:
    """Validated controller parameters (see ``NMPC_PARAMS`` for descriptions and units).

    The field defaults are the specs' defaults (``_D``): one source of truth per parameter."""
    h: float = _D['h']
    Np: int = _D['Np']
    Nc: int = _D['Nc']
    Q: float = _D['Q']
    Q_terminal: float = _D['Q_terminal']
    T: float = _D['T']
    relinearize: bool = _D['relinearize']
    tau_max: tuple[float, ...] = _D['tau_max']
    theta_min: tuple[float, ...] = _D['theta_min']
    theta_max: tuple[float, ...] = _D['theta_max']
    theta_dot_max: tuple[float, ...] = _D['theta_dot_max']
    xi: float = _D['xi']
    d_if: float = _D['d_if']
    d_sr: float = _D['d_sr']
    d_uf: float = _D['d_uf']
    damper_margin: float = _D['damper_margin']
    brake_accel: float = _D['brake_accel']
    closing_gain: float = _D['closing_gain']
    stopping_activation: bool = _D['stopping_activation']
    damper_braking: bool = _D['damper_braking']
    braking_share: float = _D['braking_share']
    braking_rows_hard: bool = _D['braking_rows_hard']
    stopping_swing: bool = _D['stopping_swing']
    stopping_decel_share: float = _D['stopping_decel_share']
    max_obstacles: int = _D['max_obstacles']
    damper_stride: int = _D['damper_stride']
    torque_stride: int = _D['torque_stride']
    held_torque_weight: float = _D['held_torque_weight']
    slack_weight_soft: float = _D['slack_weight_soft']
    slack_weight_hard: float = _D['slack_weight_hard']
    slack_quadratic: float = _D['slack_quadratic']
    ref_shaping: bool = _D['ref_shaping']
    ref_clearance: float = _D['ref_clearance']
    ref_slope: float = _D['ref_slope']
    slack_scale: float = _D['slack_scale']
    qp_solver: str = _D['qp_solver']
    osqp_max_iter: int = _D['osqp_max_iter']
    osqp_adaptive_rho_interval: int = _D['osqp_adaptive_rho_interval']
    osqp_time_limit: float = _D['osqp_time_limit']
    osqp_eps_abs: float = _D['osqp_eps_abs']
    osqp_eps_rel: float = _D['osqp_eps_rel']
    osqp_rho: float = _D['osqp_rho']
    osqp_polish: bool = _D['osqp_polish']
    osqp_check_termination: int = _D['osqp_check_termination']
    brake_weight: float = _D['brake_weight']
    cf_timeout: float = _D['cf_timeout']
    cf_clear_count: int = _D['cf_clear_count']
    predictor: str = _D['predictor']
    predictor_K: int = _D['predictor_K']
    predictor_N: int = _D['predictor_N']
    max_prediction_horizon: float = _D['max_prediction_horizon']
    predictor_history: float = _D['predictor_history']
    predictor_holdout: float = _D['predictor_holdout']
    prediction_trust_max: float = _D['prediction_trust_max']
    trusted_prediction_horizon: float = _D['trusted_prediction_horizon']
    rejoin: bool = _D['rejoin']
    rejoin_accel: float = _D['rejoin_accel']
    rejoin_speed: float = _D['rejoin_speed']
    rejoin_threshold: float = _D['rejoin_threshold']
    obstacle_timeout: float = _D['obstacle_timeout']
    obstacle_margin_rate: float = _D['obstacle_margin_rate']

    def __post_init__(self) -> None:
        raw = {f.name: getattr(self, f.name) for f in fields(self)}
        for k, v in raw.items():
            if isinstance(v, tuple):
                raw[k] = list(v)
        values = validate_params(NMPC_PARAMS, raw)
        for k, v in values.items():
            object.__setattr__(self, k, tuple(v) if isinstance(v, list) else v)
        if self.Nc > self.Np:
            raise ConfigError('Nc', f'must be <= Np ({self.Np})', self.Nc)
        if not self.d_uf < self.d_sr:
            raise ConfigError('d_sr', f'must be > d_uf ({self.d_uf})', self.d_sr)
        if not self.d_sr < self.d_if:
            raise ConfigError('d_if', f'must be > d_sr ({self.d_sr})', self.d_if)
        if self.predictor_K > self.predictor_N - 1:
            raise ConfigError('predictor_K', f'must be <= predictor_N - 1 ({self.predictor_N - 1})',
                              self.predictor_K)
        if self.max_prediction_horizon < self.cf_timeout:
            raise ConfigError('max_prediction_horizon', f'must be >= cf_timeout ({self.cf_timeout})',
                              self.max_prediction_horizon)

    def per_joint(self, name: str, n: int) -> tuple[float, ...]:
        """A list parameter expanded to ``n`` joints (one value broadcasts); ConfigError otherwise."""
        v = getattr(self, name)
        if len(v) == 1:
            return tuple(v) * n
        if len(v) != n:
            raise ConfigError(name, f'needs 1 or {n} values', list(v))
        return tuple(v)

    def joint_limits(self, n: int):
        """``(tau_max, theta_min, theta_max, theta_dot_max)`` as (n,) tuples, checked for order."""
        tmin, tmax = self.per_joint('theta_min', n), self.per_joint('theta_max', n)
        for i, (lo, hi) in enumerate(zip(tmin, tmax)):
            if not lo < hi:
                raise ConfigError(f'theta_max[{i}]', f'must be > theta_min[{i}] ({lo})', hi)
        return (self.per_joint('tau_max', n), tmin, tmax, self.per_joint('theta_dot_max', n))


def config_from_dict(d: Mapping[str, Any] | None = None, prefix: str = '') -> NmpcConfig:
    """Build a config from a plain dict (missing keys take defaults, unknown keys are rejected)."""
    values = validate_params(NMPC_PARAMS, dict(d or {}), prefix)
    try:
        return NmpcConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
    except ConfigError as exc:
        if prefix and not exc.name.startswith(prefix):
            raise ConfigError(prefix + exc.name, str(exc).split(': ', 1)[1]) from None
        raise


if {f.name for f in fields(NmpcConfig)} != set(_D):      # a spec without a field, or the reverse
    raise ImportError('NmpcConfig fields and NMPC_PARAMS differ: '
                      f'{sorted({f.name for f in fields(NmpcConfig)} ^ set(_D))}')
