"""Planar distance helpers for the velocity dampers (pure numpy, vectorised over leading batch dims).

Nearest points between a point (an obstacle centre) and a link segment or the convex base polygon;
the distance to a circular obstacle of radius ``r`` is the point distance minus ``r``.
"""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ['nearest_point_on_segment', 'segment_point_distance', 'nearest_point_on_convex_polygon',
           'point_in_convex_polygon', 'segment_circle_distance', 'polygon_circle_distance', 'paper_circle']


def nearest_point_on_segment(a: Any, b: Any, p: Any) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point to ``p`` on the segment ``a``-``b``.

    Parameters
    ----------
    a, b : (..., 2) segment end points [m]; p : (..., 2) query point [m] (all broadcast).

    Returns
    -------
    point : (..., 2) nearest point [m]
    s : (...) its parameter in [0, 1] (``point = a + s (b - a)``); 0 for a degenerate segment.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    p = np.asarray(p, dtype=float)
    ab = b - a
    den = np.einsum('...k,...k->...', ab, ab)
    num = np.einsum('...k,...k->...', p - a, ab)
    safe = np.where(den > 0, den, 1.0)
    s = np.clip(np.where(den > 0, num / safe, 0.0), 0.0, 1.0)
    return a + s[..., None] * ab, s


def segment_point_distance(a: Any, b: Any, p: Any) -> np.ndarray:
    """Euclidean distance from ``p`` to the segment ``a``-``b``, (...) [m]."""
    pt, _ = nearest_point_on_segment(a, b, p)
    return np.linalg.norm(np.asarray(p, dtype=float) - pt, axis=-1)


def point_in_convex_polygon(vertices: Any, p: Any) -> np.ndarray:
    """True where ``p`` is inside or on the convex polygon (vertices (..., k, 2), counter-clockwise)."""
    v = np.asarray(vertices, dtype=float)
    p = np.asarray(p, dtype=float)
    e = np.roll(v, -1, axis=-2) - v                                   # (..., k, 2)
    w = p[..., None, :] - v
    cross = e[..., 0] * w[..., 1] - e[..., 1] * w[..., 0]
    return np.all(cross >= 0, axis=-1)


def nearest_point_on_convex_polygon(vertices: Any, p: Any) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point to ``p`` on the boundary of a convex polygon and the signed distance.

    Parameters
    ----------
    vertices : (..., k, 2) counter-clockwise [m] (e.g. ``ffsm_model.model.base_corners``).
    p : (..., 2) [m].

    Returns
    -------
    point : (..., 2) nearest boundary point [m]
    signed_distance : (...) [m], negative when ``p`` is inside the polygon.
    """
    v = np.asarray(vertices, dtype=float)
    p = np.asarray(p, dtype=float)
    a = v
    b = np.roll(v, -1, axis=-2)
    pts, _ = nearest_point_on_segment(a, b, p[..., None, :])           # (..., k, 2)
    d = np.linalg.norm(p[..., None, :] - pts, axis=-1)                 # (..., k)
    idx = np.argmin(d, axis=-1)
    point = np.take_along_axis(pts, idx[..., None, None], axis=-2)[..., 0, :]
    dist = np.take_along_axis(d, idx[..., None], axis=-1)[..., 0]
    inside = point_in_convex_polygon(v, p)
    return point, np.where(inside, -dist, dist)


def segment_circle_distance(a: Any, b: Any, centre: Any, radius: Any) -> tuple[np.ndarray, np.ndarray]:
    """Clearance between a segment and a circle: ``(nearest point on the segment (..., 2),
    distance - radius (...))`` [m] (negative when they overlap)."""
    pt, _ = nearest_point_on_segment(a, b, centre)
    return pt, np.linalg.norm(np.asarray(centre, dtype=float) - pt, axis=-1) - np.asarray(radius, dtype=float)


def polygon_circle_distance(vertices: Any, centre: Any, radius: Any) -> tuple[np.ndarray, np.ndarray]:
    """Clearance between a convex polygon and a circle: ``(nearest boundary point (..., 2),
    signed distance - radius (...))`` [m]."""
    pt, sd = nearest_point_on_convex_polygon(vertices, centre)
    return pt, sd - np.asarray(radius, dtype=float)


def paper_circle(t: Any) -> np.ndarray:
    """The paper's reference ``x = cos t, y = sin t`` [m]; t (...) -> (..., 2). The one definition
    (the closed loop, the bench and the IPOPT peer track it; the leader's ``circle`` trajectory with
    its defaults is the same curve)."""
    t = np.asarray(t, float)
    return np.stack([np.cos(t), np.sin(t)], axis=-1)
