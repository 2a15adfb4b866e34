"""Message <-> numpy conversions shared by the nodes, the recorder tools and the tests.

The numpy halves are pure (no ROS import at module level); the functions that build message objects
import the message package when called. Decoders check what they read and raise
:class:`InvalidMessage` with a short ``reason`` (used for the ``rejected_<reason>`` diagnostics
counters) instead of returning garbage.

Obstacles (``/obstacles/states``, ``sensor_msgs/PointCloud2``): one point per obstacle, fields
``ffsm_graph.topics.OBSTACLE_FIELDS`` = ``x y z vx vy vz radius id`` in that order, each FLOAT64
(datatype 8, count 1), little endian, offsets 0, 8, ..., 56, ``point_step`` 64, ``height`` 1,
``width`` m, ``row_step`` 64 m, ``is_dense`` true. Positions and velocities in ``frame_id`` (world)
[m, m/s], radius [m], id an integer stored as a float64. Readers look fields up by name.

Labelled rows (``std_msgs/Float64MultiArray`` such as ``/leader/ground_truth``): one row, the
comma-separated field names in ``layout.dim[0].label``, ``layout.dim[0].size`` = number of fields.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ffsm_graph.topics import OBSTACLE_FIELDS, WORLD_FRAME
from ffsm_model.errors import FfsmError

__all__ = ['InvalidMessage', 'FLOAT64', 'OBSTACLE_POINT_STEP', 'OBSTACLE_DTYPE', 'obstacles_to_cloud_fields',
           'cloud_to_obstacles', 'obstacles_to_cloud', 'labelled_row', 'make_labelled_row', 'stamp_to_ns',
           'ns_to_stamp']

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
    if not msg.layout.dim:
        raise InvalidMessage('bad_layout', 'layout.dim is empty (no labels)')
    labels = [s.strip() for s in msg.layout.dim[0].label.split(',')]
    data = list(msg.data)
    off = int(msg.layout.data_offset)
    if len(data) - off != len(labels):
        raise InvalidMessage('bad_layout', f'{len(labels)} labels for {len(data) - off} values')
    return dict(zip(labels, (float(v) for v in data[off:])))
