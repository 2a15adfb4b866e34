"""The obstacle node's ``/obstacles/markers`` (pure: message builders, no node, no DDS).

:func:`markers` draws one SPHERE per obstacle and deletes the ones that vanished;
:class:`ObstacleMarkers` remembers which ids the last array drew, so the next one deletes exactly
the obstacles that are gone.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np
from visualization_msgs.msg import Marker, MarkerArray

from ffsm_interfaces.convert import ns_to_stamp

__all__ = ['markers', 'ObstacleMarkers', 'MARKER_NS']

#: marker namespace of the obstacles (marker id = obstacle id)
MARKER_NS = 'obstacles'


def markers(stamp_ns: int, frame_id: str, states: np.ndarray, ids: Iterable[int],
            gone: Iterable[int] = ()) -> MarkerArray:
    """One SPHERE per obstacle (``states`` (m, 5) rows ``(x, y, vx, vy, r)`` [m, m/s]; scale = the
    diameter), namespace ``obstacles``, marker id = obstacle id, ``frame_locked`` False (world-frame
    positions, re-published); a DELETE for every id in ``gone`` (obstacles drawn before that are not
    in this message: they vanished), first."""
    arr = MarkerArray()
    for i in sorted(int(g) for g in gone):
        m = Marker()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = frame_id
        m.ns = MARKER_NS
        m.id = i
        m.action = Marker.DELETE
        arr.markers.append(m)
    for s, i in zip(states, ids):
        m = Marker()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.header.frame_id = frame_id
        m.ns = MARKER_NS
        m.id = int(i)
        m.type = Marker.SPHERE
        m.action = Marker.ADD
        m.frame_locked = False
        m.pose.position.x = float(s[0])
        m.pose.position.y = float(s[1])
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 2.0 * float(s[4])
        m.color.r, m.color.g, m.color.b, m.color.a = 0.9, 0.3, 0.1, 0.8
        arr.markers.append(m)
    return arr


class ObstacleMarkers:
    """Successive marker arrays of one publisher: each deletes the ids the previous one drew that
    are not drawn any more."""

    def __init__(self) -> None:
        self.drawn: set[int] = set()

    def update(self, stamp_ns: int, frame_id: str, states: np.ndarray, ids: Iterable[int]) -> MarkerArray:
        ids = [int(i) for i in ids]
        now = set(ids)
        arr = markers(stamp_ns, frame_id, states, ids, self.drawn - now)
        self.drawn = now
        return arr
