"""The simulator's ``/ffsm/markers`` (pure: message builders, no node, no DDS).

:func:`markers_msg` draws the base (CUBE), the links (LINE_STRIP), the joints (SPHERE_LIST) and
the end effector (SPHERE) in ``world`` for a configuration; :func:`markers_delete_all` clears them.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from ffsm_interfaces import topics as tp
from ffsm_interfaces.convert import ns_to_stamp, yaw_to_quaternion
from ffsm_model import model as fm

__all__ = ['markers_msg', 'markers_delete_all', 'MARKER_NS', 'MARKER_IDS']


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
