"""True clearance (pure): the distance between the bodies of the arm (base rectangle, link
segments) and obstacle discs. The one definition of the project (issue 18): the closed loop, the
scenario checks, the campaign metrics and the avoidability check measure with it.

    body_clearances(model, q (K, 3+n), obstacles (K, m, 5)) -> (K, m, 1+n)
    true_clearance(model, q (3+n,), obstacles (m, 5)) -> float

Obstacle rows are ``x, y, vx, vy, radius`` [m, m/s]; distances in [m], negative on overlap
(the base rectangle: negative with the centre inside).
"""
from __future__ import annotations

import math

import numpy as np

from ffsm_model import model as fm
from ffsm_model.geometry import polygon_circle_distance, segment_circle_distance

__all__ = ['body_clearances', 'true_clearance']


def body_clearances(model: fm.FfsmModel, q: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """(K, m, 1+n) surface distance [m] of body b (0 = base rectangle, i = link i segment) to
    obstacle j's disc at every tick (negative: penetration). ``q`` (K, 3+n), ``obstacles`` (K, m, 5)
    at the same times."""
    q = np.asarray(q, float)
    obs = np.asarray(obstacles, float)
    K = q.shape[0]
    m = obs.shape[1] if obs.ndim == 3 else 0
    out = np.full((K, m, 1 + model.n), np.inf)
    if K == 0 or m == 0:
        return out
    pts = fm.joint_positions(model, q)                                  # (K, n+1, 2)
    corners = fm.base_corners(model, q)                                 # (K, 4, 2)
    c, r = obs[..., 0:2], obs[..., 4]
    _, dl = segment_circle_distance(pts[:, None, :-1], pts[:, None, 1:], c[:, :, None, :], r[:, :, None])
    _, db = polygon_circle_distance(corners[:, None], c, r)
    out[..., 0] = db
    out[..., 1:] = dl
    return out


def true_clearance(model: fm.FfsmModel, q: np.ndarray, obstacles: np.ndarray) -> float:
    """Smallest clearance between the links / base and the obstacle discs [m] (inf if none)."""
    obstacles = np.asarray(obstacles, float)
    if obstacles.shape[0] == 0:
        return math.inf
    return float(body_clearances(model, np.asarray(q, float)[None], obstacles[None]).min())
