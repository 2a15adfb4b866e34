"""The simulator's ``/ffsm/markers`` (pure: message builders, no node, no DDS).

:func:`markers_msg` draws the base (CUBE), the links (LINE_STRIP), the joints (SPHERE_LIST) and
the end effector (SPHERE) in ``world`` for a configuration; :func:`markers_delete_all` clears them.
:func:`markers_cdr` gives the same message serialized (the bytes of ``serialize_message(markers_msg(...))``,
tested equal), which is what the simulator publishes: building the Python MarkerArray and having
rclpy serialize it cost ~1 ms, every ``markers_every``-th state, right after the state went out.
"""
from __future__ import annotations

import struct

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from ffsm_interfaces import topics as tp
from ffsm_interfaces.cdr import CdrWriter
from ffsm_interfaces.convert import ns_to_stamp, yaw_to_quaternion
from ffsm_model import model as fm

__all__ = ['markers_msg', 'markers_cdr', 'markers_delete_all', 'MARKER_NS', 'MARKER_IDS']


#: marker namespace and ids of the simulator's shapes (base, links, joints, end effector)
MARKER_NS = 'ffsm'
MARKER_IDS = (0, 1, 2, 3)


def markers_delete_all(stamp_ns: int) -> MarkerArray:
    """One DELETEALL marker: every marker of this publisher goes (shutdown, a state that cannot be drawn)."""
    m = Marker()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = tp.WORLD_FRAME
    m.ns = MARKER_NS
    m.action = Marker.DELETEALL
    out = MarkerArray()
    out.markers = [m]
    return out


def markers_msg(model: fm.FfsmModel, q: np.ndarray, stamp_ns: int) -> MarkerArray:
    """Base (CUBE), links (LINE_STRIP), joints (SPHERE_LIST) and end effector (SPHERE) in world.

    ``frame_locked`` is False: the shapes are given in the world frame, re-published with the state
    (they must not follow a later transform of their frame). A state that is not finite cannot be
    drawn: then the markers are deleted (DELETEALL) instead of being drawn at NaN."""
    q = np.asarray(q, dtype=float)
    if not np.all(np.isfinite(q)):
        return markers_delete_all(stamp_ns)
    stamp = ns_to_stamp(stamp_ns)
    pts = fm.joint_positions(model, q)
    out = MarkerArray()

    def marker(mid: int, kind: int, rgba: tuple[float, float, float, float]) -> Marker:
        m = Marker()
        m.header.stamp = stamp
        m.header.frame_id = tp.WORLD_FRAME
        m.ns = MARKER_NS
        m.id = mid
        m.type = kind
        m.action = Marker.ADD
        m.frame_locked = False
        m.pose.orientation.w = 1.0
        m.color.r, m.color.g, m.color.b, m.color.a = rgba
        m.lifetime = Duration(sec=0, nanosec=0)
        return m

    base = marker(MARKER_IDS[0], Marker.CUBE, (0.6, 0.6, 0.7, 0.9))
    base.pose.position.x, base.pose.position.y = float(q[0]), float(q[1])
    o = base.pose.orientation
    o.x, o.y, o.z, o.w = yaw_to_quaternion(float(q[2]))
    base.scale.x, base.scale.y, base.scale.z = model.base_size[0], model.base_size[1], 0.1
    links = marker(MARKER_IDS[1], Marker.LINE_STRIP, (0.2, 0.4, 0.9, 1.0))
    links.scale.x = 0.06
    links.points = [Point(x=float(p[0]), y=float(p[1]), z=0.0) for p in pts]
    joints = marker(MARKER_IDS[2], Marker.SPHERE_LIST, (0.1, 0.1, 0.1, 1.0))
    joints.scale.x = joints.scale.y = joints.scale.z = 0.1
    joints.points = [Point(x=float(p[0]), y=float(p[1]), z=0.0) for p in pts[:-1]]
    ee = marker(MARKER_IDS[3], Marker.SPHERE, (0.9, 0.3, 0.1, 1.0))
    ee.pose.position.x, ee.pose.position.y = float(pts[-1, 0]), float(pts[-1, 1])
    ee.scale.x = ee.scale.y = ee.scale.z = 0.12
    out.markers = [base, links, joints, ee]
    return out


_I32X3 = struct.Struct('<iii')
_F32X4 = struct.Struct('<4f')
_DURATION = struct.Struct('<iI')
_ADD, _DELETEALL = Marker.ADD, Marker.DELETEALL
_CUBE, _LINE_STRIP, _SPHERE_LIST, _SPHERE = Marker.CUBE, Marker.LINE_STRIP, Marker.SPHERE_LIST, Marker.SPHERE


def _marker_cdr(w: CdrWriter, stamp_ns: int, mid: int, kind: int, action: int,
                pose: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                scale: tuple[float, float, float] = (0.0, 0.0, 0.0),
                rgba: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                points: np.ndarray | None = None) -> None:
    """One ``visualization_msgs/Marker`` (Jazzy's fields, in order) in ``world``, namespace
    ``MARKER_NS``, zero lifetime, not frame-locked; the fields this module never sets are empty."""
    w.header(stamp_ns, tp.WORLD_FRAME)
    w.string(MARKER_NS)
    w.align(4)
    w.buf += _I32X3.pack(mid, kind, action)
    w.pose(*pose)
    w.doubles(scale)                                   # geometry_msgs/Vector3
    w.align(4)
    w.buf += _F32X4.pack(*rgba)                        # std_msgs/ColorRGBA (float32)
    w.buf += _DURATION.pack(0, 0)                      # lifetime
    w.u8(0)                                            # frame_locked
    pts = np.zeros((0, 3)) if points is None else points
    w.u32(len(pts))                                    # points (geometry_msgs/Point: 3 float64)
    w.doubles(pts.reshape(-1))
    w.u32(0)                                           # colors
    w.string('')                                       # texture_resource
    w.header(0, '')                                    # texture: sensor_msgs/CompressedImage
    w.string('')
    w.u32(0)
    w.u32(0)                                           # uv_coordinates
    w.string('')                                       # text
    w.string('')                                       # mesh_resource
    w.string('')                                       # mesh_file: visualization_msgs/MeshFile
    w.u32(0)
    w.u8(0)                                            # mesh_use_embedded_materials


def markers_cdr(model: fm.FfsmModel, q: np.ndarray, stamp_ns: int) -> bytes:
    """:func:`markers_msg` serialized (its bytes exactly, DELETEALL for a state that is not finite)."""
    q = np.asarray(q, dtype=float)
    w = CdrWriter()
    w.u32(1 if not np.all(np.isfinite(q)) else 4)
    if not np.all(np.isfinite(q)):
        _marker_cdr(w, stamp_ns, 0, 0, _DELETEALL)
        return w.bytes()
    pts = fm.joint_positions(model, q)
    pts3 = np.zeros((len(pts), 3))
    pts3[:, :2] = pts[:, :2]
    qb = tuple(float(v) for v in yaw_to_quaternion(float(q[2])))
    _marker_cdr(w, stamp_ns, MARKER_IDS[0], _CUBE, _ADD, (float(q[0]), float(q[1]), 0.0) + qb,
                (float(model.base_size[0]), float(model.base_size[1]), 0.1), (0.6, 0.6, 0.7, 0.9))
    _marker_cdr(w, stamp_ns, MARKER_IDS[1], _LINE_STRIP, _ADD, scale=(0.06, 0.0, 0.0), rgba=(0.2, 0.4, 0.9, 1.0),
                points=pts3)
    _marker_cdr(w, stamp_ns, MARKER_IDS[2], _SPHERE_LIST, _ADD, scale=(0.1, 0.1, 0.1), rgba=(0.1, 0.1, 0.1, 1.0),
                points=pts3[:-1])
    _marker_cdr(w, stamp_ns, MARKER_IDS[3], _SPHERE, _ADD, (float(pts[-1, 0]), float(pts[-1, 1]), 0.0, 0.0, 0.0, 0.0, 1.0),
                (0.12, 0.12, 0.12), (0.9, 0.3, 0.1, 1.0))
    return w.bytes()
