"""Canonical demonstrations: the expert's plan rewritten so its rows read off the prompt.

Why: the expert picks its K waypoints per opening as the cheapest chain of states along a
whole-scene A* path (geomjax.expert). Any chain that verifies will do, so the rows a model
is taught are one arbitrary choice among many: over the recipe's 320 demonstrations the
middle row of an opening sits 0.25 m (std) off the wall's centre in x and 0.28 m off the
best passage's y, with headings 0.51 rad (std) from the best one (793 openings). A 135M model trained on
them learned the blur: its middle rows land 0.24-0.39 m (median) from the passage, and the
slot leaves about 0.1 m of clearance. The same plan can be written with far less
arbitrariness, and this module does that, keeping only what verifies:

1. **Anchored x.** The expert's plan is densified with the local connector, and its rows
   are re-picked from the dense path at fixed x: the entry ``d`` before the wall, the wall's
   centre, the exit ``d`` after it (``d`` = 0.5 m, then 0.35 and 0.7 if that does not
   verify; clamped to the middle of a gap so consecutive openings never swap rows).
2. **The passage pose.** Per opening, in order, the rows are replaced by the best-heading
   passage (:func:`geomjax.baselines.openings.passage_fit`: the pose a ``compact_anchor``
   prompt prints for the opening): all K rows at that heading and y if the plan still
   verifies, else the middle row alone, else the expert's rows stay (the turns between
   openings are the expert's knowledge, and rows that carry them are kept).

Every candidate is rounded as the model writes it (``decimals``), densified and verified
in exact mode (DESIGN.md: only demonstrations whose densified trajectory verifies enter a
data set); a plan none of whose anchorings verify is returned as None and its caller keeps
the expert's own rows.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from geomjax.baselines.openings import passage_pose
from geomjax.scene import Scene

ANCHOR_DISTANCES = (0.5, 0.35, 0.7)
"""Entry/exit distances from the wall (m), tried in turn."""

DECIMALS = 2
"""Rounding of canonical rows: the compact prompts' answer precision (1 cm)."""

OPENING_FORMS = ("passage", "centre", "expert")
"""How each opening's rows came out: all K on the passage, the middle row on it, or the
expert's (anchored) rows."""


def anchor_xs(scene: Scene, distance: float) -> list[list[float]]:
    """Per opening, the K x targets, left to right: the entry, the wall's centre (odd K), the
    exit, the others evenly between them."""
    walls = [(float(o.x[0]), float(o.x[1])) for o in scene.openings]
    k = scene.waypoints_per_opening
    out = []
    for i, (x0, x1) in enumerate(walls):
        prev_hi = walls[i - 1][1] if i else -np.inf
        next_lo = walls[i + 1][0] if i + 1 < len(walls) else np.inf
        entry = max(x0 - distance, (prev_hi + x0) / 2 + 1e-3)
        exit_ = min(x1 + distance, (x1 + next_lo) / 2 - 1e-3)
        centre = (x0 + x1) / 2
        if k == 1:
            out.append([centre])
            continue
        if k % 2 == 1:  # the middle row at the centre, the others evenly on either side of it
            half = k // 2 + 1
            xs = [*np.linspace(entry, centre, half), *np.linspace(centre, exit_, half)[1:]]
        else:
            xs = list(np.linspace(entry, exit_, k))
        out.append([float(x) for x in xs])
    return out


def anchored_indices(states: np.ndarray, targets: Sequence[Sequence[float]]) -> list[int] | None:
    """Dense indices, strictly increasing and never the start or the goal, of the states
    nearest each target x in turn (None where the path leaves no room)."""
    n = len(states)
    out, lo = [], 1
    for xs in targets:
        for x in xs:
            cand = np.arange(lo, n - 1)
            if len(cand) == 0:
                return None
            j = int(cand[np.argmin(np.abs(states[cand, 0] - x))])
            out.append(j)
            lo = j + 1
    return out


def rounded(rows, decimals: int = DECIMALS) -> np.ndarray:
    """Rows as the model writes them (and ``+ 0.0``: no "-0.0" in the text)."""
    return np.round(np.asarray(rows, dtype=np.float64), decimals) + 0.0


@dataclass
class CanonicalResult:
    """A canonical plan (or None: keep the expert's rows), the anchor distance used, and
    how each opening came out (one of OPENING_FORMS each)."""

    plan: list[list[float]] | None
    distance: float | None
    forms: list[str]


class Canonicaliser:
    """Rewrites certified plans into canonical rows (module docstring), verifying each."""

    def __init__(self, densifier, kernel, distances: Sequence[float] = ANCHOR_DISTANCES,
                 decimals: int = DECIMALS) -> None:
        self.densifier, self.kernel = densifier, kernel
        self.distances, self.decimals = tuple(distances), int(decimals)

    def feasible(self, scene: Scene, plan: np.ndarray) -> bool:
        from geomjax.densify import verify_dense

        dense = self.densifier.densify(scene, np.asarray(plan, dtype=np.float64))
        return bool(verify_dense(scene, [dense], self.kernel)[0].get("feasible"))

    def canonical(self, scene: Scene, waypoints) -> CanonicalResult:
        try:
            return self._canonical(scene, np.asarray(waypoints, dtype=np.float64))
        finally:
            self.densifier.clear_cache()

    def _canonical(self, scene: Scene, plan: np.ndarray) -> CanonicalResult:
        k, n_open = scene.waypoints_per_opening, len(scene.openings)
        states = self.densifier.densify(scene, plan).states
        base, used, targets = None, None, None
        for distance in self.distances:
            targets = anchor_xs(scene, distance)
            idx = anchored_indices(states, targets)
            if idx is None:
                continue
            cand = rounded(states[idx], self.decimals)
            if self.feasible(scene, cand):
                base, used = cand, distance
                break
        if base is None:
            return CanonicalResult(None, None, ["expert"] * n_open)
        forms = []
        for i in range(n_open):
            pose = passage_pose(scene, i)
            if pose is None:
                forms.append("expert")
                continue
            y, phi = pose
            rows = slice(i * k, (i + 1) * k)
            full = base.copy()
            full[rows] = rounded([[x, y, phi] for x in targets[i]], self.decimals)
            if self.feasible(scene, full):
                base = full
                forms.append("passage")
                continue
            if k % 2 == 1:
                mid = base.copy()
                mid[i * k + k // 2] = rounded([targets[i][k // 2], y, phi], self.decimals)
                if self.feasible(scene, mid):
                    base = mid
                    forms.append("centre")
                    continue
            forms.append("expert")
        return CanonicalResult(base.tolist(), used, forms)


def count_forms(results: Sequence[CanonicalResult]) -> dict[str, int]:
    """Openings per form, and plans that kept the expert's own rows (``unanchored``)."""
    counts: Counter = Counter()
    for res in results:
        counts.update(res.forms if res.plan is not None else [])
        counts["unanchored"] += res.plan is None
    return {key: int(counts.get(key, 0)) for key in (*OPENING_FORMS, "unanchored")}


__all__ = ["ANCHOR_DISTANCES", "DECIMALS", "OPENING_FORMS", "CanonicalResult", "Canonicaliser",
           "anchor_xs", "anchored_indices", "count_forms", "passage_pose", "rounded"]
