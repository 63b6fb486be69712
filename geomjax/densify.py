"""The densifier: P = [start, w1..wn, goal] into dense states that obey C4.

docs/densifier.md: each segment P[k] -> P[k+1] is planned on an SE(2) lattice
(geomjax.lattice) inside a search window with an expansion budget; a segment with no
path falls back to straight interpolation at the step limit, so the failure shows in
verification (and costs reward) rather than vanishing. Every waypoint appears exactly,
as given, among the dense states, and each dense state records the segment it belongs to,
which is how a verdict names its ``first_fail_waypoint``.

Before searching, every segment's straight interpolation is checked (all segments of all
plans in one kernel batch): where it is free it is the shortest answer and no search is
needed. The rest go to A* from the exact start waypoint, over the lattice, into the exact
end waypoint; the first and last steps are checked against the true scene.

Per-scene work (the lattice's pose occupancy and the edges searches have checked) lives
in an LRU cache keyed by the scene's JSON, shared across calls. It is a pure function of
the scene, so a warm cache changes speed, never results.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from geomjax.densify_config import DensifyConfig, LatticeConfig, LatticeFields  # noqa: F401 - their home
from geomjax.kernels import KernelConfig
from geomjax.lattice import LatticeTooLarge, SceneLattice
from geomjax.runtime import require_dtype
from geomjax.scene import Scene
from geomjax.se2 import interpolate


@dataclass(frozen=True, eq=False)
class DenseTrajectory:
    """Dense states through P = [start, w1..wn, goal] and where each one came from.

    segment[h] is the index into P of the waypoint that ends the segment holding state h
    (state 0, the start, gets 0); waypoint_index[k] is the dense index of P[k]; fallback[k]
    says segment k -> k+1 found no path and is straight interpolation; method[k] is
    "straight", "lattice" or "fallback"; reason[k] says why a fallback happened.
    """

    states: np.ndarray
    segment: np.ndarray
    fallback: np.ndarray
    expansions: int
    waypoint_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    method: tuple[str, ...] = ()
    reason: tuple[str | None, ...] = ()

    def first_fail_waypoint(self, first_fail_state: int | None) -> int | None:
        """The waypoint (index into P) ending the segment that holds a failing state."""
        if first_fail_state is None or first_fail_state < 0:
            return None
        return int(self.segment[int(first_fail_state)])


def straight_segment(a: np.ndarray, b: np.ndarray, max_lin: float, max_ang: float,
                     fraction: float) -> np.ndarray:
    """States a .. b on the straight interpolation, steps at ``fraction`` of the C4 limits."""
    return interpolate(a, b, fraction * max_lin, fraction * max_ang)


def _as_waypoints(waypoints) -> np.ndarray:
    arr = np.asarray(waypoints, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"waypoints must be an (n, 3) array of [x, y, phi], got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError("waypoints hold a non-finite number")
    return arr


@dataclass
class _Segment:
    a: np.ndarray
    b: np.ndarray
    states: np.ndarray | None = None
    method: str = ""
    reason: str | None = None
    expansions: int = 0


class Densifier:
    """Plans P = [start, *waypoints, goal] segment by segment; caches per-scene lattices."""

    def __init__(self, cfg: DensifyConfig | None = None, kernel_cfg: KernelConfig | None = None):
        self.cfg = cfg or DensifyConfig()
        self.kernel_cfg = kernel_cfg or KernelConfig()
        require_dtype(self.cfg.dtype)  # float64 needs JAX x64: geomjax.runtime switches it on
        self.lattice_cfg = self.cfg.lattice()
        self._cache: OrderedDict[str, SceneLattice] = OrderedDict()

    def lattice(self, scene: Scene) -> SceneLattice:
        """The scene's lattice, built on first use and kept (LRU, cfg.cache_scenes)."""
        key = scene.to_json()
        lat = self._cache.get(key)
        if lat is None:
            lat = SceneLattice(scene, self.lattice_cfg, self.kernel_cfg)
            self._cache[key] = lat
            while len(self._cache) > self.cfg.cache_scenes:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return lat

    def clear_cache(self) -> None:
        self._cache.clear()

    def densify(self, scene: Scene, waypoints: np.ndarray) -> DenseTrajectory:
        """Dense trajectory through start, ``waypoints`` (n, 3) and goal."""
        return self.densify_many(scene, [waypoints])[0]

    def densify_many(self, scene: Scene, waypoint_sets: Sequence[np.ndarray], *,
                     to_goal: bool = True) -> list[DenseTrajectory]:
        """Densify several plans of one scene (the G completions of a prompt) together.

        Results equal those of :meth:`densify` plan by plan; batching only shares kernel
        calls (and identical segments are planned once). ``to_goal=False`` densifies a
        partial plan, start -> the waypoints so far, without the segment to the goal: every
        segment is planned on its own, so a prefix's states are exactly the first segments of
        any plan that continues it (guided decoding checks prefixes this way).
        """
        plans = [_as_waypoints(w) for w in waypoint_sets]
        start, goal = np.asarray(scene.start, np.float64), np.asarray(scene.goal, np.float64)
        if not to_goal and any(len(w) == 0 for w in plans):
            raise ValueError("a partial plan (to_goal=False) needs at least one waypoint")
        points = [np.vstack([start, w, goal]) if to_goal else np.vstack([start, w]) for w in plans]
        segments: dict[bytes, _Segment] = {}
        for pts in points:
            for k in range(len(pts) - 1):
                key = pts[k].tobytes() + pts[k + 1].tobytes()
                if key not in segments:
                    segments[key] = _Segment(pts[k].copy(), pts[k + 1].copy())
        self._plan(scene, list(segments.values()))
        out = []
        for pts in points:
            segs = [segments[pts[k].tobytes() + pts[k + 1].tobytes()] for k in range(len(pts) - 1)]
            out.append(_assemble(pts, segs))
        return out

    # ------------------------------------------------------------------------------------

    def _plan(self, scene: Scene, segs: list[_Segment]) -> None:
        lin, ang = scene.limits.max_step_lin, scene.limits.max_step_ang
        frac = self.cfg.straight_step_fraction
        lines = [straight_segment(s.a, s.b, lin, ang, frac) for s in segs]
        try:
            lat = self.lattice(scene) if segs else None
        except LatticeTooLarge as err:
            for n, seg in enumerate(segs):
                seg.states, seg.method, seg.reason = lines[n], "fallback", str(err)
            return
        todo = list(range(len(segs)))
        if self.cfg.straight_first and segs:
            checks = lat.check_polylines(lines, exact=True)
            todo = []
            for n, (state_free, step_free) in enumerate(checks):
                # The end states are the waypoints themselves: whether they collide is the
                # verifier's verdict on the waypoint, not something a path can change.
                if step_free[1:].all() and state_free[1:-1].all():
                    segs[n].states, segs[n].method = lines[n], "straight"
                else:
                    todo.append(n)
        if todo and self.cfg.max_expansions > 0:
            requests = []
            for n in todo:
                requests += [(segs[n].a, True), (segs[n].b, False)]
            conns = lat.connections(requests)
            for q, n in enumerate(todo):
                seg = segs[n]
                window = lat.window(np.stack([seg.a, seg.b]), self.cfg.window_margin)
                result = lat.search(conns[2 * q], conns[2 * q + 1], seg.b, window,
                                    self.cfg.max_expansions, self.cfg.heuristic_weight)
                seg.expansions = result.expansions
                if result.path is not None:
                    seg.states = _join(seg.a, lat.poses(result.path), seg.b)
                    seg.method = "lattice"
                else:
                    seg.reason = result.reason
        elif todo:
            for n in todo:
                segs[n].reason = "search disabled (max_expansions=0)"
        for n, seg in enumerate(segs):
            if seg.states is None:
                seg.states, seg.method = lines[n], "fallback"
                seg.reason = seg.reason or "straight interpolation not free"


def _join(a: np.ndarray, mid: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a, lattice poses, b; a pose equal to its neighbour (a zero step) is dropped."""
    parts = [a[None]]
    for pose in mid:
        if not np.array_equal(pose, parts[-1][0]):
            parts.append(pose[None])
    if np.array_equal(parts[-1][0], b) and len(parts) > 1:
        parts.pop()
    parts.append(b[None])
    return np.concatenate(parts)


def _assemble(points: np.ndarray, segs: list[_Segment]) -> DenseTrajectory:
    states = [points[0][None]]
    segment = [np.zeros(1, np.int64)]
    index = [0]
    count = 1
    for k, seg in enumerate(segs):
        part = seg.states[1:]
        states.append(part)
        segment.append(np.full(len(part), k + 1, np.int64))
        count += len(part)
        index.append(count - 1)
    return DenseTrajectory(
        states=np.concatenate(states),
        segment=np.concatenate(segment),
        fallback=np.array([s.method == "fallback" for s in segs], dtype=bool),
        expansions=int(sum(s.expansions for s in segs)),
        waypoint_index=np.asarray(index, np.int64),
        method=tuple(s.method for s in segs),
        reason=tuple(s.reason if s.method == "fallback" else None for s in segs),
    )


# ----------------------------------------------------------------------------------------
# Verification of dense trajectories


def verify_dense(scene: Scene, denses: Sequence[DenseTrajectory | np.ndarray],
                 kernel_cfg: KernelConfig | None = None, dtype: str = "float32") -> list[dict]:
    """Verdicts of dense trajectories of one scene, in one kernel call (the Verifier's).

    A DenseTrajectory's verdict also carries ``first_fail_waypoint``. Kept for the
    densifier's own producers (expert, benchmarks); consumers of answers use
    :mod:`geomjax.scoring`.
    """
    from geomjax.verifier import Case, Verifier

    cases = [Case(scene, d.states, d.segment) if isinstance(d, DenseTrajectory)
             else Case(scene, np.asarray(d)) for d in denses]
    return Verifier(kernel_cfg, dtype=dtype).verify(cases)
