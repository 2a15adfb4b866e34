"""Campaign specs: seeded distributions over scenarios, and the draw of scenario ``i`` (pure).

A spec is a YAML mapping (``campaigns/standard.yaml`` documents every key). A *distribution* is
written as a plain value (fixed), for a pair-valued key (``center``, ``amplitude``) ``[dx, dy]``
with a distribution per element, ``[lo, hi]`` (uniform on the interval), ``{choice: [a, b, ..]}``
(uniform choice) or ``{weights: {a: 2, b: 1}}`` (weighted choice). Scenario ``i`` of a spec is drawn
from ``numpy.random.default_rng([seed, i])`` alone, so the same seed and index give the same
scenario file on every machine and in any order (a resumed or distributed campaign draws
exactly what a serial one does). Every drawn scenario is a plain scenario dict that
:func:`ffsm_graph.scenario.scenario_from_dict` validates and ``./ffsm run`` reproduces.

Aiming: an obstacle is aimed at a point the arm will occupy at an encounter time ``t_e``: the
reference point r(t_e) (``ee``), or a point of a link of the arm placed by inverse kinematics on
r(t_e) (``link``); ``free`` obstacles are placed anywhere in the workspace box. Motions:
``crossing`` (constant velocity through the aim point at t_e, random direction), ``orbit``
(circular orbit through the aim point at t_e, random radius and sense), ``static`` (at rest on
the aim point: an obstacle on the path).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from ffsm_model.errors import ConfigError, closest_key

__all__ = ['CampaignSpec', 'load_spec', 'spec_from_dict', 'draw_scenario', 'sample']

SPEC_KEYS = ('name', 'description', 'seed', 'count', 'duration_s', 'base', 'reference', 'obstacles', 'cf',
             'torque', 'controller', 'plant', 'evaluation')
FAMILIES = ('circle', 'ellipse', 'lissajous', 'figure_eight', 'waypoints')


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    seed: int
    count: int
    data: dict[str, Any]
    source: str = ''

    def section(self, key: str) -> dict[str, Any]:
        return copy.deepcopy(self.data.get(key) or {})


def sample(rng: np.random.Generator, dist: Any, where: str = 'value') -> Any:
    """One draw of a distribution (see the module docstring)."""
    if isinstance(dist, Mapping):
        if 'choice' in dist:
            opts = list(dist['choice'])
            if not opts:
                raise ConfigError(where + '.choice', 'empty list')
            return copy.deepcopy(opts[int(rng.integers(len(opts)))])
        if 'weights' in dist:
            w = dict(dist['weights'])
            keys = list(w)
            p = np.asarray([float(w[k]) for k in keys])
            if not keys or np.any(p < 0) or p.sum() <= 0:
                raise ConfigError(where + '.weights', 'expected non-negative weights, not all zero', w)
            return keys[int(rng.choice(len(keys), p=p / p.sum()))]
        raise ConfigError(where, 'a distribution mapping needs choice or weights', dist)
    if isinstance(dist, (list, tuple)) and len(dist) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in dist):
        lo, hi = float(dist[0]), float(dist[1])
        if hi < lo:
            raise ConfigError(where, 'range [lo, hi] with hi < lo', dist)
        return float(rng.uniform(lo, hi))
    return copy.deepcopy(dist)


def _pair(rng, dist, where) -> list[float]:
    """A 2-vector: ``[x, y]`` numbers (fixed), ``[dist_x, dist_y]`` (a distribution per element) or
    a choice among pairs (``{choice: [[x, y], ..]}``)."""
    if isinstance(dist, (list, tuple)) and len(dist) == 2:
        return [float(sample(rng, dist[0], where + '[0]')), float(sample(rng, dist[1], where + '[1]'))]
    v = sample(rng, dist, where)
    if isinstance(v, (int, float)):
        return [float(v), float(v)]
    return [float(v[0]), float(v[1])]


def spec_from_dict(d: Mapping[str, Any], source: str = '') -> CampaignSpec:
    if not isinstance(d, Mapping):
        raise ConfigError('campaign', 'expected a YAML mapping at the top level', d)
    for k in d:
        if k not in SPEC_KEYS:
            raise ConfigError(str(k), f'unknown campaign key{closest_key(k, SPEC_KEYS)}; known: ' + ', '.join(SPEC_KEYS))
    seed, count = d.get('seed', 0), d.get('count', 10)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError('seed', 'expected a non-negative integer', seed)
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ConfigError('count', 'expected a positive integer', count)
    name = d.get('name') or (Path(source).stem if source else 'campaign')
    spec = CampaignSpec(name=str(name), seed=seed, count=count, data=dict(d), source=source)
    for i in range(min(count, 3)):           # fail at load, not in a worker: draw a few and validate
        from ffsm_graph.scenario import scenario_from_dict
        scenario_from_dict(scenario_dict(draw_scenario(spec, i)), source=f"{source}#{i}")
    return spec


def load_spec(path: str | Path) -> CampaignSpec:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError('campaign', f'cannot read {path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ConfigError('campaign', f'{path} is not valid YAML: {exc}') from None
    return spec_from_dict(data or {}, source=str(path))


# ------------------------------------------------------------------------------------------ draws
def _reference(rng, sec: dict[str, Any]) -> dict[str, Any]:
    fam = sample(rng, sec.get('family', {'choice': ['circle']}), 'reference.family')
    if fam not in FAMILIES:
        raise ConfigError('reference.family', 'unknown family; known: ' + ', '.join(FAMILIES), fam)
    p = sec.get(fam) or {}
    w = f'reference.{fam}'
    centre = _pair(rng, p.get('center', [0.0, 0.0]), w + '.center')
    speed = sample(rng, p.get('speed', 0.8), w + '.speed')          # [m/s] path speed (sets omega)
    phase = sample(rng, p.get('phase', [0.0, 2 * math.pi]), w + '.phase')
    if fam == 'circle':
        r = sample(rng, p.get('radius', 1.0), w + '.radius')
        sense = sample(rng, p.get('sense', {'choice': [1, -1]}), w + '.sense')
        return {'type': 'circle', 'center': centre, 'radius': r, 'omega': sense * speed / r, 'phase': phase}
    if fam == 'ellipse':
        a, b = sample(rng, p.get('a', 1.0), w + '.a'), sample(rng, p.get('b', 0.7), w + '.b')
        return {'type': 'ellipse', 'center': centre, 'a': a, 'b': b, 'omega': speed / math.sqrt((a * a + b * b) / 2),
                'phase': phase}
    if fam == 'lissajous':
        amp = _pair(rng, p.get('amplitude', [0.5, 0.4]), w + '.amplitude')
        ratio = sample(rng, p.get('ratio', {'choice': [[1, 2], [2, 1], [2, 3], [3, 2]]}), w + '.ratio')
        base = speed / math.hypot(amp[0] * ratio[0], amp[1] * ratio[1]) * math.sqrt(2)
        return {'type': 'lissajous', 'center': centre, 'amplitude': amp,
                'omega': [base * ratio[0], base * ratio[1]], 'phase': [phase, sample(rng, [0.0, math.pi], w)]}
    if fam == 'figure_eight':
        amp = _pair(rng, p.get('amplitude', [0.5, 0.4]), w + '.amplitude')
        return {'type': 'figure_eight', 'center': centre, 'amplitude': amp,
                'omega': speed / math.hypot(amp[0], 2 * amp[1]) * math.sqrt(2)}
    # waypoints: a closed polygon around the centre, visited at the path speed
    k = int(sample(rng, p.get('points', {'choice': [4, 5, 6]}), w + '.points'))
    rad = p.get('radius', [0.8, 1.2])
    ang = np.sort(rng.uniform(0, 2 * math.pi, k)) + phase
    pts = [[centre[0] + sample(rng, rad) * math.cos(a), centre[1] + sample(rng, rad) * math.sin(a)] for a in ang]
    pts.append(pts[0])
    seg = [math.dist(pts[i], pts[i + 1]) for i in range(k)]
    times = [0.0]
    for s_ in seg:
        times.append(times[-1] + max(s_ / speed, 0.1))
    interp = sample(rng, p.get('interpolation', 'cubic'), w + '.interpolation')
    return {'type': 'waypoints', 'times': times, 'points': pts, 'interpolation': interp,
            'bc': 'periodic' if interp == 'cubic' else 'natural', 'repeat': True}


def _aim_point(rng, aim: str, ref_xy: np.ndarray, model, elbow: int) -> np.ndarray:
    if aim == 'ee':
        return ref_xy
    from ffsm_model import model as fm
    from ffsm_model.ik import initial_configuration
    try:
        q = initial_configuration(model, ref_xy, elbow=elbow)
    except ValueError:
        return ref_xy
    pts = fm.joint_positions(model, q)                 # (n+1, 2)
    i = int(rng.integers(model.n))
    s = float(rng.uniform(0.3, 0.9))
    return pts[i] + s * (pts[i + 1] - pts[i])


def _obstacle(rng, sec: dict[str, Any], i: int, traj, duration: float, model, elbow: int,
              q0: np.ndarray | None, d_uf: float) -> dict[str, Any]:
    """One obstacle. The motion's free angle (direction of a crossing, centre side of an orbit)
    and, for ``free`` obstacles, the aim point are drawn up to ``START_TRIES`` times until the
    obstacle starts clear of the initial arm by d_uf and its whole path stays clear, by d_uf, of the
    disc the base sweeps when it rotates (plus ``BASE_DRIFT_M``) (conditioning documented in
    docs/campaign.md); a draw that stays in
    conflict is kept and the campaign's screen counts it as unavoidable."""
    w = f'obstacles[{i}]'
    radius = sample(rng, sec.get('radius', [0.05, 0.15]), w + '.radius')
    speed = sample(rng, sec.get('speed', [0.1, 0.5]), w + '.speed')
    motion = sample(rng, sec.get('motion', {'weights': {'crossing': 2, 'orbit': 1, 'static': 1}}), w + '.motion')
    aim = sample(rng, sec.get('aim', {'weights': {'ee': 2, 'link': 1, 'free': 1}}), w + '.aim')
    te = sample(rng, sec.get('encounter_s', [2.0, max(2.0, duration - 2.0)]), w + '.encounter_s')
    R = sample(rng, sec.get('orbit_radius', [0.2, 0.6]), w + '.orbit_radius')
    sense = 1.0 if rng.random() < 0.5 else -1.0
    box = sec.get('free_box', [[-1.8, 1.8], [-1.8, 1.8]])
    tries = 0
    for tries in range(1, START_TRIES + 1):
        if aim == 'free':
            target = np.array([sample(rng, box[0]), sample(rng, box[1])])
        else:
            target = _aim_point(rng, aim, np.asarray(traj.position(te), float), model, elbow)
        ang = float(rng.uniform(0, 2 * math.pi))
        if motion == 'static':
            m = {'type': 'constant_velocity', 'start': target.tolist(), 'velocity': [0.0, 0.0]}
            p0 = target
        elif motion == 'crossing':
            v = speed * np.array([math.cos(ang), math.sin(ang)])
            p0 = target - v * te
            m = {'type': 'constant_velocity', 'start': p0.tolist(), 'velocity': v.tolist()}
        elif motion == 'orbit':
            omega = sense * speed / R
            centre = target - R * np.array([math.cos(ang), math.sin(ang)])
            phase = ang - omega * te
            p0 = centre + R * np.array([math.cos(phase), math.sin(phase)])
            m = {'type': 'circular', 'center': centre.tolist(), 'radius': R, 'omega': omega, 'phase': phase}
        else:
            raise ConfigError(w + '.motion', 'unknown motion; known: crossing, orbit, static', motion)
        if q0 is None or (_start_clearance(model, q0, p0, radius) > d_uf
                          and _base_clearance(model, q0, m, radius, duration) > d_uf):
            break
    return {'id': i, 'radius': radius, 'motion': m,
            '_draw': {'aim': aim, 'motion': motion, 'speed': 0.0 if motion == 'static' else speed,
                      'encounter_s': te, 'start_tries': tries}}


START_TRIES = 24


def _start_clearance(model, q0: np.ndarray, p: np.ndarray, radius: float) -> float:
    from ffsm_model.clearance import body_clearances
    row = np.array([[[p[0], p[1], 0.0, 0.0, radius]]])
    return float(body_clearances(model, q0[None, :], row).min())


#: the base may drift and rotate (zero momentum) while the arm moves: the conditioning keeps an
#: obstacle's path outside the disc swept by the rotating base rectangle, plus this drift margin [m]
BASE_DRIFT_M = 0.05


def _base_clearance(model, q0: np.ndarray, motion: dict[str, Any], radius: float, duration: float) -> float:
    """Smallest distance of the obstacle's disc over [0, duration] to the disc that the base
    rectangle sweeps rotating about its centre at q0, less the drift margin [m]."""
    from obstacle_node.motions import motion_from_dict
    mo = motion_from_dict(motion)
    t = np.linspace(0.0, duration, int(duration / 0.05) + 1)
    p = np.asarray(mo.position(t), float).reshape(-1, 2)
    swept = 0.5 * math.hypot(*model.base_size) + BASE_DRIFT_M
    return float(np.min(np.linalg.norm(p - q0[None, 0:2], axis=1)) - radius - swept)


def _initial_q(model, traj, elbow: int, psi0: float) -> np.ndarray | None:
    from ffsm_model.ik import initial_configuration
    try:
        return initial_configuration(model, np.asarray(traj.position(0.0), float), psi0=psi0, elbow=elbow)
    except ValueError:
        return None


def _cf(rng, sec: dict[str, Any], duration: float) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """(dropouts dict, noise dict, draw info)."""
    n = int(sample(rng, sec.get('windows', 0), 'cf.windows'))
    lengths = [sample(rng, sec.get('length_s', [0.5, 3.0]), 'cf.length_s') for _ in range(n)]
    start_min = float(sec.get('start_after_s', 1.5))
    windows: list[list[float]] = []
    for L in lengths:              # non-overlapping, at least 1.5 s apart, inside the run
        for _ in range(20):
            a = float(rng.uniform(start_min, max(start_min, duration - L - 0.5)))
            if all(a + L + 1.5 < w0 or a > w1 + 1.5 for w0, w1 in windows):
                windows.append([round(a, 2), round(a + L, 2)])
                break
    windows.sort()
    drop: dict[str, Any] = {'windows': windows, 'seed': int(rng.integers(1 << 30))}
    model = sample(rng, sec.get('random', 'none'), 'cf.random')
    if model == 'bernoulli':
        drop['random'] = {'model': 'bernoulli', 'p': sample(rng, sec.get('bernoulli_p', [0.01, 0.1]), 'cf.bernoulli_p')}
    elif model == 'gilbert_elliott':
        ge = sec.get('gilbert_elliott') or {}
        drop['random'] = {'model': 'gilbert_elliott', 'p_gb': sample(rng, ge.get('p_gb', [0.005, 0.02])),
                          'p_bg': sample(rng, ge.get('p_bg', [0.1, 0.3])), 'loss_good': 0.0, 'loss_bad': 1.0}
    elif model != 'none':
        raise ConfigError('cf.random', 'one of none, bernoulli, gilbert_elliott', model)
    std = sample(rng, sec.get('noise_std', 0.0), 'cf.noise_std')
    noise = {'std': float(std), 'seed': int(rng.integers(1 << 30))}
    return drop, noise, {'windows': len(windows), 'max_window_s': max((b - a for a, b in windows), default=0.0),
                         'random': model, 'noise_std': float(std)}


def draw_scenario(spec: CampaignSpec, index: int) -> dict[str, Any]:
    """Scenario ``index`` of the spec as a plain scenario dict (``campaign`` info in ``description``
    and the ``_draw`` block, which :func:`scenario_dict` strips for the YAML)."""
    from ffsm_model import model as fm
    from virtual_leader.params import canonical_section
    from virtual_leader.trajectories import trajectory_from_dict
    rng = np.random.default_rng([spec.seed, index])
    duration = float(spec.data.get('duration_s', 12.0))
    base = spec.section('base')
    d: dict[str, Any] = copy.deepcopy(base)
    d['name'] = f'{spec.name}-{index:04d}'
    elbow = sample(rng, spec.section('reference').get('elbow', 'up'), 'reference.elbow')
    d.setdefault('initial_state', {}).update({'elbow': elbow, 'motion': 'on_reference'})
    traj_d = _reference(rng, spec.section('reference'))
    traj = trajectory_from_dict(traj_d, 'reference')
    model = fm.model_from_dict(d.get('model'))
    leader = d['leader'] = canonical_section(d.get('leader'), 'base.leader')     # the node's key names
    leader['trajectory'] = traj_d
    drop, noise, cf_info = _cf(rng, spec.section('cf'), duration)
    leader['dropouts'] = drop
    if noise['std'] > 0:
        leader['noise_std'], leader['noise_seed'] = noise['std'], noise['seed']
    osec = spec.section('obstacles')
    n_obs = int(sample(rng, osec.get('count', 1), 'obstacles.count'))
    sign = 1 if elbow == 'up' else -1
    q0 = _initial_q(model, traj, sign, float(d['initial_state'].get('psi0', 0.0)))
    d_uf = float(d.get('controller', {}).get('d_uf', 0.05))
    obstacles = [_obstacle(rng, osec, i, traj, duration, model, sign, q0, d_uf) for i in range(n_obs)]
    draws = [o.pop('_draw') for o in obstacles]
    d['obstacles'] = obstacles
    ctrl = d.setdefault('controller', {})
    tsec = spec.section('torque')
    if 'tau_max' in tsec:
        ctrl['tau_max'] = [float(sample(rng, tsec['tau_max'], 'torque.tau_max'))]
    for k, dist in spec.section('controller').items():
        ctrl[k] = sample(rng, dist, f'controller.{k}')
    ctrl['max_obstacles'] = max(int(ctrl.get('max_obstacles', 3)), n_obs)
    psec = spec.section('plant')
    mismatch = {}
    if psec and rng.random() < float(psec.get('probability', 1.0)):
        links = []
        base_links = fm.model_to_dict(model)['links']
        for j, lk in enumerate(base_links):
            scaled = {}
            for key in ('m', 'I', 'a', 'b'):
                dist = (psec.get(f'link{j + 1}') or {}).get(key, psec.get(f'link_{key}'))
                if dist is not None:
                    scaled[key] = float(lk[key]) * float(sample(rng, dist, f'plant.link{j + 1}.{key}'))
            links.append(scaled)
        if any(links):
            d.setdefault('sim', {})['model'] = {'links': links}
            mismatch = {f'link{j + 1}.{k}': v / float(base_links[j][k]) for j, lk in enumerate(links)
                        for k, v in lk.items()}
    d.setdefault('run', {}).update({'mode': 'lockstep', 'duration_s': duration})
    if spec.section('evaluation'):
        d.setdefault('evaluation', {}).update(spec.section('evaluation'))
    d['description'] = (f'campaign {spec.name} (seed {spec.seed}) scenario {index}: {traj_d["type"]}, '
                        f'{n_obs} obstacle(s), {cf_info["windows"]} CF window(s)')
    d['_draw'] = {'family': traj_d['type'], 'obstacles': draws, 'cf': cf_info, 'mismatch': mismatch,
                  'tau_max': float(ctrl.get('tau_max', [10.0])[0]) if ctrl.get('tau_max') else 10.0,
                  'controller': {k: ctrl[k] for k in spec.section('controller')}}
    return d


def scenario_dict(drawn: dict[str, Any]) -> dict[str, Any]:
    """The drawn dict without the campaign's own ``_draw`` block: a plain scenario."""
    return {k: v for k, v in drawn.items() if k != '_draw'}
