"""``/nmpc/step_info``: its column labels and the integer codes of its ``status`` / ``fallback`` /
``predictor`` columns (docs/ARCHITECTURE.md). Pure data: the controller writes them
(``ffsm_nmpc_node.mpc``), the evaluation, the campaign metrics and the Foxglove layout read them.
Consumers look fields up by label, never by position.
"""
from __future__ import annotations

__all__ = ['STATUS_CODES', 'FALLBACK_CODES', 'MODE_CODES', 'PREDICTOR_CODES', 'step_info_labels']

STATUS_CODES = {
    'solved': 0,               # solved to tolerance (DAQP: optimal; or its backstop PIQP solved)
    'solved_inaccurate': 1,    # OSQP only: accepted
    'max_iter_reached': 2,     # accepted if the iterate is primal feasible to 1e-3, else fallback
    'time_limit_reached': 3,   # same rule
    'primal_infeasible': 4,    # fallback (cannot happen by design: every damper row is slacked)
    'dual_infeasible': 5,      # fallback
    'non_finite': 6,           # non-finite data or solution: fallback
    'other_failure': 7,        # any other solver status: fallback
}
FALLBACK_CODES = {'none': 0, 'shifted_plan': 1, 'zero_accel': 2, 'brake': 3, 'qp_iterate': 4}
MODE_CODES = {'track': 0, 'brake': 1}
PREDICTOR_CODES = {'none': 0, 'hold': 1, 'poly': 2, 'circle': 3, 'circle_line_fallback': 4,
                   'cv': 5, 'ca': 6, 'conic': 7, 'fourier': 8, 'preview': 9, 'harmonic': 10,
                   'lissajous': 11}
"""``predictor`` column: 0 = leader reference in use (no CF); ``preview`` = the last received
preview, used first during a CF (``ReferenceTracker``)."""


def step_info_labels(n: int) -> list[str]:
    """Column labels of ``/nmpc/step_info`` for ``n`` joints (docs/ARCHITECTURE.md)."""
    return (['t_s', 'solve_ms', 'step_ms', 'iterations', 'osqp_status', 'status', 'fallback',
             'lambda_cf', 'predictor', 'cond_number', 'active_dampers', 'min_pred_clearance_m',
             'clamped'] + [f'tau_{i + 1}' for i in range(n)] + [f'u_{i + 1}' for i in range(n)])
