"""Serialized messages without Python message objects: CDR encoders for the graph's hot topics.

rclpy's ``Publisher.publish`` also takes the serialized message (``bytes``, published with
``publish_raw``). Building the Python message first costs far more than the DDS write for the
larger types: a ``nav_msgs/Path`` of 20-40 ``PoseStamped`` is 60-120 Python objects whose fields
rclpy then converts one by one into C structs (~1 ms of CPU per preview). The encoders here pack
the same bytes with ``struct`` directly: plain CDR (XCDR1), little endian, encapsulation
``00 01 00 00``, every primitive aligned to its size relative to the payload start, strings as a
uint32 length counting the NUL, then the bytes and the NUL, sequences as a uint32 count then the
elements. Each encoder is checked byte for byte against ``rclpy.serialization.serialize_message``
of the equivalent message (``tests/test_cdr.py``), so subscribers, the recorder's bags and the
golden run see exactly what they saw before. The one difference: the alignment padding is zeros
here, while rclpy (Fast CDR) leaves those bytes as they were in its buffer (measured: a PoseStamped
with an empty frame id came out with ``64 70 29`` in its padding); readers skip padding. (Also,
``serialize_message`` reports a buffer a few bytes longer than the wire message when a float64
sequence is empty - its size estimate aligns the empty sequence, the serializer does not -; the
wire bytes, as recorded in the bags, have no such tail, and neither have these.)

Pure (no rclpy import), like ``ffsm_interfaces.convert``.
"""
from __future__ import annotations

import struct
from typing import Sequence

import numpy as np

__all__ = ['CdrWriter', 'clock_cdr', 'pose_stamped_cdr', 'path_cdr', 'joint_state_cdr', 'odometry_cdr',
           'labelled_row_cdr', 'point_cloud_cdr', 'header_stamp_ns', 'decode_labelled_row', 'pose_stamped_xy', 'decode_path_cdr']

_HEAD = b'\x00\x01\x00\x00'            # CDR little endian, no options
_U32 = struct.Struct('<I')
_TIME = struct.Struct('<II')          # sec written modulo 2**32, as rclpy does (int32 two's complement)
_POSE = struct.Struct('<7d')
#: alignment padding (zeros; rclpy's serializer leaves these bytes uninitialised, so its output is
#: equal to ours except in the padding, which every CDR reader skips: tests/test_cdr.py)
_PAD = bytes(8)


def _split_ns(t_ns: int) -> tuple[int, int]:
    """``builtin_interfaces/Time`` fields of ``t_ns``: sec wrapped to 32 bits like rclpy's serializer
    (it does not check the range: a stamp beyond 2**31 s comes out wrapped, not as an error)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return sec & 0xFFFFFFFF, nsec


class CdrWriter:
    """Append-only CDR (little endian) buffer; offsets for alignment are relative to the payload."""

    __slots__ = ('buf',)

    def __init__(self) -> None:
        self.buf = bytearray(_HEAD)

    def align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += _PAD[:pad]

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += _U32.pack(v)

    def u8(self, v: int) -> None:
        self.buf.append(v)

    def time(self, t_ns: int) -> None:
        self.align(4)
        self.buf += _TIME.pack(*_split_ns(t_ns))

    def string(self, s: str) -> None:
        b = s.encode()
        self.align(4)
        self.buf += _U32.pack(len(b) + 1)
        self.buf += b
        self.buf.append(0)

    def header(self, t_ns: int, frame_id: str) -> None:
        self.time(t_ns)
        self.string(frame_id)

    def doubles(self, values: Sequence[float] | np.ndarray) -> None:
        """A fixed-size float64 array (no count)."""
        a = np.asarray(values, dtype='<f8')
        if a.size:
            self.align(8)
            self.buf += a.tobytes()

    def double_seq(self, values: Sequence[float] | np.ndarray) -> None:
        """A float64 sequence (count, then the values)."""
        a = np.asarray(values, dtype='<f8').reshape(-1)
        self.u32(a.size)
        self.doubles(a)                # no alignment when empty (what goes on the wire)

    def string_seq(self, values: Sequence[str]) -> None:
        self.u32(len(values))
        for s in values:
            self.string(s)

    def pose(self, x: float, y: float, z: float, qx: float, qy: float, qz: float, qw: float) -> None:
        """``geometry_msgs/Pose`` (Point + Quaternion: 7 float64)."""
        self.align(8)
        self.buf += _POSE.pack(x, y, z, qx, qy, qz, qw)

    def bytes(self) -> bytes:
        """The message, as ``serialize_message`` gives it (not padded at the end: the DDS layer
        pads the payload to a multiple of 4, a PointCloud2 of 281 bytes arrives as 284)."""
        return bytes(self.buf)


def clock_cdr(t_ns: int) -> bytes:
    """``rosgraph_msgs/Clock``."""
    return _HEAD + _TIME.pack(*_split_ns(t_ns))


def pose_stamped_cdr(t_ns: int, frame_id: str, x: float, y: float, quat: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
                     z: float = 0.0) -> bytes:
    """``geometry_msgs/PoseStamped`` at (x, y, z) with orientation ``quat`` = (x, y, z, w)."""
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.pose(float(x), float(y), float(z), *(float(q) for q in quat))
    return w.bytes()


def path_cdr(t_ns: int, frame_id: str, stamps_ns: Sequence[int], xys: np.ndarray,
             pose_frame_id: str | None = None) -> bytes:
    """``nav_msgs/Path``: header (``t_ns``, ``frame_id``) and one ``PoseStamped`` per row of ``xys``
    (m, 2) [m] stamped ``stamps_ns`` [ns], z = 0, identity orientation, frame ``pose_frame_id``
    (default ``frame_id``)."""
    xy = np.asarray(xys, dtype=float).reshape(-1, 2)
    if len(stamps_ns) != len(xy):
        raise ValueError(f'{len(stamps_ns)} stamps for {len(xy)} poses')
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.u32(len(xy))
    pf = (frame_id if pose_frame_id is None else pose_frame_id).encode()
    frame = _U32.pack(len(pf) + 1) + pf + b'\x00'
    buf = w.buf
    for s, (x, y) in zip(stamps_ns, xy.tolist()):
        pad = -(len(buf) - 4) % 4
        if pad:
            buf += _PAD[:pad]
        buf += _TIME.pack(*_split_ns(s))
        buf += frame
        pad = -(len(buf) - 4) % 8
        if pad:
            buf += _PAD[:pad]
        buf += _POSE.pack(x, y, 0.0, 0.0, 0.0, 0.0, 1.0)
    return w.bytes()


def joint_state_cdr(t_ns: int, names: Sequence[str], position: Sequence[float] = (), velocity: Sequence[float] = (),
                    effort: Sequence[float] = (), frame_id: str = '') -> bytes:
    """``sensor_msgs/JointState`` (what ``ffsm_interfaces.convert.joint_state_msg`` builds)."""
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.string_seq(names)
    w.double_seq(position)
    w.double_seq(velocity)
    w.double_seq(effort)
    return w.bytes()


def odometry_cdr(t_ns: int, frame_id: str, child_frame_id: str, pose: Sequence[float],
                 quat: Sequence[float], twist_linear: Sequence[float], twist_angular: Sequence[float]) -> bytes:
    """``nav_msgs/Odometry`` with zero covariances: ``pose`` (x, y, z), ``quat`` (x, y, z, w),
    twist linear and angular (3 each)."""
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.string(child_frame_id)
    w.doubles(np.concatenate([np.asarray(pose, float), np.asarray(quat, float), np.zeros(36),
                              np.asarray(twist_linear, float), np.asarray(twist_angular, float), np.zeros(36)]))
    return w.bytes()


def labelled_row_cdr(label: str, values: Sequence[float] | np.ndarray) -> bytes:
    """``std_msgs/Float64MultiArray`` of one labelled row (``ffsm_interfaces.convert.make_labelled_row``):
    one dimension (``label`` = the comma-joined labels, size = stride = the value count),
    ``data_offset`` 0."""
    a = np.asarray(values, dtype='<f8').reshape(-1)
    w = CdrWriter()
    w.u32(1)
    w.string(label)
    w.align(4)
    w.buf += struct.pack('<III', a.size, a.size, 0)        # size, stride, then the layout's data_offset
    w.double_seq(a)
    return w.bytes()


def point_cloud_cdr(t_ns: int, frame_id: str, fields: Sequence[tuple[str, int, int, int]], height: int,
                    width: int, point_step: int, data: bytes, is_bigendian: bool = False,
                    is_dense: bool = True) -> bytes:
    """``sensor_msgs/PointCloud2``: ``fields`` as (name, offset, datatype, count), ``row_step`` =
    ``point_step * width``."""
    w = CdrWriter()
    w.header(t_ns, frame_id)
    w.u32(height)
    w.u32(width)
    w.u32(len(fields))
    for name, offset, datatype, count in fields:
        w.string(name)
        w.u32(offset)
        w.u8(datatype)
        w.u32(count)
    w.u8(1 if is_bigendian else 0)
    w.u32(point_step)
    w.u32(point_step * width)
    w.u32(len(data))
    w.buf += data
    w.u8(1 if is_dense else 0)
    return w.bytes()


# ---------------------------------------------------------------------------------------- readers
def _endian(raw: bytes) -> str:
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise ValueError('not a plain CDR encapsulation')
    return '<' if raw[1] == 1 else '>'


def header_stamp_ns(raw: bytes) -> int:
    """``header.stamp`` [ns] of a serialized message that starts with a ``std_msgs/Header`` (or
    ``rosgraph_msgs/Clock``). ValueError / struct.error on a buffer it cannot read."""
    sec, nsec = struct.unpack_from(_endian(raw) + 'iI', raw, 4)
    return sec * 1_000_000_000 + nsec


def pose_stamped_xy(raw: bytes) -> tuple[int, float, float]:
    """``(header.stamp [ns], pose.position.x, pose.position.y)`` of a serialized
    ``geometry_msgs/PoseStamped``. ValueError / struct.error on a buffer it cannot read."""
    e = _endian(raw)
    sec, nsec, n = struct.unpack_from(e + 'iII', raw, 4)
    p = 12 + n                                          # payload offset after the frame id
    p = (p + 7) & ~7
    if 4 + p + 16 > len(raw):
        raise ValueError('pose beyond the buffer')
    x, y = struct.unpack_from(e + 'dd', raw, 4 + p)
    return sec * 1_000_000_000 + nsec, x, y


def decode_labelled_row(raw: bytes) -> tuple[list[str], list[float], int]:
    """A serialized ``std_msgs/Float64MultiArray``: the labels of ``layout.dim[0]`` (the comma-split
    label, or [] without a dimension), ``data`` and ``layout.data_offset`` - what
    ``ffsm_interfaces.convert.labelled_row`` reads from the message. ValueError / struct.error /
    UnicodeDecodeError on a buffer it cannot read."""
    e = _endian(raw)
    u32 = struct.Struct(e + 'I')
    p = 0                                               # payload offset
    (ndim,) = u32.unpack_from(raw, 4 + p)
    p += 4
    labels: list[str] = []
    for i in range(ndim):
        p = (p + 3) & ~3
        (n,) = u32.unpack_from(raw, 4 + p)
        start = 4 + p + 4
        if n < 1 or start + n > len(raw):
            raise ValueError('string beyond the buffer')
        label = raw[start:start + n - 1].decode()
        p += 4 + n
        p = (p + 3) & ~3
        p += 8                                          # size, stride
        if i == 0:
            labels = label.split(',')
    p = (p + 3) & ~3
    (offset,) = u32.unpack_from(raw, 4 + p)
    (m,) = u32.unpack_from(raw, 4 + p + 4)
    p += 8
    if m:
        p = (p + 7) & ~7
    if 4 + p + 8 * m > len(raw):
        raise ValueError('data beyond the buffer')
    data = list(struct.unpack_from(f'{e}{m}d', raw, 4 + p))
    return labels, data, offset


def decode_path_cdr(raw: bytes, max_poses: int):
    """Decode a serialized ``nav_msgs/Path`` (CDR, either byte order) without building its Python
    message: 20 PoseStamped objects cost ~1.2 ms of CPU per preview to deserialize, this ~0.05 ms.

    Returns ``(stamp_ns, frame_id, m, frames, times, xys)``: header stamp [ns] and frame, the pose
    count ``m``, the set of the poses' frame ids, their stamps (m,) [s] and positions (m, 2) [m]
    (``frames``/``times``/``xys`` are None when ``m > max_poses``: not decoded). Raises
    ``ValueError``/``struct.error`` on a buffer it cannot read (the caller falls back to rclpy).
    """
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise ValueError('not a plain CDR encapsulation')
    e = '<' if raw[1] == 1 else '>'
    u32, time_fmt, f2 = struct.Struct(e + 'I'), struct.Struct(e + 'iI'), struct.Struct(e + 'dd')
    base = 4                                            # alignment is relative to the payload start

    def header(p: int) -> tuple[int, int, str, int]:
        p = (p + 3) & ~3
        sec, nsec = time_fmt.unpack_from(raw, base + p)
        (n,) = u32.unpack_from(raw, base + p + 8)
        start = base + p + 12
        if start + n > len(raw):
            raise ValueError('string beyond the buffer')
        frame = raw[start:start + max(0, n - 1)].decode()   # length counts the NUL
        return sec, nsec, frame, p + 12 + n

    sec, nsec, frame_id, p = header(0)
    stamp_ns = sec * 1_000_000_000 + nsec
    p = (p + 3) & ~3
    (m,) = u32.unpack_from(raw, base + p)
    p += 4
    if m > max_poses:
        return stamp_ns, frame_id, m, None, None, None
    times = np.empty(m)
    xys = np.empty((m, 2))
    frames = set()
    for i in range(m):
        sec, nsec, frame, p = header(p)
        frames.add(frame)
        times[i] = sec + nsec * 1e-9                    # as from the message (bit for bit)
        p = (p + 7) & ~7                                # Point: float64 x, y, z; Quaternion: 4 float64
        xys[i] = f2.unpack_from(raw, base + p)
        p += 56
    if base + p > len(raw):
        raise ValueError('poses beyond the buffer')
    return stamp_ns, frame_id, m, frames, times, xys
