"""Message <-> numpy conversions shared by the nodes, the recorder tools and the tests.

The numpy halves are pure (no ROS import at module level); the functions that build message objects
import the message package when called. Decoders check what they read and raise
:class:`InvalidMessage` with a short ``reason`` (used for the ``rejected_<reason>`` diagnostics
counters) instead of returning garbage.

Obstacles (``/obstacles/states``, ``sensor_msgs/PointCloud2``): one point per obstacle, fields
``ffsm_interfaces.topics.OBSTACLE_FIELDS`` = ``x y z vx vy vz radius id`` in that order, each FLOAT64
(datatype 8, count 1), little endian, offsets 0, 8, ..., 56, ``point_step`` 64, ``height`` 1,
``width`` m, ``row_step`` 64 m, ``is_dense`` true. Positions and velocities in ``frame_id`` (world)
[m, m/s], radius [m], id an integer stored as a float64. Readers look fields up by name.

Labelled rows (``std_msgs/Float64MultiArray`` such as ``/leader/ground_truth``): one row, the
comma-separated field names in ``layout.dim[0].label``, ``layout.dim[0].size`` = number of fields.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ffsm_interfaces.topics import OBSTACLE_FIELDS, WORLD_FRAME
from ffsm_model.errors import FfsmError

__all__ = ['InvalidMessage', 'FLOAT64', 'OBSTACLE_POINT_STEP', 'OBSTACLE_DTYPE', 'obstacles_to_cloud_fields',
           'cloud_to_obstacles', 'obstacles_to_cloud', 'labelled_row', 'labelled_values', 'make_labelled_row',
           'stamp_to_ns', 'ns_to_stamp']

FLOAT64 = 8                      # sensor_msgs/PointField.FLOAT64
OBSTACLE_POINT_STEP = 8 * len(OBSTACLE_FIELDS)
OBSTACLE_DTYPE = np.dtype([(name, '<f8') for name in OBSTACLE_FIELDS])


class InvalidMessage(FfsmError, ValueError):
    """A message that cannot be used; ``reason`` is a short snake_case code (``bad_fields``, ...)."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        super().__init__(f'{reason}: {message}')


def stamp_to_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(t_ns: int):
    """Integer nanoseconds -> ``builtin_interfaces/Time`` (imports the message type)."""
    from builtin_interfaces.msg import Time
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


# ------------------------------------------------------------------------------------------ obstacles
def obstacles_to_cloud_fields(states: np.ndarray, ids: Sequence[int] | None = None
                              ) -> tuple[list[tuple[str, int, int, int]], bytes]:
    """Encode obstacles as PointCloud2 fields and data.

    Args:
        states: (m, 5) ``[x, y, vx, vy, radius]`` [m, m/s, m] in world (z = vz = 0).
        ids: (m,) integer ids (default 0..m-1).

    Returns:
        ``fields`` as (name, offset [bytes], datatype, count) tuples in OBSTACLE_FIELDS order, and the
        little-endian ``data`` bytes (64 per obstacle).
    """
    s = np.asarray(states, dtype=float).reshape(-1, 5)
    m = len(s)
    rec = np.zeros(m, dtype=OBSTACLE_DTYPE)
    rec['x'], rec['y'], rec['vx'], rec['vy'], rec['radius'] = s[:, 0], s[:, 1], s[:, 2], s[:, 3], s[:, 4]
    rec['id'] = np.arange(m) if ids is None else np.asarray(ids, dtype=float).reshape(m)
    fields = [(name, 8 * i, FLOAT64, 1) for i, name in enumerate(OBSTACLE_FIELDS)]
    return fields, rec.tobytes()


def cloud_to_obstacles(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """Decode an obstacle cloud (any object with PointCloud2's attributes).

    Returns:
        states (m, 5) ``[x, y, vx, vy, radius]`` [m, m/s, m] and ids (m,) int64.

    Raises:
        InvalidMessage: reason ``bad_fields`` (a field missing, not FLOAT64 or count != 1),
            ``big_endian``, ``bad_size`` (data length != point_step * width * height, field outside
            the point), ``non_finite`` (NaN/Inf anywhere), ``bad_radius`` (radius <= 0) or
            ``bad_id`` (id not an integer).
    """
    if bool(msg.is_bigendian):
        raise InvalidMessage('big_endian', 'obstacle cloud must be little endian')
    offsets = {}
    for f in msg.fields:
        offsets[f.name] = f
    wanted = ('x', 'y', 'vx', 'vy', 'radius', 'id')
    for name in wanted:
        f = offsets.get(name)
        if f is None:
            raise InvalidMessage('bad_fields', f'field {name!r} missing')
        if int(f.datatype) != FLOAT64 or int(f.count) != 1:
            raise InvalidMessage('bad_fields', f'field {name!r} must be one FLOAT64')
    step = int(msg.point_step)
    m = int(msg.width) * int(msg.height)
    data = bytes(msg.data)
    if step <= 0 and m > 0 or len(data) != step * m:
        raise InvalidMessage('bad_size', f'{len(data)} data bytes for {m} points of {step} bytes')
    for name in wanted:
        if int(offsets[name].offset) < 0 or int(offsets[name].offset) + 8 > step:
            raise InvalidMessage('bad_size', f'field {name!r} lies outside the {step}-byte point')
    if m == 0:
        return np.zeros((0, 5)), np.zeros(0, dtype=np.int64)
    raw = np.frombuffer(data, dtype=np.uint8).reshape(m, step)
    cols = {name: raw[:, int(offsets[name].offset):int(offsets[name].offset) + 8].copy().view('<f8')[:, 0]
            for name in wanted}
    states = np.stack([cols['x'], cols['y'], cols['vx'], cols['vy'], cols['radius']], axis=-1)
    ids = cols['id']
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(ids))):
        raise InvalidMessage('non_finite', 'NaN or Inf in the obstacle cloud')
    if np.any(states[:, 4] <= 0.0):
        raise InvalidMessage('bad_radius', 'obstacle radius must be > 0')
    if np.any(ids != np.round(ids)) or np.any(np.abs(ids) > 2.0 ** 53):
        raise InvalidMessage('bad_id', 'obstacle id must be an integer')
    return states, ids.astype(np.int64)


def obstacles_to_cloud(stamp_ns: int, states: np.ndarray, ids: Sequence[int] | None = None,
                       frame_id: str = WORLD_FRAME):
    """Build the ``sensor_msgs/PointCloud2`` of ``/obstacles/states`` (see the module docstring)."""
    from sensor_msgs.msg import PointCloud2, PointField
    fields, data = obstacles_to_cloud_fields(states, ids)
    msg = PointCloud2()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.height = 1
    msg.width = len(data) // OBSTACLE_POINT_STEP
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields]
    msg.is_bigendian = False
    msg.point_step = OBSTACLE_POINT_STEP
    msg.row_step = OBSTACLE_POINT_STEP * msg.width
    msg.data = data
    msg.is_dense = True
    return msg


# ------------------------------------------------------------------------------------- labelled rows
def make_labelled_row(labels: Sequence[str], values: Sequence[float]):
    """A one-row ``std_msgs/Float64MultiArray`` with ``layout.dim[0].label`` = comma-joined labels."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    if len(labels) != len(values):
        raise ValueError(f'{len(labels)} labels for {len(values)} values')
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=','.join(labels), size=len(labels), stride=len(labels))]
    msg.layout.data_offset = 0
    msg.data = [float(v) for v in values]
    return msg


def labelled_row(msg: Any) -> dict[str, float]:
    """Decode a labelled ``Float64MultiArray`` row into {label: value}; InvalidMessage(``bad_layout``)
    if the labels and the data do not match."""
    labels = msg.layout.dim[0].label.split(',') if msg.layout.dim else []
    return labelled_values(labels, msg.data, msg.layout.data_offset)


def labelled_values(labels: Sequence[str], data: Sequence[float], data_offset: int) -> dict[str, float]:
    """{label: value} from the parts of a labelled row: the labels of ``layout.dim[0]`` (comma-split;
    [] when the layout has no dimension), ``data`` and ``layout.data_offset`` (what
    ``ffsm_interfaces.cdr.decode_labelled_row`` reads from the serialized message).
    InvalidMessage(``bad_layout``) without labels or when they do not match the data."""
    if not labels:
        raise InvalidMessage('bad_layout', 'layout.dim is empty (no labels)')
    labels = [s.strip() for s in labels]
    data = list(data)
    off = int(data_offset)
    if len(data) - off != len(labels):
        raise InvalidMessage('bad_layout', f'{len(labels)} labels for {len(data) - off} values')
    return dict(zip(labels, (float(v) for v in data[off:])))


# -------------------------------------------------------------- robot state (added with ffsm_sim)
# JointState / Odometry / PoseStamped builders and readers for the simulator's topics
# (docs/ARCHITECTURE.md): positions in ``world`` [m], angles [rad], Odometry twist in ``base_link``.
__all__ += ['yaw_to_quaternion', 'quaternion_to_yaw', 'joint_state_msg', 'joint_state_arrays',
            'odometry_msg', 'odometry_values', 'odometry_to_base', 'pose_stamped_msg', 'pose_to_xy_yaw']


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Rotation about z by ``yaw`` [rad] as ``(x, y, z, w)``."""
    return 0.0, 0.0, float(np.sin(0.5 * yaw)), float(np.cos(0.5 * yaw))


def quaternion_to_yaw(q: Any) -> float:
    """Yaw [rad] in (-pi, pi] of a ``geometry_msgs/Quaternion`` (any object with x, y, z, w)."""
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))


def joint_state_msg(stamp_ns: int, names: Sequence[str], position: Sequence[float] = (),
                    velocity: Sequence[float] = (), effort: Sequence[float] = (), frame_id: str = ''):
    """``sensor_msgs/JointState`` (also the torque command: names + effort, stamp = answered state)."""
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = [float(x) for x in position]
    msg.velocity = [float(x) for x in velocity]
    msg.effort = [float(x) for x in effort]
    return msg


def joint_state_arrays(msg: Any, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, effort (each (n,) or empty) of a JointState in the order of ``names``.

    Raises InvalidMessage ``wrong_length`` (a non-empty array whose length differs from the names),
    ``unknown_joint`` / ``missing_joint`` (the message's names are not a permutation of ``names``;
    an empty name list means "in order").
    """
    got = list(msg.name)
    n = len(names)
    arrays = [np.asarray(list(a), dtype=float) for a in (msg.position, msg.velocity, msg.effort)]
    count = len(got) if got else n
    for a in arrays:
        if len(a) not in (0, count):
            raise InvalidMessage('wrong_length', f'{len(a)} values for {count} joints')
    if not got:
        if any(len(a) not in (0, n) for a in arrays):
            raise InvalidMessage('wrong_length', f'expected {n} values')
        return tuple(arrays)  # type: ignore[return-value]
    index = {nm: i for i, nm in enumerate(got)}
    for nm in got:
        if nm not in names:
            raise InvalidMessage('unknown_joint', f'unknown joint {nm!r}')
    if len(index) != len(got) or len(got) != n:
        raise InvalidMessage('missing_joint', f'expected joints {list(names)}, got {got}')
    order = [index[nm] for nm in names]
    return tuple(a[order] if len(a) else a for a in arrays)  # type: ignore[return-value]


def odometry_msg(stamp_ns: int, pose: Sequence[float], twist_world: Sequence[float],
                 frame_id: str = WORLD_FRAME, child_frame_id: str = 'base_link'):
    """``nav_msgs/Odometry`` of the base: ``pose = (x0, y0, psi0)`` in ``frame_id`` [m, rad],
    ``twist_world = (x0d, y0d, psi0d)`` in world [m/s, rad/s], written in ``child_frame_id``
    (REP-105: the twist is expressed in the body frame)."""
    from nav_msgs.msg import Odometry
    (x, y), quat, (bx, by), w = odometry_values(pose, twist_world)
    msg = Odometry()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = quat
    msg.twist.twist.linear.x = bx
    msg.twist.twist.linear.y = by
    msg.twist.twist.angular.z = w
    return msg


def odometry_values(pose: Sequence[float], twist_world: Sequence[float]
                    ) -> tuple[tuple[float, float], tuple[float, float, float, float], tuple[float, float], float]:
    """The non-zero fields of :func:`odometry_msg`: position (x, y), orientation (x, y, z, w), body
    twist (vx, vy) and yaw rate (shared with ``ffsm_interfaces.cdr.odometry_cdr``'s callers)."""
    x, y, psi = (float(v) for v in pose)
    vx, vy, w = (float(v) for v in twist_world)
    c, s = np.cos(psi), np.sin(psi)
    return (x, y), yaw_to_quaternion(psi), (float(c * vx + s * vy), float(-s * vx + c * vy)), w


def odometry_to_base(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`odometry_msg`: ``(x0, y0, psi0)`` and the twist rotated back to world
    ``(x0d, y0d, psi0d)``. InvalidMessage ``non_finite`` on NaN/Inf."""
    p = msg.pose.pose
    psi = quaternion_to_yaw(p.orientation)
    t = msg.twist.twist
    c, s = np.cos(psi), np.sin(psi)
    vb = (float(t.linear.x), float(t.linear.y))
    pose = np.array([float(p.position.x), float(p.position.y), psi])
    twist = np.array([c * vb[0] - s * vb[1], s * vb[0] + c * vb[1], float(t.angular.z)])
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(twist))):
        raise InvalidMessage('non_finite', 'NaN or Inf in the odometry')
    return pose, twist


def pose_stamped_msg(stamp_ns: int, xy: Sequence[float], yaw: float = 0.0, frame_id: str = WORLD_FRAME):
    """``geometry_msgs/PoseStamped`` at ``xy`` [m] (z = 0) with heading ``yaw`` [rad]."""
    from geometry_msgs.msg import PoseStamped
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y = float(xy[0]), float(xy[1])
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = yaw_to_quaternion(yaw)
    return msg


def pose_to_xy_yaw(pose: Any) -> tuple[np.ndarray, float]:
    """``geometry_msgs/Pose`` -> (xy (2,) [m], yaw [rad])."""
    return np.array([float(pose.position.x), float(pose.position.y)]), quaternion_to_yaw(pose.orientation)


def diagnostic_array(stamp: Any, name: str, hardware_id: str, message: str, values: dict[str, Any],
                     level: int | None = None):
    """One-status ``diagnostic_msgs/DiagnosticArray``: ``values`` become KeyValue pairs (str(value)),
    ``level`` defaults to OK; ``stamp`` is a ``builtin_interfaces/Time``."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    st = DiagnosticStatus()
    st.level = DiagnosticStatus.OK if level is None else level
    st.name, st.hardware_id, st.message = name, hardware_id, message
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [st]
    return arr


__all__ += ['diagnostic_array']
