"""Offline evaluation of a recorded run: tracking error (Eq. 26), CF events, clearance, solver figures.

Pure (no rclpy): reads the bag with ``rosbags`` (deserializer of the ROS 2 Jazzy typestore) and
uses the ``ffsm_model`` kinematics for the arm geometry.

    metrics = evaluate(bag_dir)                    # dict with the stable keys below (JSON-ready)
    analysis = analyse(load_run(bag_dir))          # metrics + the time series the plots need

Time base: every series is keyed by the message's own stamp (``header.stamp``, or ``t_s`` of the
labelled Float64MultiArray rows), i.e. simulation time; the bag's receive timestamps are not used.
Messages re-published with the same stamp (lockstep resends) are counted once.

Stable metric keys (``METRIC_KEYS``; a key is ``None`` when the bag lacks the topic it needs):

=============================  =======================================================================
``rms_error_m``                RMS of e(t) of Eq. (26) over the run [m]
``max_error_m``                max e(t) [m]
``settled_rms_error_m``        RMS of e(t) for t >= t_start + ``settle_s`` [m]
``second_lap_rms_error_m``     RMS of e(t) on [t_start + P, t_start + 2P), P = ``period_s`` [m]; None
                               if the run is shorter than two periods
``cf_events``                  one dict per communication failure the controller detected (its
                               ``lambda_cf`` = 1 after ``cf_timeout``; a bag without step_info: an
                               outage longer than ``cf_timeout``): ``start_s`` (first missing
                               message), ``end_s`` (the message after which the CF cleared: the
                               link's return), ``duration_s max_error_m rms_error_m`` (over
                               [start, end]), ``detected_s detection_delay_s``, ``recovery_s``
                               (from end_s until e(t) < ``recovered_m`` from then on to the next
                               event or the end of the run; None: never), ``recovered``,
                               ``max_error_after_m`` (from end_s to the next event / the end)
``dropped_messages``           every lost leader message, CF or not: ``count fraction gaps``
                               (runs of lost messages) ``longest_gap_s`` (longest time between
                               two received messages [s])
``min_clearance_m``            min over obstacles and time of the surface distance between any
                               link segment or the base rectangle and the obstacle circle [m]
``min_clearance_time_s``       when it happened [s]
``obstacles``                  per obstacle: ``id min_clearance_m time_s body`` (body: base, link1..)
``avoidance_events``           obstacle-avoidance instants (the paper's T1, T2): per interval with
                               active dampers (or clearance < d_if): ``start_s end_s time_s
                               obstacle_id min_clearance_m`` (time_s = closest approach)
``collisions``                 number of contacts (clearance crossing <= 0), all obstacles
``torque_saturation_fraction`` fraction of states with some |tau_i| >= tau_max_i (applied torque)
``solve_ms``                   ``median p99 max mean count`` of the controller's solve time [ms]
``missed_periods``             states (except the last) never answered by a torque command
``fallbacks``                  control steps that used a fallback; ``fallback_codes`` by code
``predictor``                  ``steps fraction codes cond_number_median cond_number_max``
``skipped_messages``           messages evaluation did not use, per topic and reason: malformed ones
                               (``undecodable``, ``bad_labels``, ``bad_fields``, ``bad_size``,
                               ``missing_joint``, ``wrong_length``, ``non_finite``) and those of a
                               publisher not entitled to the topic (``foreign_publisher``, from the
                               recorder's sidecar, ``ffsm_recorder.recorder``); ``{}`` when none
=============================  =======================================================================

Robustness (issue 15): a message that cannot be read is skipped and counted, never fatal; messages
the recorder marked as sent by a publisher not entitled to the topic (``recorder_counts.json``,
``not_entitled``) are kept in the bag but not used here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ffsm_interfaces import step_info
from ffsm_interfaces import topics as T

__all__ = ['METRIC_KEYS', 'DEFAULT_SETTLE_S', 'DEFAULT_PERIOD_S', 'RunData', 'Analysis', 'load_run',
           'analyse', 'evaluate', 'labelled_rows', 'pointcloud_fields']

DEFAULT_SETTLE_S = 2.0
DEFAULT_CF_TIMEOUT_S = 0.05          # NmpcConfig.cf_timeout
DEFAULT_RECOVERED_M = 0.010          # recovery threshold of a CF event [m]
DEFAULT_PERIOD_S = 2.0 * math.pi     # the paper's reference x_r = cos t, y_r = sin t

METRIC_KEYS = (
    'rms_error_m', 'max_error_m', 'settled_rms_error_m', 'second_lap_rms_error_m', 'cf_events',
    'dropped_messages',
    'min_clearance_m', 'min_clearance_time_s', 'obstacles', 'avoidance_events', 'collisions',
    'torque_saturation_fraction', 'solve_ms', 'step_ms', 'missed_periods', 'control_steps', 'fallbacks',
    'fallback_codes', 'status_codes', 'predictor',
    't_start_s', 't_end_s', 'duration_s', 'samples', 'settle_s', 'period_s', 'tau_max', 'd_uf', 'd_if',
    'clearance_below_d_uf', 'ee_source', 'skipped_messages', 'parameter_changes',
)

_NS = 1_000_000_000


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def labelled_rows(msg: Any) -> tuple[list[str], np.ndarray] | None:
    """Labels and rows of a labelled ``std_msgs/Float64MultiArray``: ``layout.dim[0].label`` holds the
    comma-separated field names; ``data`` holds one or more rows of that many values.
    Returns None if the message has no labels or a length that is not a multiple of their count."""
    if not msg.layout.dim:
        return None
    labels = [s.strip() for s in str(msg.layout.dim[0].label).split(',') if s.strip()]
    data = np.asarray(msg.data, dtype=float)
    if not labels or data.size == 0 or data.size % len(labels):
        return None
    return labels, data.reshape(-1, len(labels))


def pointcloud_fields(msg: Any, names: Sequence[str]) -> dict[str, np.ndarray] | None:
    """Named FLOAT64 fields of a ``sensor_msgs/PointCloud2`` as arrays (one value per point).
    None when the cloud does not hold them (a field missing or not FLOAT64, a field beyond
    ``point_step``, big endian, ``data`` shorter than ``width * height * point_step``)."""
    return _cloud_fields(msg, names)[0]


def _cloud_fields(msg: Any, names: Sequence[str]) -> tuple[dict[str, np.ndarray] | None, str | None]:
    """:func:`pointcloud_fields` and, when None, the reason (``bad_fields`` or ``bad_size``)."""
    offsets = {f.name: int(f.offset) for f in msg.fields if int(f.datatype) == 8}
    step = int(msg.point_step)
    if any(n not in offsets for n in names) or step <= 0 or bool(msg.is_bigendian):
        return None, 'bad_fields'
    if any(offsets[n] < 0 or offsets[n] + 8 > step for n in names):
        return None, 'bad_fields'
    count = int(msg.width) * int(msg.height)
    buf = bytes(msg.data)
    if count < 0 or len(buf) < count * step:
        return None, 'bad_size'
    dtype = np.dtype({'names': list(names), 'formats': ['<f8'] * len(names),
                      'offsets': [offsets[n] for n in names], 'itemsize': int(msg.point_step)})
    arr = np.frombuffer(buf, dtype=dtype, count=count)
    return {n: np.array(arr[n]) for n in names}, None


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


@dataclass
class RunData:
    """Time series of a run, keyed by message stamp [s] (sorted, one sample per stamp).

    Attributes (arrays are empty when the topic is missing):
        gt_t (G,) [s], gt (dict label -> (G,)): the leader's ground truth rows.
        ee_t (E,) [s], ee_xy (E, 2) [m]: end-effector position in world.
        state_t (S,) [s], q (S, 3+n) [m, m, rad, rad...], effort (S, n) [N m] (applied torque).
        obstacles: id -> dict(t (K,), x, y, vx, vy, radius (K,)).
        step (dict label -> (P,)): the controller's step_info rows (``t_s`` included).
        cmd_t (C,) [s]: stamps of the torque commands.
        parameter_changes: run-time parameter changes from ``/parameter_events`` (declarations at
            start are not changes), each ``{'t_s', 'node', 'name', 'value'}``, in time order.
    """
    model: Any
    gt_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gt: dict[str, np.ndarray] = field(default_factory=dict)
    ee_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ee_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    ee_source: str = 'none'
    state_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    effort: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    obstacles: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    step: dict[str, np.ndarray] = field(default_factory=dict)
    cmd_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    malformed: dict[str, dict[str, int]] = field(default_factory=dict)   # topic -> reason -> count
    parameter_changes: list[dict[str, Any]] = field(default_factory=list)


def _not_entitled(bag_dir: Path) -> dict[str, set[int]]:
    """topic -> bag timestamps [ns] of the messages the recorder saw from a publisher not entitled to
    the topic (``recorder_counts.json``, key ``not_entitled``; empty when the sidecar lacks it)."""
    import json
    try:
        side = json.loads((bag_dir / 'recorder_counts.json').read_text())
        return {str(t): {int(x) for x in v} for t, v in (side.get('not_entitled') or {}).items()}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


_PARAM_VALUE_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                       5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                       8: 'double_array_value', 9: 'string_array_value'}


def parameter_value(value: Any) -> Any:
    """Python value of an ``rcl_interfaces/msg/ParameterValue`` (None for NOT_SET / unknown)."""
    name = _PARAM_VALUE_FIELDS.get(int(value.type))
    if name is None:
        return None
    v = getattr(value, name)
    return v if isinstance(v, (bool, int, float, str)) else [x.item() if hasattr(x, 'item') else x for x in v]


def _take(topic, msg, names, n, gt_rows, gt_labels, step_rows, step_labels, ee, joints, base, obst, cmd,
          finite, params=None) -> str | None:
    """Store one decoded message of ``topic``; returns the reason when it is skipped."""
    if topic == T.TOPIC_PARAMETER_EVENTS:
        for p in msg.changed_parameters:
            params.append({'t_s': _stamp_ns(msg.stamp) / _NS, 'node': str(msg.node), 'name': str(p.name),
                           'value': parameter_value(p.value)})
    elif topic in (T.TOPIC_LEADER_TRUTH, T.TOPIC_STEP_INFO):
        parsed = labelled_rows(msg)
        if parsed is None or 't_s' not in parsed[0]:
            return 'bad_labels'
        labels, rows = parsed
        if not np.all(np.isfinite(rows[:, labels.index('t_s')])):
            return 'non_finite'
        target, order = (gt_rows, gt_labels) if topic == T.TOPIC_LEADER_TRUTH else (step_rows, step_labels)
        for lab in labels:
            if lab not in order:
                order.append(lab)
        for row in rows:
            target[int(round(row[labels.index('t_s')] * _NS))] = dict(zip(labels, row.tolist()))
    elif topic == T.TOPIC_EE_POSE:
        p = msg.pose.position
        if not finite(p.x, p.y):
            return 'non_finite'
        ee[_stamp_ns(msg.header.stamp)] = (float(p.x), float(p.y))
    elif topic == T.TOPIC_JOINT_STATES:
        idx = {nm: i for i, nm in enumerate(msg.name)}
        if any(nm not in idx for nm in names):
            return 'missing_joint'
        if len(msg.position) != len(msg.name):
            return 'wrong_length'
        perm = [idx[nm] for nm in names]
        pos = np.asarray(msg.position, dtype=float)[perm]
        if not np.all(np.isfinite(pos)):
            return 'non_finite'
        eff = (np.asarray(msg.effort, dtype=float)[perm] if len(msg.effort) == len(msg.name)
               else np.full(n, np.nan))
        joints[_stamp_ns(msg.header.stamp)] = (pos, eff)
    elif topic == T.TOPIC_BASE_ODOM:
        p = msg.pose.pose.position
        yaw = _yaw(msg.pose.pose.orientation)
        if not finite(p.x, p.y, yaw):
            return 'non_finite'
        base[_stamp_ns(msg.header.stamp)] = (float(p.x), float(p.y), yaw)
    elif topic == T.TOPIC_OBSTACLES:
        f, reason = _cloud_fields(msg, ('x', 'y', 'vx', 'vy', 'radius', 'id'))
        if f is None:
            return reason
        if not all(np.all(np.isfinite(v)) for v in f.values()):
            return 'non_finite'
        t = _stamp_ns(msg.header.stamp)
        for i in range(len(f['x'])):
            obst.setdefault(int(round(f['id'][i])), {})[t] = (
                f['x'][i], f['y'][i], f['vx'][i], f['vy'][i], f['radius'][i])
    elif topic == T.TOPIC_TORQUE_CMD:
        cmd.add(_stamp_ns(msg.header.stamp))
    return None


def _rows_to_columns(rows: dict[int, dict[str, float]], key_order: list[str]) -> dict[str, np.ndarray]:
    stamps = sorted(rows)
    return {k: np.array([rows[s].get(k, np.nan) for s in stamps]) for k in key_order}


def load_run(bag_dir: Path | str, model: Any = None) -> RunData:
    """Read the topics evaluation needs from a bag directory (rosbags).

    Parameters
    ----------
    bag_dir : the bag directory.
    model : ``ffsm_model.model.FfsmModel``; default ``default_model()``.
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from ffsm_model.model import default_model, end_effector_position
    model = default_model() if model is None else model
    n = model.n
    names = T.joint_names(n)
    store = get_typestore(Stores.ROS2_JAZZY)
    wanted = {T.TOPIC_LEADER_TRUTH, T.TOPIC_EE_POSE, T.TOPIC_JOINT_STATES, T.TOPIC_BASE_ODOM,
              T.TOPIC_OBSTACLES, T.TOPIC_STEP_INFO, T.TOPIC_TORQUE_CMD, T.TOPIC_PARAMETER_EVENTS}
    params: list[dict[str, Any]] = []
    gt_rows: dict[int, dict[str, float]] = {}
    step_rows: dict[int, dict[str, float]] = {}
    gt_labels: list[str] = []
    step_labels: list[str] = []
    ee: dict[int, tuple[float, float]] = {}
    joints: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    base: dict[int, tuple[float, float, float]] = {}
    obst: dict[int, dict[int, tuple[float, ...]]] = {}
    cmd: set[int] = set()
    malformed: dict[str, dict[str, int]] = {}

    def bad(topic: str, reason: str) -> None:
        per = malformed.setdefault(topic, {})
        per[reason] = per.get(reason, 0) + 1

    not_entitled = _not_entitled(Path(bag_dir))

    fallback_decoders: dict[str, Any] = {}

    def decode(conn: Any, raw: bytes) -> Any:
        try:
            return store.deserialize_cdr(raw, conn.msgtype)
        except Exception:  # noqa: BLE001
            # rosbags' deserializer rejects some valid CDR from rclpy/Fast-CDR (e.g. a JointState with
            # empty position/velocity: "size mismatch"); mcap-ros2-support's decoder reads it
            if conn.msgtype not in fallback_decoders:
                from mcap.records import Schema
                from mcap_ros2.decoder import DecoderFactory
                fallback_decoders[conn.msgtype] = DecoderFactory().decoder_for('cdr', Schema(
                    id=1, name=conn.msgtype, encoding='ros2msg', data=conn.msgdef.data.encode()))
            return fallback_decoders[conn.msgtype](raw)

    def finite(*values: float) -> bool:
        return all(math.isfinite(v) for v in values)

    with Reader(Path(bag_dir)) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, log_ns, raw in reader.messages(connections=conns):
            topic = conn.topic
            if log_ns in not_entitled.get(topic, ()):
                bad(topic, 'foreign_publisher')
                continue
            try:
                msg = decode(conn, raw)
            except Exception:  # noqa: BLE001 - a corrupt message is counted, not fatal
                bad(topic, 'undecodable')
                continue
            try:
                reason = _take(topic, msg, names, n, gt_rows, gt_labels, step_rows, step_labels, ee, joints, base,
                               obst, cmd, finite, params)
            except Exception:  # noqa: BLE001 - whatever else a hostile message holds: skipped, counted
                reason = 'undecodable'
            if reason is not None:
                bad(topic, reason)

    run = RunData(model=model, malformed=malformed,
                  parameter_changes=sorted(params, key=lambda p: p['t_s']))
    if gt_rows:
        cols = _rows_to_columns(gt_rows, gt_labels)
        run.gt_t, run.gt = cols['t_s'], cols
    if step_rows:
        run.step = _rows_to_columns(step_rows, step_labels)
    stamps = sorted(set(joints) & set(base))
    if stamps:
        run.state_t = np.array(stamps, dtype=float) / _NS
        run.q = np.array([[*base[s], *joints[s][0]] for s in stamps])
        run.effort = np.array([joints[s][1] for s in stamps])
    if ee:
        s = sorted(ee)
        run.ee_t = np.array(s, dtype=float) / _NS
        run.ee_xy = np.array([ee[k] for k in s])
        run.ee_source = T.TOPIC_EE_POSE
    elif stamps:
        run.ee_t = run.state_t.copy()
        run.ee_xy = end_effector_position(model, run.q)
        run.ee_source = 'model (joint states + base odom)'
    for oid, series in obst.items():
        s = sorted(series)
        arr = np.array([series[k] for k in s])
        run.obstacles[oid] = {'t': np.array(s, dtype=float) / _NS, 'x': arr[:, 0], 'y': arr[:, 1],
                              'vx': arr[:, 2], 'vy': arr[:, 3], 'radius': arr[:, 4]}
    run.cmd_t = np.array(sorted(cmd), dtype=float) / _NS
    return run


@dataclass
class Analysis:
    """Metrics (JSON-ready dict) and the series the plots use."""
    metrics: dict[str, Any]
    run: RunData
    t: np.ndarray                    # (E,) times of e(t) [s]
    error: np.ndarray                # (E,) e(t) [m]
    ref_xy: np.ndarray               # (E, 2) reference at those times [m]
    ee_xy: np.ndarray                # (E, 2) end effector [m]
    clearance: dict[int, np.ndarray]  # obstacle id -> (S,) clearance at run.state_t [m]
    cf_windows: list[tuple[float, float]]
    avoidance_times: list[float]
    tau_max: np.ndarray | None
    d_uf: float | None
    d_if: float | None


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else None


def _windows(t: np.ndarray, mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i, j) of the runs of True in ``mask``."""
    out = []
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(int))
    for i, j in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        out.append((int(i), int(j)))
    return out


def _stats(x: np.ndarray) -> dict[str, Any] | None:
    x = x[np.isfinite(x)]
    if not x.size:
        return None
    return {'median': float(np.median(x)), 'p99': float(np.percentile(x, 99)), 'max': float(np.max(x)),
            'mean': float(np.mean(x)), 'count': int(x.size)}


def _code_names() -> tuple[dict[int, str], dict[int, str], dict[int, str]]:
    """int -> name for the status, fallback and predictor codes, from ffsm_interfaces.step_info."""
    def invert(d: Any) -> dict[int, str]:
        if not isinstance(d, Mapping):
            return {}
        out = {}
        for k, v in d.items():
            if isinstance(k, int) and isinstance(v, str):
                out[k] = v
            elif isinstance(v, int) and isinstance(k, str):
                out[v] = k
        return out
    return (invert(step_info.STATUS_CODES), invert(step_info.FALLBACK_CODES),
            invert(step_info.PREDICTOR_CODES))


def _counts(values: np.ndarray, names: dict[int, str]) -> dict[str, int]:
    v = values[np.isfinite(values)].astype(int)
    out: dict[str, int] = {}
    for code in np.unique(v):
        out[names.get(int(code), str(int(code)))] = int(np.sum(v == code))
    return out


def _clearances(run: RunData) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Clearance (S,) per obstacle at the state times and the index of the nearest body
    (0 = base, i = link i)."""
    from ffsm_model.clearance import body_clearances
    out: dict[int, np.ndarray] = {}
    which: dict[int, np.ndarray] = {}
    if not run.state_t.size:
        return out, which
    t = run.state_t
    for oid, ob in run.obstacles.items():
        inside = (t >= ob['t'][0] - 1e-9) & (t <= ob['t'][-1] + 1e-9)
        c = np.stack([np.interp(t, ob['t'], ob['x']), np.interp(t, ob['t'], ob['y'])], axis=-1)
        r = np.interp(t, ob['t'], ob['radius'])
        rows = np.concatenate([c, np.zeros_like(c), r[:, None]], axis=-1)[:, None, :]   # (S, 1, 5)
        d = body_clearances(run.model, run.q, rows)[:, 0, :]                              # (S, 1+n)
        best = np.argmin(d, axis=-1)
        cl = np.min(d, axis=-1)
        cl[~inside] = np.nan
        out[oid] = cl
        which[oid] = best
    return out, which


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    return x


def analyse(run: RunData, *, settle_s: float = DEFAULT_SETTLE_S, period_s: float | None = DEFAULT_PERIOD_S,
            tau_max: float | Sequence[float] | None = None, d_uf: float | None = None,
            d_if: float | None = None, cf_timeout: float = DEFAULT_CF_TIMEOUT_S,
            recovered_m: float = DEFAULT_RECOVERED_M) -> Analysis:
    """Compute the metrics of a loaded run (see the module docstring for the keys).

    Parameters
    ----------
    settle_s : settling time excluded from ``settled_rms_error_m`` [s].
    period_s : period of the reference for ``second_lap_rms_error_m`` [s]; None = not periodic.
    tau_max : torque limit(s) [N m], scalar or (n,), for ``torque_saturation_fraction``; None = unknown
        (then the controller's ``clamped`` flag is used if recorded).
    d_uf, d_if : unsafe and influence distances of the velocity dampers [m] (Eq. 5), for the
        clearance plot and ``clearance_below_d_uf``; None = unknown.
    cf_timeout : the controller's CF timeout [s]; used only when the bag has no ``lambda_cf``
        (then an outage longer than this counts as a CF event).
    recovered_m : error under which a CF event counts as recovered [m].
    """
    m: dict[str, Any] = dict.fromkeys(METRIC_KEYS)
    m.update(settle_s=settle_s, period_s=period_s, d_uf=d_uf, d_if=d_if, ee_source=run.ee_source,
             skipped_messages={t: dict(r) for t, r in sorted(run.malformed.items())},
             cf_events=[], obstacles=[], avoidance_events=[], fallback_codes={}, status_codes={},
             parameter_changes=list(run.parameter_changes))
    status_names, fallback_names, predictor_names = _code_names()

    # --- tracking error, Eq. (26): e = |r(t) - p_ee(t)|, r from the ground truth at the EE stamps
    t = np.zeros(0)
    err = np.zeros(0)
    ref = np.zeros((0, 2))
    ee = np.zeros((0, 2))
    if run.gt_t.size and run.ee_t.size and 'x_m' in run.gt and 'y_m' in run.gt:
        ok = (run.ee_t >= run.gt_t[0] - 1e-9) & (run.ee_t <= run.gt_t[-1] + 1e-9)
        t = run.ee_t[ok]
        ee = run.ee_xy[ok]
        ref = np.stack([np.interp(t, run.gt_t, run.gt['x_m']), np.interp(t, run.gt_t, run.gt['y_m'])], axis=-1)
        err = np.linalg.norm(ref - ee, axis=-1)
    if t.size:
        t0, t1 = float(t[0]), float(t[-1])
        m.update(t_start_s=t0, t_end_s=t1, duration_s=t1 - t0, samples=int(t.size),
                 rms_error_m=_rms(err), max_error_m=float(np.max(err)),
                 settled_rms_error_m=_rms(err[t >= t0 + settle_s]))
        if period_s and t1 - t0 >= 2.0 * period_s - 1e-9:
            m['second_lap_rms_error_m'] = _rms(err[(t >= t0 + period_s) & (t < t0 + 2.0 * period_s)])

    # --- CF events: outages the controller detected (lambda_cf), with their recovery; the dropped
    # messages (every link_up = 0 row of the ground truth) are counted separately
    cf_windows: list[tuple[float, float]] = []
    if run.gt_t.size and 'link_up' in run.gt:
        # the run ends with its last state: in lockstep the leader publishes one tick ahead of the
        # clock (issue 16), so its last ground-truth row lies one period beyond the last state
        keep = (run.gt_t <= run.ee_t[-1] + 1e-9) if run.ee_t.size else np.ones(run.gt_t.size, bool)
        gt_t = run.gt_t[keep]
        up = run.gt['link_up'][keep] >= 0.5
        m['dropped_messages'] = _dropped(gt_t, up)
        events = _cf_events(gt_t, up, run.step.get('t_s'), run.step.get('lambda_cf'), cf_timeout)
        for k, (start, end, det) in enumerate(events):
            cf_windows.append((start, end))
            nxt = events[k + 1][0] if k + 1 < len(events) else math.inf
            sel = (t >= start) & (t <= end)
            ev: dict[str, Any] = {'start_s': start, 'end_s': end, 'duration_s': end - start,
                                  'max_error_m': float(np.max(err[sel])) if np.any(sel) else None,
                                  'rms_error_m': _rms(err[sel]),
                                  'detected_s': det, 'detection_delay_s': None if det is None else det - start}
            ev.update(_recovery(t, err, end, nxt, recovered_m))
            m['cf_events'].append(ev)

    # --- clearance per obstacle (surface distance from the base rectangle and every link segment)
    clearance, body = _clearances(run)
    body_name = ['base'] + [f'link{i + 1}' for i in range(run.model.n)]
    overall = (math.inf, None)
    collisions = 0
    for oid in sorted(clearance):
        cl = clearance[oid]
        if not np.any(np.isfinite(cl)):
            continue
        k = int(np.nanargmin(cl))
        m['obstacles'].append({'id': oid, 'min_clearance_m': float(cl[k]), 'time_s': float(run.state_t[k]),
                               'body': body_name[int(body[oid][k])]})
        if cl[k] < overall[0]:
            overall = (float(cl[k]), float(run.state_t[k]))
        contact = np.nan_to_num(cl, nan=1.0) <= 0.0
        collisions += len(_windows(run.state_t, contact))
    if m['obstacles']:
        m['min_clearance_m'], m['min_clearance_time_s'] = overall
        m['collisions'] = collisions
        if d_uf is not None:
            m['clearance_below_d_uf'] = int(sum(np.sum(np.nan_to_num(c, nan=np.inf) < d_uf)
                                                for c in clearance.values()))
    elif run.state_t.size:
        m['collisions'] = 0

    # --- obstacle-avoidance instants (T1, T2): intervals with active dampers, else clearance < d_if
    avoid_times: list[float] = []
    if clearance:
        s_t = run.state_t
        cl_all = np.nanmin(np.stack([np.nan_to_num(c, nan=np.inf) for c in clearance.values()]), axis=0)
        active = None
        if 'active_dampers' in run.step and run.step['t_s'].size:
            st = run.step['t_s']
            idx = np.clip(np.searchsorted(st, s_t, side='right') - 1, 0, st.size - 1)
            active = (run.step['active_dampers'][idx] > 0) & (s_t >= st[0])
        elif d_if is not None:
            active = cl_all < d_if
        if active is not None:
            for i, j in _merge(_windows(s_t, active), s_t, gap_s=0.5):
                k = i + int(np.argmin(cl_all[i:j]))
                oid = min(clearance, key=lambda o: np.nan_to_num(clearance[o][k], nan=np.inf))
                avoid_times.append(float(s_t[k]))
                m['avoidance_events'].append({'start_s': float(s_t[i]), 'end_s': float(s_t[j - 1]),
                                              'time_s': float(s_t[k]), 'obstacle_id': oid,
                                              'min_clearance_m': float(cl_all[k])})

    # --- torques
    tmax = None
    if tau_max is not None and run.effort.size:
        tmax = np.broadcast_to(np.asarray(tau_max, dtype=float), (run.model.n,)).copy()
        m['tau_max'] = tmax.tolist()
        eff = run.effort
        sat = np.any(np.abs(eff) >= tmax * (1.0 - 1e-3), axis=-1) & np.all(np.isfinite(eff), axis=-1)
        m['torque_saturation_fraction'] = float(np.mean(sat))
    elif 'clamped' in run.step and run.step['clamped'].size:
        m['torque_saturation_fraction'] = float(np.mean(run.step['clamped'] > 0))

    # --- controller records
    if run.step:
        m['control_steps'] = int(run.step['t_s'].size)
        if 'solve_ms' in run.step:
            m['solve_ms'] = _stats(run.step['solve_ms'])
        if 'step_ms' in run.step:
            m['step_ms'] = _stats(run.step['step_ms'])
        if 'fallback' in run.step:
            fb = run.step['fallback']
            m['fallbacks'] = int(np.sum(np.nan_to_num(fb) != 0))
            m['fallback_codes'] = _counts(fb[np.nan_to_num(fb) != 0], fallback_names)
        if 'status' in run.step:
            m['status_codes'] = _counts(run.step['status'], status_names)
        if 'lambda_cf' in run.step:
            lam = run.step['lambda_cf']
            used = lam >= 0.5
            pred: dict[str, Any] = {'steps': int(np.sum(used)), 'fraction': float(np.mean(used)) if lam.size else None,
                                    'codes': {}, 'cond_number_median': None, 'cond_number_max': None}
            if 'predictor' in run.step:
                pred['codes'] = _counts(run.step['predictor'][used], predictor_names)
            if 'cond_number' in run.step:
                cn = run.step['cond_number'][used]
                cn = cn[np.isfinite(cn)]
                if cn.size:
                    pred['cond_number_median'] = float(np.median(cn))
                    pred['cond_number_max'] = float(np.max(cn))
            m['predictor'] = pred
    if run.state_t.size and (run.cmd_t.size or run.step):
        answered = set(np.round(run.cmd_t * _NS).astype(np.int64).tolist())
        states = np.round(run.state_t[:-1] * _NS).astype(np.int64)
        m['missed_periods'] = int(sum(1 for s in states.tolist() if s not in answered))

    return Analysis(metrics=_jsonable(m), run=run, t=t, error=err, ref_xy=ref, ee_xy=ee, clearance=clearance,
                    cf_windows=cf_windows, avoidance_times=avoid_times, tau_max=tmax, d_uf=d_uf, d_if=d_if)


def _dropped(gt_t: np.ndarray, up: np.ndarray) -> dict[str, Any]:
    """Dropped-message statistics of the leader's ground truth (``link_up`` per tick)."""
    rx = gt_t[up]
    return {'count': int(np.sum(~up)), 'fraction': float(np.mean(~up)) if up.size else None,
            'gaps': len(_windows(gt_t, ~up)),
            'longest_gap_s': float(np.max(np.diff(rx))) if rx.size >= 2 else None}


def _cf_events(gt_t: np.ndarray, up: np.ndarray, lam_t: np.ndarray | None, lam: np.ndarray | None,
               cf_timeout: float) -> list[tuple[float, float, float | None]]:
    """(start, end, detected) [s] of each CF event (see the module docstring)."""
    out: list[tuple[float, float, float | None]] = []
    if lam_t is not None and lam is not None and lam_t.size:
        for i, j in _windows(lam_t, lam >= 0.5):
            det = float(lam_t[i])
            before = np.flatnonzero(up & (gt_t < det - 1e-9))           # last message before it
            k0 = int(before[-1]) + 1 if before.size else 0
            start = float(gt_t[min(k0, gt_t.size - 1)])
            if j >= lam_t.size:                                        # not cleared by the end
                end = float(gt_t[-1])
            else:
                back = np.flatnonzero(~up & (gt_t < lam_t[j] - 1e-9))   # last lost message before
                k1 = int(back[-1]) + 1 if back.size else 0
                end = float(gt_t[min(k1, gt_t.size - 1)])
            out.append((start, max(end, start), det))
        return out
    for i, j in _windows(gt_t, ~up):
        start = float(gt_t[i])
        end = float(gt_t[j]) if j < gt_t.size else float(gt_t[-1])
        if end - start > cf_timeout + 1e-9:
            out.append((start, end, None))
    return out


def _recovery(t: np.ndarray, err: np.ndarray, end: float, nxt: float, threshold: float) -> dict[str, Any]:
    """Recovery after a CF event: from ``end`` until the error is under ``threshold`` for good
    (up to the next event ``nxt`` or the end of the run)."""
    sel = (t >= end - 1e-9) & (t < nxt - 1e-9)
    if not np.any(sel):
        return {'recovery_s': None, 'recovered': False, 'max_error_after_m': None}
    ts, es = t[sel], err[sel]
    bad = np.flatnonzero(es >= threshold)
    if bad.size == 0:
        rec: float | None = 0.0
    elif bad[-1] + 1 < es.size:
        rec = float(ts[bad[-1] + 1] - end)
    else:
        rec = None
    return {'recovery_s': rec, 'recovered': rec is not None, 'max_error_after_m': float(np.max(es))}


def _merge(windows: list[tuple[int, int]], t: np.ndarray, gap_s: float) -> list[tuple[int, int]]:
    """Merge index windows separated by less than ``gap_s`` [s] (a damper flickering on and off)."""
    out: list[tuple[int, int]] = []
    for i, j in windows:
        if out and t[i] - t[out[-1][1] - 1] < gap_s:
            out[-1] = (out[-1][0], j)
        else:
            out.append((i, j))
    return out


def evaluate(bag_dir: Path | str, *, settle_s: float = DEFAULT_SETTLE_S,
             period_s: float | None = DEFAULT_PERIOD_S, model: Any = None,
             tau_max: float | Sequence[float] | None = None, d_uf: float | None = None,
             d_if: float | None = None, cf_timeout: float = DEFAULT_CF_TIMEOUT_S) -> dict[str, Any]:
    """Metrics of the run recorded in ``bag_dir`` (JSON-ready dict, keys ``METRIC_KEYS``).

    ``model`` defaults to ``default_model()``; pass the scenario's model when it differs. See
    :func:`analyse` for the other parameters.
    """
    run = load_run(bag_dir, model=model)
    return analyse(run, settle_s=settle_s, period_s=period_s, tau_max=tau_max, d_uf=d_uf, d_if=d_if,
                   cf_timeout=cf_timeout).metrics
