"""The automatic expert: whole-scene plans turned into K waypoints per opening.

docs/design.md#demonstrations: the expert plans each scene as a whole, start to goal through
every opening in one A* run on the densifier's SE(2) lattice, so the pose in which the
object leaves one opening is one from which the next can be reached. From that dense path
it extracts exactly K = ``waypoints_per_opening`` waypoints per opening (entry before the
wall, inside, exit after it; more or fewer evenly spread for other K), rounds them as they
will be written in text, and keeps them only if densifying and verifying those rounded
waypoints (exact collision mode) is feasible. Where the first extraction fails, it tries
other entry/exit distances, then a second search; a scene it cannot solve is returned with
the reason, never dropped silently.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from geomjax.config import config_from_mapping, setting
from geomjax.densify import DenseTrajectory, Densifier, straight_segment, verify_dense
from geomjax.scene import Scene
from geomjax.se2 import wrap

# Failure reasons (stable strings: the demos manifest counts them).
NO_PATH = "no path within budget"
NO_CONNECTION = "start or goal has no free lattice neighbour"
MISSES_OPENING = "path does not pass through every opening"
TOO_SHORT = "path too short to place K waypoints per opening"
NOT_FEASIBLE = "waypoints not feasible after densify"
NO_CHAIN = "no K-per-opening waypoint chain the local connector can join"


@dataclass(frozen=True)
class ExpertConfig:
    """Expert demonstrations (docs/design.md#demonstrations), the ``expert`` group: one
    whole-scene A* on the densifier's lattice, then K waypoints per opening, kept only if
    they verify feasible."""

    max_expansions: int = setting(60000, "A* expansion budget for the whole scene (start to goal)")
    heuristic_weights: tuple[float, ...] = setting((1.5, 1.0),
                                                   "weighted A* runs tried in turn (the second "
                                                   "only if the first fails)")
    entry_distances: tuple[float, ...] = setting((1.0, 0.7, 1.3, 0.45),
                                                 "entry/exit waypoint distance from the opening, "
                                                 "in object radii; tried in turn")
    opening_tolerance: float = setting(0.05,
                                       "the path's centre must come this close to every opening "
                                       "rectangle (m)")
    decimals: int = setting(4,
                            "waypoints are rounded like the text the model writes, then verified "
                            "as rounded")
    verify_collision: str = setting("exact",
                                    "collision mode of the final feasibility check "
                                    "(docs/design.md: exact)")
    dtype: str = setting("float32", "precision of the final verification")
    chain: bool = setting(True,
                          "first choose K waypoints per opening among the path's states so that "
                          "every segment is free as the local connector's straight interpolation "
                          "(a layered graph + DP); then the extractions above")
    chain_candidates: int = setting(28, "candidate path states per opening in that layered graph")
    chain_exact: bool = setting(False,
                                "false: chain segments are checked with the lattice's clearance "
                                "(rounding the waypoints cannot flip a verdict); true: against the"
                                " exact scene")

    def __post_init__(self) -> None:
        if int(self.max_expansions) != self.max_expansions or self.max_expansions < 1:
            raise ValueError(f"expert.max_expansions must be an integer >= 1, got {self.max_expansions!r}")
        if not self.heuristic_weights or any(not w >= 1.0 for w in self.heuristic_weights):
            raise ValueError(f"expert.heuristic_weights must be a non-empty list of numbers >= 1, got {self.heuristic_weights!r}")
        if not self.entry_distances or any(not d > 0 for d in self.entry_distances):
            raise ValueError(f"expert.entry_distances must be a non-empty list of numbers > 0, got {self.entry_distances!r}")
        if not self.opening_tolerance >= 0:
            raise ValueError(f"expert.opening_tolerance must be >= 0, got {self.opening_tolerance!r}")
        if int(self.decimals) != self.decimals or not 1 <= self.decimals <= 12:
            raise ValueError(f"expert.decimals must be an integer in [1, 12], got {self.decimals!r}")
        if self.verify_collision not in ("exact", "vertex"):
            raise ValueError(f"expert.verify_collision must be exact or vertex, got {self.verify_collision!r}")
        if int(self.chain_candidates) != self.chain_candidates or self.chain_candidates < 1:
            raise ValueError(f"expert.chain_candidates must be an integer >= 1, got {self.chain_candidates!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"expert.dtype must be float32 or float64, got {self.dtype!r}")

    @classmethod
    def from_cfg(cls, cfg: Mapping | None) -> ExpertConfig:
        """From a mapping (the Hydra ``expert`` group); unknown keys name themselves."""
        return config_from_mapping(cls, cfg, "expert")


@dataclass(frozen=True, eq=False)
class ExpertResult:
    """What the expert made of one scene; ``reason`` says why when ``ok`` is False."""

    ok: bool
    waypoints: np.ndarray | None
    dense: DenseTrajectory | None
    reason: str | None
    seconds: float
    expansions: int
    verdict: dict | None = None
    attempts: int = 0


def extract_indices(states: np.ndarray, scene: Scene, entry_distance: float,
                    tolerance: float) -> tuple[list[int] | None, str | None]:
    """Dense indices of K waypoints per opening, in order, or (None, reason).

    Per opening: "inside" is the state whose centre is nearest the opening rectangle
    (nearest its centre among those inside); "entry" the last state before it whose
    centre is at least ``entry_distance`` object radii from the rectangle, "exit" the first
    after it. Consecutive openings never share states: where the exit of one would pass the
    entry of the next, both move to the middle between the two "inside" states.
    """
    verts = np.asarray(scene.object.vertices, dtype=np.float64)
    radius = float(np.sqrt((verts ** 2).sum(1)).max())
    reach = entry_distance * radius
    xy = states[:, :2]
    n = len(states)
    spans = []
    lo = 1
    for rect in scene.openings:
        dx = np.maximum(np.maximum(rect.x[0] - xy[:, 0], xy[:, 0] - rect.x[1]), 0.0)
        dy = np.maximum(np.maximum(rect.y[0] - xy[:, 1], xy[:, 1] - rect.y[1]), 0.0)
        dist = np.hypot(dx, dy)
        cand = np.arange(lo, n - 1)
        if len(cand) == 0:
            return None, TOO_SHORT
        best = float(dist[cand].min())
        if best > tolerance:
            return None, MISSES_OPENING
        near = cand[dist[cand] <= best + 1e-12]
        centre = np.array([(rect.x[0] + rect.x[1]) / 2, (rect.y[0] + rect.y[1]) / 2])
        inside = int(near[np.argmin(np.hypot(*(xy[near] - centre).T))])
        before = np.flatnonzero(dist[:inside] >= reach)
        after = inside + 1 + np.flatnonzero(dist[inside + 1:] >= reach)
        entry = int(before[-1]) if len(before) else 0
        exit_ = int(after[0]) if len(after) else n - 1
        spans.append([entry, inside, exit_])
        lo = inside + 1
    for a, b in zip(spans, spans[1:], strict=False):
        if a[2] >= b[0]:
            mid = (a[1] + b[1]) // 2
            a[2] = min(a[2], mid)
            b[0] = max(b[0], mid + 1)
    k = scene.waypoints_per_opening
    out: list[int] = []
    for entry, inside, exit_ in spans:
        entry = max(entry, 1)  # waypoints are never the start or the goal themselves
        exit_ = min(exit_, n - 2)
        if not entry <= inside <= exit_:
            return None, TOO_SHORT
        if k == 1:
            picks = [inside]
        else:
            picks = [int(round(v)) for v in np.linspace(entry, exit_, k)]
            if k % 2 == 1:
                picks[k // 2] = inside
        out.extend(picks)
    if any(b <= a for a, b in zip(out, out[1:], strict=False)) or (out and out[0] < 1):
        return None, TOO_SHORT
    return out, None



def opening_spans(states: np.ndarray, scene: Scene, tolerance: float):
    """Per opening, the dense index range [lo, hi) of path states assigned to it (the
    boundaries lie midway between the states nearest consecutive openings), or None."""
    n = len(states)
    inside, lo = [], 1
    for rect in scene.openings:
        # Walls span the workspace's height: the path crosses the wall's mid-plane once at
        # least (a state-to-rectangle distance misses thin walls stepped over, and an L's
        # reference point need not lie on the body).
        xmid = (rect.x[0] + rect.x[1]) / 2
        past = lo + np.flatnonzero(states[lo:n - 1, 0] >= xmid)
        if len(past) == 0:
            return None
        inside.append(int(past[0]))
        lo = inside[-1] + 1
    bounds = [1] + [(a + b) // 2 + 1 for a, b in zip(inside, inside[1:], strict=False)] + [n - 1]
    return [(bounds[m], bounds[m + 1]) for m in range(len(inside))], inside


def chain_waypoints(states: np.ndarray, scene: Scene, densifier: Densifier,
                    candidates: int, tolerance: float, exact: bool = False):
    """K waypoints per opening chosen among the path's states so that every segment of
    [start, w1..wn, goal] is free as the straight interpolation the local connector uses.

    A layered graph: layer l holds candidate states of opening l // K (at most
    ``candidates`` per opening, evenly spread over its span, the state nearest the
    opening always among them), edges join increasing indices of consecutive layers and
    are checked in one kernel batch (lattice clearance unless ``exact``, so rounding the
    waypoints cannot flip a verdict); a DP picks the cheapest chain (length + rotation).
    Returns (dense indices or None, reason).
    """
    spans = opening_spans(states, scene, tolerance)
    if spans is None:
        return None, MISSES_OPENING
    spans, inside = spans
    k = scene.waypoints_per_opening
    cand = []
    for (lo, hi), mid in zip(spans, inside, strict=True):
        idx = np.arange(lo, hi)
        if len(idx) < k:
            return None, TOO_SHORT
        if len(idx) > candidates:
            idx = np.unique(np.r_[idx[np.round(np.linspace(0, len(idx) - 1, candidates)).astype(int)], mid])
        cand.append(idx)
    layers = [cand[m] for m in range(len(spans)) for _ in range(k)]
    n = len(states)
    pairs: dict[tuple[int, int], int] = {}

    def want(i: int, j: int) -> None:
        if (i, j) not in pairs:
            pairs[(i, j)] = len(pairs)

    for i in layers[0]:
        want(0, int(i))
    for a, b in zip(layers, layers[1:], strict=False):
        for i in a:
            for j in b[b > i]:
                want(int(i), int(j))
    for i in layers[-1]:
        want(int(i), n - 1)
    lat = densifier.lattice(scene)
    lim = scene.limits
    frac = densifier.cfg.straight_step_fraction
    keys = list(pairs)
    lines = [straight_segment(states[i], states[j], lim.max_step_lin, lim.max_step_ang, frac)
             for i, j in keys]
    checks = lat.check_polylines(lines, exact=exact)
    free = {key: bool(sf[1:].all() and st[1:-1].all())
            for key, (st, sf) in zip(keys, checks, strict=True)}
    wr = densifier.cfg.rotation_weight

    def cost(i: int, j: int) -> float:
        d = states[j] - states[i]
        return float(np.hypot(d[0], d[1]) + wr * abs(wrap(float(d[2]))))

    best = {int(i): (cost(0, int(i)), -1) for i in layers[0] if free[(0, int(i))]}
    back = [best]
    for b in layers[1:]:
        nxt: dict[int, tuple[float, int]] = {}
        for j in b:
            j = int(j)
            options = [(c + cost(i, j), i) for i, (c, _) in sorted(back[-1].items())
                       if i < j and free.get((i, j), False)]
            if options:
                nxt[j] = min(options)
        back.append(nxt)
    ends = [(c + cost(i, n - 1), i) for i, (c, _) in sorted(back[-1].items()) if free[(i, n - 1)]]
    if not ends:
        return None, NO_CHAIN
    _, i = min(ends)
    chain = [i]
    for layer in range(len(back) - 1, 0, -1):
        i = back[layer][i][1]
        chain.append(i)
    chain.reverse()
    return chain, None


class Expert:
    """Whole-scene planner + waypoint extraction on a (shared) densifier's lattice."""

    def __init__(self, cfg: ExpertConfig | None = None, densifier: Densifier | None = None):
        self.cfg = cfg or ExpertConfig()
        self.densifier = densifier or Densifier()
        self.verify_cfg = replace(self.densifier.kernel_cfg, collision=self.cfg.verify_collision)

    def plan(self, scene: Scene, heuristic_weight: float):
        """One whole-scene A* run: (dense path states or None, expansions, reason)."""
        lat = self.densifier.lattice(scene)
        start, goal = np.asarray(scene.start, np.float64), np.asarray(scene.goal, np.float64)
        src, dst = lat.connections([(start, True), (goal, False)])
        if not src or not dst:
            return None, 0, NO_CONNECTION
        window = (0, lat.nx - 1, 0, lat.ny - 1)
        result = lat.search(src, dst, goal, window, self.cfg.max_expansions, heuristic_weight)
        if result.path is None:
            return None, result.expansions, NO_PATH
        return np.vstack([start, lat.poses(result.path), goal]), result.expansions, None

    def solve(self, scene: Scene) -> ExpertResult:
        """Plan, extract, densify and verify; the first feasible extraction wins."""
        t0 = time.perf_counter()
        expansions, attempts = 0, 0
        reason = None
        for weight in self.cfg.heuristic_weights:
            path, used, why = self.plan(scene, weight)
            expansions += used
            if path is None:
                reason = reason if reason == NOT_FEASIBLE else why
                continue
            candidates, seen = [], set()
            if self.cfg.chain:
                idx, why = chain_waypoints(path, scene, self.densifier, self.cfg.chain_candidates,
                                           self.cfg.opening_tolerance, self.cfg.chain_exact)
                if idx is None:
                    reason = reason if reason == NOT_FEASIBLE else why
                else:
                    wps = np.round(path[idx], self.cfg.decimals) + 0.0
                    seen.add(wps.tobytes())
                    candidates.append(wps)
            for dist in self.cfg.entry_distances:
                idx, why = extract_indices(path, scene, dist, self.cfg.opening_tolerance)
                if idx is None:
                    # The chain's reason (if it failed) says more than the extraction's.
                    reason = reason if reason in (NOT_FEASIBLE, NO_CHAIN) else why
                    continue
                wps = np.round(path[idx], self.cfg.decimals) + 0.0  # + 0.0: no -0.0 in JSON
                key = wps.tobytes()
                if key not in seen:
                    seen.add(key)
                    candidates.append(wps)
            if not candidates:
                continue
            # The first extraction usually works; the alternatives go as one batch after it.
            for group in (candidates[:1], candidates[1:]):
                if not group:
                    continue
                denses = self.densifier.densify_many(scene, group)
                verdicts = verify_dense(scene, denses, self.verify_cfg, dtype=self.cfg.dtype)
                attempts += len(group)
                expansions += sum(d.expansions for d in denses)
                for wps, dense, verdict in zip(group, denses, verdicts, strict=True):
                    if verdict["feasible"]:
                        return ExpertResult(True, wps, dense, None, time.perf_counter() - t0,
                                            expansions, verdict, attempts)
            reason = NOT_FEASIBLE
        return ExpertResult(False, None, None, reason or NO_PATH, time.perf_counter() - t0,
                            expansions, None, attempts)
