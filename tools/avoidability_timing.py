"""Timing of check_avoidability with the campaign's settings (2.5 s window, dt 0.02, expand, 4 guesses).

Run: .venv/bin/python tools/avoidability_timing.py (prints verdict, deviation, wall and CPU time per case).
"""
import numpy as np, time, math
from ffsm_model import model as fm
from ffsm_eval.closed_loop import on_reference_velocity
from ffsm_model.ik import initial_configuration
from ffsm_eval import avoidability as av
m = fm.default_model()
from ffsm_model.geometry import paper_circle as ref
t0 = 0.0
q0 = initial_configuration(m, ref(t0)); qd0 = on_reference_velocity(m, q0, [0.0, 1.0])
cases = {
 'crossing_ee_0.5mps': lambda t: np.array([[math.cos(1.0) + 0.5*(t-1.0), math.sin(1.0), 0.5, 0, 0.1]]),
 'static_on_path': lambda t: np.array([[math.cos(1.0), math.sin(1.0), 0, 0, 0.1]]),
 'through_base_1mps': lambda t: np.array([[-1.5 + t, 0.0, 1.0, 0, 0.2]]),
 'two_obstacles': lambda t: np.array([[math.cos(1.0) + 0.5*(t-1.0), math.sin(1.0), 0.5, 0, 0.1], [math.cos(1.6), math.sin(1.6) - 0.4*(t-1.6), 0, -0.4, 0.08]]),
}
for name, obs in cases.items():
    c = time.process_time()
    r = av.check_avoidability(m, q0, qd0, t0, 2.5, ref, obs, np.array([10., 10.]), 0.05)
    print(f'{name}: {r.verdict} ({r.reason}) best clearance {r.best_clearance_m:.4f} m, min deviation {r.min_deviation_m:.4f} m, '
          f'guesses {r.guesses_tried}, wall {r.solve_time_s:.1f} s, CPU {time.process_time()-c:.1f} s (NLP build wall {r.detail["build_time_s"]:.1f} s), '
          f'solves {[ (e["guess"], e["status"][:12], e.get("iterations")) for e in r.detail["phase1"]+r.detail["phase2"]]}', flush=True)
