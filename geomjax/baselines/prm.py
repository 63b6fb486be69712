"""The paper's sub-goal-decomposed PRM baseline (``prm_subgoal``).

Each opening is a sub-goal region: poses whose reference point lies just past the
opening's exit face (``region_depth`` object diameters deep along the travel axis, across
the opening's free span), any heading. The planner solves start -> region 1 -> region 2
-> ... -> goal one leg at a time: a PRM in a window around the leg (uniform samples, a
share of them inside the opening, connected to their k nearest neighbours within an SE(2)
radius, ``heading_weight`` metres per radian), Dijkstra on the roadmap, and the cheapest
reachable region pose becomes the next leg's start. Sampling grows round by round until
the leg is solved or ``max_rounds`` is spent.

The decomposition is greedy on purpose: a leg never looks at the next opening, so an exit
pose that is cheap for this opening can leave too little room to turn for the next one,
and a later leg then fails. That is the failure the paper describes for this baseline
(section "Qualitative Evaluation"), not a bug, so there is no backtracking.

Validity is the verifier's, through :class:`~geomjax.baselines.common.KernelChecker`:
states (C1, C2) and roadmap edges (interpolated at the C4 step limit, C1-C4 with the
verifier's C3 substeps) are checked in large batches on the clearance-grown scene. The
returned path is the concatenation of the edges' interpolations and is verified once more
on the true scene before ``ok`` is set.

Deterministic given the seed: the samples come from one ``numpy.random.Generator`` and
the number of rounds is fixed; the time budget only ever cuts a plan short ("timeout").
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from geomjax.baselines.common import (
    INVALID_GOAL,
    INVALID_START,
    NO_PATH,
    NOT_VERIFIED,
    TIMEOUT,
    KernelChecker,
    PlannerConfigError,
    PlanResult,
    config_from_mapping,
    longest_extent,
    planning_arrays,
    poses_valid,
    step_limits,
    straight_fallback,
    true_checker,
)
from geomjax.config import check_fields, setting
from geomjax.kernels import KernelConfig
from geomjax.scene import Scene
from geomjax.se2 import interpolate, wrap
from geomjax.se2 import interpolate_path as densify_path


@dataclass(frozen=True)
class PRMConfig:
    """Sub-goal-decomposed PRM (geomjax/baselines/prm.py), ``baselines=prm_subgoal``: plans
    start -> region of opening 1 -> ... -> goal one leg at a time, greedily (the paper's
    baseline)."""

    name: str = setting("prm_subgoal", "planner id (geomjax.baselines.make_planner)")
    seed: int = setting(0, "default sampling seed (plan(scene, seed=...) overrides it)")
    time_budget_s: float = setting(20.0,
                                   "wall-clock planning budget per scene (s); past it: reason "
                                   "\"timeout\"")
    samples_per_round: int = setting(500,
                                     "free poses sampled per round in a leg's window (invalid ones"
                                     " dropped)")
    region_samples: int = setting(80, "sub-goal region poses sampled per round (leg targets)")
    max_rounds: int = setting(6,
                              "sampling rounds per leg before the leg (and the plan) fails: \"no "
                              "path\"")
    opening_fraction: float = setting(0.35,
                                      "share of each round's free samples drawn in the opening "
                                      "(grown by half the object)")
    k_neighbors: int = setting(12, "roadmap: connect each node to its k nearest neighbours ...")
    radius: float = setting(1.5,
                            "... within this SE(2) distance (m, heading counted via "
                            "heading_weight)")
    heading_weight: float = setting(0.5, "metres per radian of heading in the SE(2) distance")
    window_margin: float = setting(1.0,
                                   "sampling window: leg start and target box grown by this many "
                                   "object diameters ...")
    window_back: float = setting(0.5,
                                 "... but reaching at most this many diameters behind the leg's "
                                 "start region (legs do not go back)")
    region_depth: tuple[float, ...] = setting((0.05, 0.6),
                                              "sub-goal region past an opening's exit face, in "
                                              "object diameters [near, far]")
    step_fraction: float = setting(0.98,
                                   "edges are interpolated at this fraction of the C4 step limits")
    clearance: float = setting(1e-4,
                               "planning margin (m) around obstacles and inside the workspace "
                               "(float32 safety)")
    fallback: str = setting("straight",
                            "when not ok: straight = the part found + a straight line to the goal;"
                            " none = no states")
    row_states: int = setting(128, "kernel batch shape: states per row ...")
    rows_per_call: int = setting(64,
                                 "... and rows per kernel call (the densifier's shape: compiled "
                                 "once for both)")

    def __post_init__(self) -> None:
        check_fields(self, "baselines", [(ok, name, None) for name, ok in {
            "time_budget_s": self.time_budget_s > 0,
            "samples_per_round": self.samples_per_round >= 1,
            "region_samples": self.region_samples >= 1,
            "max_rounds": self.max_rounds >= 1,
            "opening_fraction": 0 <= self.opening_fraction <= 1,
            "k_neighbors": self.k_neighbors >= 1,
            "radius": self.radius > 0,
            "heading_weight": self.heading_weight >= 0,
            "window_margin": self.window_margin >= 0,
            "window_back": self.window_back >= 0,
            "region_depth": (len(self.region_depth) == 2
                             and 0 <= self.region_depth[0] <= self.region_depth[1]),
            "step_fraction": 0 < self.step_fraction <= 1,
            "clearance": self.clearance >= 0,
            "fallback": self.fallback in ("straight", "none"),
            "row_states": self.row_states >= 4,
            "rows_per_call": self.rows_per_call >= 1,
        }.items()], PlannerConfigError)


@dataclass(frozen=True)
class Region:
    """A sub-goal: an axis-aligned box for the reference point (x0, x1, y0, y1)."""

    box: tuple[float, float, float, float]

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        x0, x1, y0, y1 = self.box
        return np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n),
                         rng.uniform(-math.pi, math.pi, n)], axis=1)


def travel_axes(scene: Scene) -> list[tuple[int, float]]:
    """(axis, sign) of travel through each opening: 0 = x, 1 = y; sign +1 or -1.

    The axis is the wall's: an opening whose x-interval its wall rectangles share (they
    flank it in y) is crossed along x, and the other way round. Only an opening with no
    such wall (a hand-made scene) falls back to the dominant component of (next opening's
    centre or the goal) minus (previous opening's centre or the start). The sign always
    comes from that displacement. (Zig-zag scenes, whose corridor offsets exceed their
    gaps, made the displacement rule pick the wrong axis.)
    """
    centres = [np.array([(o.x[0] + o.x[1]) / 2, (o.y[0] + o.y[1]) / 2]) for o in scene.openings]
    points = [np.asarray(scene.start[:2])] + centres + [np.asarray(scene.goal[:2])]
    out = []
    for i, opening in enumerate(scene.openings):
        d = points[i + 2] - points[i]
        axis = _wall_axis(scene, opening)
        if axis is None:
            axis = int(abs(d[1]) > abs(d[0]))
        out.append((axis, 1.0 if d[axis] >= 0 else -1.0))
    return out


def _wall_axis(scene: Scene, opening, tol: float = 1e-6) -> int | None:
    """0 if wall rectangles share the opening's x-interval and touch it in y, 1 for the
    transpose, None if neither (or both)."""
    def flanks(axis: int) -> bool:
        span, cross = (opening.x, opening.y) if axis == 0 else (opening.y, opening.x)
        for ob in scene.obstacles:
            o_span, o_cross = (ob.x, ob.y) if axis == 0 else (ob.y, ob.x)
            if (abs(o_span[0] - span[0]) <= tol and abs(o_span[1] - span[1]) <= tol
                    and (abs(o_cross[1] - cross[0]) <= tol or abs(o_cross[0] - cross[1]) <= tol)):
                return True
        return False

    along_x, along_y = flanks(0), flanks(1)
    if along_x != along_y:
        return 0 if along_x else 1
    return None


def subgoal_regions(scene: Scene, depth: tuple[float, float]) -> list[Region]:
    """The sub-goal region of every opening, in order (see the module docstring).

    Along the travel axis the region runs from ``depth[0]`` to ``depth[1]`` object
    diameters past the exit face, but never past the next opening's entry face or the
    workspace; across it, the opening's free span.
    """
    size = longest_extent(scene)
    ws = scene.workspace
    lo_ws, hi_ws = (ws.x[0], ws.y[0]), (ws.x[1], ws.y[1])
    regions = []
    axes = travel_axes(scene)
    for i, (opening, (axis, sign)) in enumerate(zip(scene.openings, axes, strict=True)):
        spans = (opening.x, opening.y)
        exit_face = spans[axis][1] if sign > 0 else spans[axis][0]
        a = exit_face + sign * depth[0] * size
        b = exit_face + sign * depth[1] * size
        if i + 1 < len(scene.openings):
            nxt = (scene.openings[i + 1].x, scene.openings[i + 1].y)[axis]
            limit = nxt[0] if sign > 0 else nxt[1]
            b = min(b, limit) if sign > 0 else max(b, limit)
        a, b = sorted((a, b))
        a, b = max(a, lo_ws[axis]), min(b, hi_ws[axis])
        across = spans[1 - axis]
        box = (a, b, across[0], across[1]) if axis == 0 else (across[0], across[1], a, b)
        regions.append(Region(box))
    return regions


class _Timeout(Exception):
    pass


class PRMSubgoalPlanner:
    """Sub-goal-decomposed PRM; ``plan(scene, seed)`` -> :class:`PlanResult`."""

    def __init__(self, cfg: Mapping | None = None, kernel_cfg: KernelConfig | None = None):
        self.cfg = config_from_mapping(PRMConfig, cfg)
        self.kernel_cfg = kernel_cfg or KernelConfig()

    # ------------------------------------------------------------------------------------

    def _checkers(self, scene: Scene) -> tuple[KernelChecker, KernelChecker]:
        c = self.cfg
        plan_chk = KernelChecker(scene, planning_arrays(scene, c.clearance), self.kernel_cfg,
                                 row_states=c.row_states, rows_per_call=c.rows_per_call)
        return plan_chk, true_checker(scene, self.kernel_cfg, plan_chk)

    def warmup(self, scene: Scene) -> float:
        """Compile the kernels for this scene's padded shape; returns the seconds spent."""
        t0 = time.perf_counter()
        self._checkers(scene)[0].warmup()
        return time.perf_counter() - t0

    def plan(self, scene: Scene, seed: int | None = None) -> PlanResult:
        """Plan start -> each opening's region -> goal, greedily, within the time budget."""
        c = self.cfg
        seed = c.seed if seed is None else int(seed)
        warm = self.warmup(scene)
        t0 = time.perf_counter()
        deadline = t0 + c.time_budget_s
        chk, exact = self._checkers(scene)
        lin, ang = step_limits(scene, c.step_fraction)
        info: dict = {"warmup_s": warm, "clearance": c.clearance, "legs": 0, "nodes": 0,
                      "edges_checked": 0, "edges_valid": 0, "rounds": 0}
        start = np.asarray(scene.start, dtype=np.float64)
        goal = np.asarray(scene.goal, dtype=np.float64)
        # Two poses: the exact NumPy test (same meaning as the kernels) saves two calls.
        ends = poses_valid(np.stack([start, goal]), exact.arrays)
        plan_ends = poses_valid(np.stack([start, goal]), chk.arrays)
        if not (plan_ends[0] and plan_ends[1]) and ends[0] and ends[1]:
            # A pose within ``clearance`` of a wall: plan on the true scene instead.
            chk, info["clearance"] = exact, 0.0
        reason = None if ends[0] else INVALID_START
        reason = reason or (None if ends[1] else INVALID_GOAL)

        rng = np.random.default_rng(seed)
        regions = subgoal_regions(scene, c.region_depth)
        windows = self._windows(scene, regions)
        poses, leg_ends = [start], []
        current = start
        try:
            if reason is None:
                for leg, region in enumerate([*regions, None]):
                    path = self._leg(scene, chk, current, region, goal, windows[leg], rng,
                                     deadline, lin, ang, info)
                    if path is None:
                        reason = f"{NO_PATH} (leg {leg + 1} of {len(regions) + 1})"
                        break
                    poses.extend(path[1:])
                    current = path[-1]
                    leg_ends.append(current)
                    info["legs"] = leg + 1
        except _Timeout:
            reason = TIMEOUT
        # Where each leg ended in its opening's region (the goal leg is not a sub-goal).
        info["subgoal_poses"] = [[float(v) for v in p] for p in leg_ends[: len(regions)]]
        info["waypoints"] = len(poses)
        checkers = {id(chk): chk, id(exact): exact}.values()
        info["kernel_calls"] = sum(k.stats.kernel_calls for k in checkers)
        info["collision_checks"] = sum(k.stats.states_checked for k in checkers)
        dense = densify_path(np.asarray(poses), lin, ang)
        if reason is None:
            if exact.path_valid(dense):
                return PlanResult(True, dense, time.perf_counter() - t0, None, info)
            return PlanResult(False, dense, time.perf_counter() - t0, NOT_VERIFIED, info)
        fallback = None
        if c.fallback == "straight" and reason not in (INVALID_START, INVALID_GOAL):
            fallback = straight_fallback(dense, scene, lin, ang)
        return PlanResult(False, fallback, time.perf_counter() - t0, reason, info)

    # ------------------------------------------------------------------------------------

    def _windows(self, scene: Scene, regions: list[Region]):
        """Sampling window (x0, x1, y0, y1) and opening box of each leg.

        The window is the leg start and the target box grown by ``window_margin``
        diameters, but it reaches at most ``window_back`` diameters behind the leg start
        along the travel axis: a leg is its own local problem and does not go back
        through the opening it has already passed (the decomposition commits to it).
        """
        c = self.cfg
        size = longest_extent(scene)
        margin = c.window_margin * size
        ws = scene.workspace
        axes = travel_axes(scene)
        out = []
        prev_box = (scene.start[0], scene.start[0], scene.start[1], scene.start[1])
        targets = [r.box for r in regions] + [(scene.goal[0],) * 2 + (scene.goal[1],) * 2]
        for leg, box in enumerate(targets):
            win = [max(ws.x[0], min(prev_box[0], box[0]) - margin),
                   min(ws.x[1], max(prev_box[1], box[1]) + margin),
                   max(ws.y[0], min(prev_box[2], box[2]) - margin),
                   min(ws.y[1], max(prev_box[3], box[3]) + margin)]
            axis, sign = axes[min(leg, len(axes) - 1)]
            back = c.window_back * size
            if sign > 0:
                win[2 * axis] = max(win[2 * axis], prev_box[2 * axis] - back)
            else:
                win[2 * axis + 1] = min(win[2 * axis + 1], prev_box[2 * axis + 1] + back)
            opening = None
            if leg < len(scene.openings):
                o = scene.openings[leg]
                half = 0.5 * size
                grown = [o.x[0], o.x[1], o.y[0], o.y[1]]
                grown[2 * axes[leg][0]] -= half
                grown[2 * axes[leg][0] + 1] += half
                opening = tuple(grown)
            out.append((tuple(win), opening))
            prev_box = box
        return out

    def _sample(self, rng, window, opening, n: int) -> np.ndarray:
        c = self.cfg
        n_open = int(round(n * c.opening_fraction)) if opening is not None else 0
        parts = []
        for box, m in ((window, n - n_open), (opening, n_open)):
            if m <= 0:
                continue
            x0, x1, y0, y1 = box
            parts.append(np.stack([rng.uniform(x0, x1, m), rng.uniform(y0, y1, m),
                                   rng.uniform(-math.pi, math.pi, m)], axis=1))
        return np.vstack(parts)

    def _leg(self, scene, chk: KernelChecker, current, region: Region | None, goal, window,
             rng, deadline, lin, ang, info) -> list[np.ndarray] | None:
        """Node poses of the cheapest roadmap path current -> region (or goal), or None."""
        c = self.cfg
        box, opening = window
        nodes = np.asarray(current, dtype=np.float64)[None]
        is_target = np.zeros(1, dtype=bool)
        if region is None:
            nodes = np.vstack([nodes, goal[None]])
            is_target = np.array([False, True])
        edges = np.zeros((0, 2), dtype=np.int64)  # valid, i < j
        costs = np.zeros(0)
        checked = np.zeros(0, dtype=np.int64)
        for _ in range(c.max_rounds):
            if time.perf_counter() > deadline:
                raise _Timeout
            info["rounds"] += 1
            fresh = [self._sample(rng, box, opening, c.samples_per_round)]
            fresh_target = [np.zeros(c.samples_per_round, dtype=bool)]
            if region is not None:
                fresh.append(region.sample(rng, c.region_samples))
                fresh_target.append(np.ones(c.region_samples, dtype=bool))
            fresh, fresh_target = np.vstack(fresh), np.concatenate(fresh_target)
            ok = chk.states_valid(fresh, deadline)
            if ok is None:
                raise _Timeout
            nodes = np.vstack([nodes, fresh[ok]])
            is_target = np.concatenate([is_target, fresh_target[ok]])
            info["nodes"] += int(ok.sum())

            pairs = self._neighbour_pairs(nodes)
            # Node indices never change once added, so (i << 32) | j keys an edge for good.
            keys = (pairs[:, 0] << 32) | pairs[:, 1]
            new = ~np.isin(keys, checked)
            pairs = pairs[new]
            if len(pairs):
                lines = [interpolate(nodes[i], nodes[j], lin, ang) for i, j in pairs]
                valid = chk.lines_valid(lines, deadline)
                if valid is None:
                    raise _Timeout
                checked = np.concatenate([checked, keys[new]])
                info["edges_checked"] += len(pairs)
                info["edges_valid"] += int(valid.sum())
                edges = np.vstack([edges, pairs[valid]])
                costs = np.concatenate([costs, self._distance(nodes[pairs[valid, 0]],
                                                              nodes[pairs[valid, 1]])])
            path = self._shortest(nodes, edges, costs, is_target)
            if path is not None:
                return [nodes[k] for k in path]
        return None

    def _distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """SE(2) distance: sqrt(dx^2 + dy^2 + (w * dphi)^2), dphi on the shorter arc."""
        w = self.cfg.heading_weight
        d = b - a
        return np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + (w * wrap(d[:, 2])) ** 2)

    def _neighbour_pairs(self, nodes: np.ndarray) -> np.ndarray:
        """(i, j), i < j, of each node's k nearest within ``radius`` (SE(2) distance).

        The k-d tree works on (x, y, w cos phi, w sin phi), whose chord distance never
        exceeds the SE(2) distance, so no neighbour within the radius is missed; the
        candidates are then filtered by the true distance.
        """
        c = self.cfg
        w = c.heading_weight
        emb = np.column_stack([nodes[:, 0], nodes[:, 1], w * np.cos(nodes[:, 2]),
                               w * np.sin(nodes[:, 2])])
        k = min(c.k_neighbors + 1, len(nodes))
        _, idx = cKDTree(emb).query(emb, k=k, distance_upper_bound=c.radius)
        idx = np.asarray(idx).reshape(len(nodes), k)
        src = np.repeat(np.arange(len(nodes)), k)
        dst = idx.reshape(-1)
        keep = (dst < len(nodes)) & (dst != src)
        src, dst = src[keep], dst[keep]
        pairs = np.unique(np.sort(np.stack([src, dst], axis=1), axis=1), axis=0)
        if len(pairs) == 0:
            return pairs.reshape(0, 2).astype(np.int64)
        near = self._distance(nodes[pairs[:, 0]], nodes[pairs[:, 1]]) <= c.radius
        return pairs[near].astype(np.int64)

    @staticmethod
    def _shortest(nodes, edges, costs, is_target) -> list[int] | None:
        """Dijkstra from node 0; the path to the cheapest reachable target, or None."""
        if len(edges) == 0 or not is_target.any():
            return None
        n = len(nodes)
        # Zero-length edges would vanish from a sparse matrix: give them a tiny cost.
        graph = coo_matrix((np.maximum(costs, 1e-12), (edges[:, 0], edges[:, 1])),
                           shape=(n, n)).tocsr()
        dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
        targets = np.flatnonzero(is_target & np.isfinite(dist))
        if len(targets) == 0:
            return None
        best = int(targets[np.argmin(dist[targets])])
        path = [best]
        while path[-1] != 0:
            path.append(int(pred[path[-1]]))
        return path[::-1]
