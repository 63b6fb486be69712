"""Exact host-side polygon geometry: segment intersection, polygon vs closed rectangle.

The scene schema (simple-polygon check), the generator (start and goal poses clear of
walls) and the difficulty measures share these; they implement the same closed-set
semantics as the verifier's ``exact`` mode (touching counts as meeting).
"""

from __future__ import annotations

import numpy as np


def _orient(a, b, c) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _on_segment(a, b, p) -> bool:
    return min(a[0], b[0]) <= p[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])


def segments_intersect(a, b, c, d) -> bool:
    """Closed segments ab and cd share a point (touching counts)."""
    o1, o2, o3, o4 = _orient(a, b, c), _orient(a, b, d), _orient(c, d, a), _orient(c, d, b)
    if ((o1 > 0) != (o2 > 0)) and ((o3 > 0) != (o4 > 0)) and o1 and o2 and o3 and o4:
        return True
    return (
        (o1 == 0 and _on_segment(a, b, c))
        or (o2 == 0 and _on_segment(a, b, d))
        or (o3 == 0 and _on_segment(c, d, a))
        or (o4 == 0 and _on_segment(c, d, b))
    )


def point_in_polygon(point, pts: np.ndarray) -> bool:
    """Even-odd rule; a point on the boundary may go either way (callers test edges first)."""
    cx, cy = point
    inside = False
    n = len(pts)
    for i in range(n):
        (xa, ya), (xb, yb) = pts[i], pts[(i + 1) % n]
        if (ya > cy) != (yb > cy) and cx < xa + (cy - ya) * (xb - xa) / (yb - ya):
            inside = not inside
    return inside


def polygon_meets_rect(pts: np.ndarray, rect: tuple[float, float, float, float]) -> bool:
    """Closed polygon (world vertices, boundary order) meets closed rectangle (x0, x1, y0, y1).

    A vertex in the rectangle, an edge crossing one of its sides, or the rectangle wholly
    inside the polygon: the verifier's ``exact`` collision test.
    """
    x0, x1, y0, y1 = rect
    if np.any((pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)):
        return True
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    n = len(pts)
    for i in range(n):
        a, b = pts[i], pts[(i + 1) % n]
        for j in range(4):
            if segments_intersect(a, b, corners[j], corners[(j + 1) % 4]):
                return True
    return point_in_polygon(corners[0], pts)
