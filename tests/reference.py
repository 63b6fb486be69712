"""Loop-based NumPy/float64 reference of the trajectory verifier.

This module is the *trusted yardstick* that the fast (vectorised / JAX)
verifier kernels are property-tested against.  It is deliberately written
with plain Python ``for`` loops over states, substeps, vertices and obstacles
so that every line can be checked by eye against the specification; speed is
explicitly not a goal.  "Exact"-mode geometry is delegated to shapely so that
the reference does not share any clipping code (and therefore any bugs) with
the kernels.  A second, shapely-free implementation of the same exact
geometry (Liang-Barsky clipping, crossing-number point-in-polygon,
point-to-segment distances) is provided as ``*_explicit`` functions; the
self-test compares the two, which guards the reference itself.

Problem: a 2-D rigid polygon (body-frame vertices ``verts``, boundary order)
moves along a dense trajectory ``states`` (rows ``x, y, phi``) inside a
closed rectangular ``workspace`` ``[x0, x1, y0, y1]`` among closed
axis-aligned rectangular ``obstacles`` (rows ``[a0, a1, b0, b1]``).

Checks (per state index ``h``):

* C1 ``out_of_workspace``: some world vertex is outside the closed workspace.
* C2 ``collision``: ``vertex`` mode -- some world vertex lies in some closed
  obstacle; ``exact`` mode -- the closed polygon intersects some closed
  obstacle.
* C3 ``swept_collision`` (h >= 1): some of the ``S`` interpolated substeps
  between states h-1 and h fails C1 or C2.
* C4 ``step_size`` (h >= 1): translation norm > ``max_step_lin`` or
  ``|wrap(dphi)| > max_step_ang``.

First failure scan order: h = 0: C1, C2.  h >= 1: C4, C3, C1, C2.

Conventions fixed here (ambiguities resolved, see also the docstrings):

* All comparisons use closed sets: a vertex exactly on a face is inside an
  obstacle and inside the workspace.
* An obstacle row with ``a0 > a1`` or ``b0 > b1`` is the empty set (the
  closed-interval definition ``a0 <= px <= a1`` is then never true); it never
  collides and contributes nothing to the cost (not even corner terms).
* A degenerate obstacle (``a0 == a1`` and/or ``b0 == b1``) is a closed
  segment / point; shapely geometry for it is a LineString / Point (a
  zero-area ``box`` is not relied on).  Its 4 corner tuples are still the
  4 corners (duplicates are counted as separate corners).
* ``wrap`` is exactly ``np.mod(a + pi, 2 pi) - pi``; because of floating point
  rounding this can (very rarely) return ``+pi``; we do not "fix" that.
* Substep headings are ``phi_{h-1} + eta * wrap(phi_h - phi_{h-1})`` and are
  not wrapped again (only cos/sin of them are ever used).
* The cost is accumulated over all poses regardless of feasibility.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString, Point, Polygon, box

__all__ = [
    "RefConfig",
    "wrap",
    "world_vertices",
    "substep_poses",
    "pose_checks",
    "pose_cost",
    "step_cost",
    "step_fails",
    "reference_verify",
    # shapely-free cross-checks of the exact geometry
    "segment_rect_clip",
    "point_in_polygon_strict",
    "point_boundary_distance",
    "polygon_rect_intersects_explicit",
    "pose_cost_explicit",
    "VIOLATIONS",
]

VIOLATIONS = {
    "c1": "out_of_workspace",
    "c2": "collision",
    "c3": "swept_collision",
    "c4": "step_size",
}

_MODES = ("exact", "vertex")


@dataclass(frozen=True)
class RefConfig:
    """Verifier parameters.

    ``collision``: "exact" (polygon/rectangle intersection) or "vertex"
    (vertex-in-rectangle only).  ``substeps``: number S of interpolated
    poses per step (eta = s/(S+1), s = 1..S).  ``cost_substeps``: whether the
    substep poses also contribute C_b and C_o to the cost.  ``w_b, w_o, w_s``:
    cost weights.  ``alpha``: reward R = 1/(1 + alpha*C).
    """

    collision: str = "exact"
    substeps: int = 8
    cost_substeps: bool = True
    w_b: float = 1.0
    w_o: float = 1.0
    w_s: float = 1.0
    alpha: float = 1.0

    @classmethod
    def paper(cls) -> RefConfig:
        """Configuration of the original paper: vertex collisions, dense-state cost only."""
        return cls(collision="vertex", cost_substeps=False)


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------


def _check_mode(mode: str) -> None:
    if mode not in _MODES:
        raise ValueError(f"unknown collision mode {mode!r}; expected one of {_MODES}")


def _as_obstacles(obstacles) -> np.ndarray:
    obs = np.asarray(obstacles, dtype=np.float64)
    if obs.size == 0:
        return np.zeros((0, 4), dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != 4:
        raise ValueError(f"obstacles must have shape (M, 4), got {obs.shape}")
    return obs


def _as_verts(verts) -> np.ndarray:
    v = np.asarray(verts, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
        raise ValueError(f"verts must have shape (N>=3, 2), got {v.shape}")
    return v


def _rect_is_empty(rect) -> bool:
    """A row with a0 > a1 or b0 > b1 is the empty set under the closed-interval definition."""
    a0, a1, b0, b1 = (float(r) for r in rect)
    return a0 > a1 or b0 > b1


def _rect_geom(rect):
    """Shapely geometry of the closed rectangle [a0,a1]x[b0,b1] (non-empty rows only).

    A zero-width/height rectangle is represented as a LineString / Point so
    that shapely predicates do not depend on zero-area polygon handling.
    """
    a0, a1, b0, b1 = (float(r) for r in rect)
    if a0 < a1 and b0 < b1:
        return box(a0, b0, a1, b1)
    if a0 == a1 and b0 == b1:
        return Point(a0, b0)
    return LineString([(a0, b0), (a1, b1)])


def _rect_corners(rect):
    """The 4 corner points of the rectangle (duplicates kept for degenerate rows)."""
    a0, a1, b0, b1 = (float(r) for r in rect)
    return [(a0, b0), (a1, b0), (a1, b1), (a0, b1)]


def _point_in_closed_rect(px: float, py: float, rect) -> bool:
    a0, a1, b0, b1 = (float(r) for r in rect)
    return a0 <= px <= a1 and b0 <= py <= b1


def _world_polygon(world: np.ndarray) -> Polygon:
    return Polygon([(float(p[0]), float(p[1])) for p in world])


# ---------------------------------------------------------------------------
# kinematics
# ---------------------------------------------------------------------------


def wrap(a):
    """Wrap an angle to [-pi, pi): exactly ``np.mod(a + np.pi, 2*np.pi) - np.pi``.

    Kept literally identical to the kernels' formula so that ties such as
    ``wrap(pi) == -pi`` agree bit-for-bit.  Scalars in -> Python float out.
    """
    r = np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi
    if r.ndim == 0:
        return float(r)
    return r


def world_vertices(pose, verts) -> np.ndarray:
    """World-frame vertices p_n = R(phi) v_n + (x, y), one vertex at a time.

    px = cos*vx - sin*vy + x,  py = sin*vx + cos*vy + y.  ``phi`` is used as
    given (not wrapped).
    """
    v = _as_verts(verts)
    x, y, phi = (float(c) for c in pose)
    c = math.cos(phi)
    s = math.sin(phi)
    out = np.empty((v.shape[0], 2), dtype=np.float64)
    for n in range(v.shape[0]):
        vx = float(v[n, 0])
        vy = float(v[n, 1])
        out[n, 0] = c * vx - s * vy + x
        out[n, 1] = s * vx + c * vy + y
    return out


def substep_poses(q0, q1, S: int) -> np.ndarray:
    """The S interpolated poses strictly between q0 and q1 (eta_s = s/(S+1), s=1..S).

    Translation is linear; heading moves along the *short* way,
    phi = phi0 + eta * wrap(phi1 - phi0) (not re-wrapped).
    """
    x0, y0, p0 = (float(c) for c in q0)
    x1, y1, p1 = (float(c) for c in q1)
    dphi = wrap(p1 - p0)
    out = np.empty((int(S), 3), dtype=np.float64)
    for k in range(int(S)):
        s = k + 1
        eta = s / (S + 1)
        out[k, 0] = x0 + eta * (x1 - x0)
        out[k, 1] = y0 + eta * (y1 - y0)
        out[k, 2] = p0 + eta * dphi
    return out


# ---------------------------------------------------------------------------
# per-pose feasibility
# ---------------------------------------------------------------------------


def _c1_fails_world(world: np.ndarray, workspace) -> bool:
    x0, x1, y0, y1 = (float(w) for w in workspace)
    for n in range(world.shape[0]):
        px = float(world[n, 0])
        py = float(world[n, 1])
        if px < x0 or px > x1 or py < y0 or py > y1:
            return True
    return False


def _c2_vertex_world(world: np.ndarray, obstacles: np.ndarray) -> bool:
    for i in range(obstacles.shape[0]):
        for n in range(world.shape[0]):
            if _point_in_closed_rect(float(world[n, 0]), float(world[n, 1]), obstacles[i]):
                return True
    return False


def _c2_exact_world(world: np.ndarray, obstacles: np.ndarray) -> bool:
    if obstacles.shape[0] == 0:
        return False
    poly = _world_polygon(world)
    for i in range(obstacles.shape[0]):
        if _rect_is_empty(obstacles[i]):
            continue
        if poly.intersects(_rect_geom(obstacles[i])):
            return True
    return False


def pose_checks(pose, workspace, obstacles, verts, mode: str = "exact"):
    """(c1_fail, c2_fail) for a single pose.

    c1: some vertex outside the closed workspace.  c2: in "vertex" mode some
    vertex in some closed obstacle; in "exact" mode the closed polygon
    intersects some closed obstacle (shapely ``intersects``).
    """
    _check_mode(mode)
    obs = _as_obstacles(obstacles)
    world = world_vertices(pose, verts)
    c1 = _c1_fails_world(world, workspace)
    if mode == "vertex":
        c2 = _c2_vertex_world(world, obs)
    else:
        c2 = _c2_exact_world(world, obs)
    return bool(c1), bool(c2)


# ---------------------------------------------------------------------------
# per-pose cost
# ---------------------------------------------------------------------------


def _boundary_cost_world(world: np.ndarray, workspace) -> float:
    x0, x1, y0, y1 = (float(w) for w in workspace)
    total = 0.0
    for n in range(world.shape[0]):
        px = float(world[n, 0])
        py = float(world[n, 1])
        delta = max(0.0, x0 - px) + max(0.0, px - x1) + max(0.0, y0 - py) + max(0.0, py - y1)
        total += delta * delta
    return total


def _vertex_depth_cost_world(world: np.ndarray, obstacles: np.ndarray) -> float:
    """Sum over obstacles and vertices of (distance to the nearest face)^2 for inside vertices."""
    total = 0.0
    for i in range(obstacles.shape[0]):
        a0, a1, b0, b1 = (float(r) for r in obstacles[i])
        for n in range(world.shape[0]):
            px = float(world[n, 0])
            py = float(world[n, 1])
            if a0 <= px <= a1 and b0 <= py <= b1:
                d = min(px - a0, a1 - px, py - b0, b1 - py)
                total += d * d
    return total


def pose_cost(pose, workspace, obstacles, verts, mode: str = "exact"):
    """(C_b, C_o) for a single pose (unweighted).

    C_b = sum_n delta(p_n)^2 with delta the L1 excess outside the workspace.
    C_o = sum_{i,n} d_in^2 (vertex depth to nearest face, both modes) and, in
    "exact" mode only, + sum_{i,edges} (edge length inside O_i)^2
    + sum_{i, corners strictly inside polygon} (corner distance to polygon
    boundary)^2, all computed with shapely.
    """
    _check_mode(mode)
    obs = _as_obstacles(obstacles)
    world = world_vertices(pose, verts)
    c_b = _boundary_cost_world(world, workspace)
    c_o = _vertex_depth_cost_world(world, obs)
    if mode == "exact" and obs.shape[0] > 0:
        poly = _world_polygon(world)
        ring = poly.exterior
        N = world.shape[0]
        for i in range(obs.shape[0]):
            if _rect_is_empty(obs[i]):
                continue
            geom = _rect_geom(obs[i])
            for n in range(N):
                p = (float(world[n, 0]), float(world[n, 1]))
                q = (float(world[(n + 1) % N, 0]), float(world[(n + 1) % N, 1]))
                if p == q:
                    continue  # zero-length edge contributes 0
                length = LineString([p, q]).intersection(geom).length
                c_o += length * length
            for corner in _rect_corners(obs[i]):
                pt = Point(corner)
                if poly.contains(pt):
                    d = ring.distance(pt)
                    c_o += d * d
    return float(c_b), float(c_o)


# ---------------------------------------------------------------------------
# step checks / cost
# ---------------------------------------------------------------------------


def _step_deltas(q0, q1):
    dx = float(q1[0]) - float(q0[0])
    dy = float(q1[1]) - float(q0[1])
    dlin = math.sqrt(dx * dx + dy * dy)
    dang = abs(wrap(float(q1[2]) - float(q0[2])))
    return dlin, dang


def step_fails(q0, q1, limits) -> bool:
    """C4: ||dxy||_2 > max_step_lin or |wrap(dphi)| > max_step_ang (strict, so equality passes)."""
    dlin, dang = _step_deltas(q0, q1)
    return bool(dlin > float(limits[0]) or dang > float(limits[1]))


def step_cost(q0, q1, limits) -> float:
    """C_s = max(0, dlin - max_lin)^2 + max(0, |wrap(dphi)| - max_ang)^2."""
    dlin, dang = _step_deltas(q0, q1)
    e_lin = max(0.0, dlin - float(limits[0]))
    e_ang = max(0.0, dang - float(limits[1]))
    return float(e_lin * e_lin + e_ang * e_ang)


# ---------------------------------------------------------------------------
# whole trajectory
# ---------------------------------------------------------------------------


def reference_verify(
    workspace, obstacles, verts, limits, states, cfg: RefConfig | None = None
) -> dict:
    """Verify a dense trajectory; the loop reference for the fast kernels.

    Every check is evaluated for every index (no short-circuit) so that the
    per-check arrays ``c1..c4`` can be compared element-wise with a kernel;
    the verdict is then obtained by scanning h = 0..T-1 in the prescribed
    order (h = 0: C1, C2; h >= 1: C4, C3, C1, C2).

    Returns a dict with ``feasible``, ``violation``, ``first_fail_state``,
    ``cost``, ``reward``, boolean arrays ``c1, c2, c3, c4`` (length T,
    ``c3[0] = c4[0] = False``) and, for diagnosis, the unweighted cost sums
    ``cost_b``, ``cost_o``, ``cost_s``.  ``cfg=None`` means ``RefConfig()``.
    """
    if cfg is None:
        cfg = RefConfig()
    _check_mode(cfg.collision)
    mode = cfg.collision
    S = int(cfg.substeps)
    ws = np.asarray(workspace, dtype=np.float64).reshape(4)
    obs = _as_obstacles(obstacles)
    v = _as_verts(verts)
    lim = np.asarray(limits, dtype=np.float64).reshape(2)
    st = np.asarray(states, dtype=np.float64)
    if st.ndim != 2 or st.shape[1] != 3 or st.shape[0] < 1:
        raise ValueError(f"states must have shape (T>=1, 3), got {st.shape}")
    T = st.shape[0]

    c1 = np.zeros(T, dtype=bool)
    c2 = np.zeros(T, dtype=bool)
    c3 = np.zeros(T, dtype=bool)
    c4 = np.zeros(T, dtype=bool)
    sum_b = 0.0
    sum_o = 0.0
    sum_s = 0.0

    for h in range(T):
        f1, f2 = pose_checks(st[h], ws, obs, v, mode)
        c1[h] = f1
        c2[h] = f2
        cb, co = pose_cost(st[h], ws, obs, v, mode)
        sum_b += cb
        sum_o += co
        if h == 0:
            continue
        q0 = st[h - 1]
        q1 = st[h]
        c4[h] = step_fails(q0, q1, lim)
        sum_s += step_cost(q0, q1, lim)
        subs = substep_poses(q0, q1, S)
        swept = False
        for k in range(subs.shape[0]):
            s1, s2 = pose_checks(subs[k], ws, obs, v, mode)
            if s1 or s2:
                swept = True
            if cfg.cost_substeps:
                cb, co = pose_cost(subs[k], ws, obs, v, mode)
                sum_b += cb
                sum_o += co
        c3[h] = swept

    violation = None
    first_fail = None
    for h in range(T):
        if h == 0:
            order = (("c1", c1), ("c2", c2))
        else:
            order = (("c4", c4), ("c3", c3), ("c1", c1), ("c2", c2))
        for name, arr in order:
            if arr[h]:
                violation = VIOLATIONS[name]
                first_fail = h
                break
        if violation is not None:
            break

    cost = float(cfg.w_b * sum_b + cfg.w_o * sum_o + cfg.w_s * sum_s)
    reward = float(1.0 / (1.0 + cfg.alpha * cost))
    return {
        "feasible": violation is None,
        "violation": violation,
        "first_fail_state": first_fail,
        "cost": cost,
        "reward": reward,
        "c1": c1,
        "c2": c2,
        "c3": c3,
        "c4": c4,
        "cost_b": float(sum_b),
        "cost_o": float(sum_o),
        "cost_s": float(sum_s),
    }


# ---------------------------------------------------------------------------
# shapely-free exact geometry (cross-check of the shapely path)
# ---------------------------------------------------------------------------


def segment_rect_clip(p0, p1, rect):
    """Liang-Barsky clip of segment p0->p1 to the closed rectangle [a0,a1]x[b0,b1].

    Returns the parameter interval (t0, t1) with 0 <= t0 <= t1 <= 1 of the
    part of the segment inside the closed rectangle, or None if they are
    disjoint.  Closed intervals throughout: touching (t0 == t1) counts.
    """
    a0, a1, b0, b1 = (float(r) for r in rect)
    x0, y0 = float(p0[0]), float(p0[1])
    dx = float(p1[0]) - x0
    dy = float(p1[1]) - y0
    t0, t1 = 0.0, 1.0
    # constraint p*t <= q for: x >= a0, x <= a1, y >= b0, y <= b1
    for p, q in ((-dx, x0 - a0), (dx, a1 - x0), (-dy, y0 - b0), (dy, b1 - y0)):
        if p == 0.0:
            if q < 0.0:
                return None
            continue
        t = q / p
        if p < 0.0:
            if t > t0:
                t0 = t
        else:
            if t < t1:
                t1 = t
        if t0 > t1:
            return None
    return t0, t1


def point_in_polygon_strict(pt, world) -> bool:
    """Even-odd crossing test; meaningful for points not on the boundary.

    Callers only need strict interiority where boundary points are either
    caught by another test (collision) or contribute 0 (corner cost).
    """
    px, py = float(pt[0]), float(pt[1])
    N = len(world)
    inside = False
    for n in range(N):
        xa, ya = float(world[n][0]), float(world[n][1])
        xb, yb = float(world[(n + 1) % N][0]), float(world[(n + 1) % N][1])
        if (ya > py) != (yb > py):
            x_cross = xa + (py - ya) * (xb - xa) / (yb - ya)
            if px < x_cross:
                inside = not inside
    return inside


def _point_segment_distance(px, py, xa, ya, xb, yb) -> float:
    dx = xb - xa
    dy = yb - ya
    L2 = dx * dx + dy * dy
    if L2 == 0.0:
        return math.hypot(px - xa, py - ya)
    t = ((px - xa) * dx + (py - ya) * dy) / L2
    t = min(1.0, max(0.0, t))
    return math.hypot(px - (xa + t * dx), py - (ya + t * dy))


def point_boundary_distance(pt, world) -> float:
    """Euclidean distance from pt to the polygon boundary (min over edges)."""
    px, py = float(pt[0]), float(pt[1])
    N = len(world)
    best = math.inf
    for n in range(N):
        xa, ya = float(world[n][0]), float(world[n][1])
        xb, yb = float(world[(n + 1) % N][0]), float(world[(n + 1) % N][1])
        d = _point_segment_distance(px, py, xa, ya, xb, yb)
        if d < best:
            best = d
    return best


def polygon_rect_intersects_explicit(world, rect) -> bool:
    """Closed polygon vs closed rectangle without shapely.

    They intersect iff (a) some polygon vertex is in the rectangle, or
    (b) some polygon edge meets the rectangle (Liang-Barsky, closed), or
    (c) a rectangle corner is inside the polygon (rectangle contained in the
    polygon).  (a) is implied by (b) but kept to mirror the kernel structure.
    """
    if _rect_is_empty(rect):
        return False
    N = len(world)
    for n in range(N):
        if _point_in_closed_rect(float(world[n][0]), float(world[n][1]), rect):
            return True
    for n in range(N):
        if segment_rect_clip(world[n], world[(n + 1) % N], rect) is not None:
            return True
    for corner in _rect_corners(rect):
        if point_in_polygon_strict(corner, world):
            return True
    return False


def pose_cost_explicit(pose, workspace, obstacles, verts, mode: str = "exact"):
    """Same as :func:`pose_cost` but with the shapely-free geometry (for cross-checks)."""
    _check_mode(mode)
    obs = _as_obstacles(obstacles)
    world = world_vertices(pose, verts)
    c_b = _boundary_cost_world(world, workspace)
    c_o = _vertex_depth_cost_world(world, obs)
    if mode == "exact":
        N = world.shape[0]
        for i in range(obs.shape[0]):
            if _rect_is_empty(obs[i]):
                continue
            for n in range(N):
                p = world[n]
                q = world[(n + 1) % N]
                clip = segment_rect_clip(p, q, obs[i])
                if clip is None:
                    continue
                length = (clip[1] - clip[0]) * math.hypot(float(q[0] - p[0]), float(q[1] - p[1]))
                c_o += length * length
            for corner in _rect_corners(obs[i]):
                if point_in_polygon_strict(corner, world):
                    d = point_boundary_distance(corner, world)
                    c_o += d * d
    return float(c_b), float(c_o)
