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
   verify; clamped to the middle of a gap so consecutive openings never swap rows). Each row
   is the dense state nearest its anchor (``x="nearest"``: its x is the path's, up to a
   lattice step off the anchor), or, with ``x="exact"``, the path's pose *at* the anchor x
   (y and heading interpolated between the two states around it; tried at ``d`` = 0.5 m
   first, then as ``nearest``): every anchored row's x is then the anchor itself, a number
   a prompt can print (``compact_rows``) instead of one the model must guess.
2. **The passage pose.** Per opening, in order, the rows are replaced by the best-heading
   passage (:func:`geomjax.baselines.openings.passage_fit`: the pose a ``compact_anchor``
   prompt prints for the opening): all K rows at that heading and y if the plan still
   verifies, else the middle row alone, else the expert's rows stay (the turns between
   openings are the expert's knowledge, and rows that carry them are kept). With
   ``turns="split"``, two more forms are tried between "all K" and "the middle row alone":
   the entry half with the middle row (``entry``), then the middle row with the exit half
   (``exit``). Why: a model trained on ``x="exact"`` rows gets the passage rows right and the
   expert's turn rows wrong (``bench/results/row_errors_rows_x.json``: entry y exact in 21%
   of rows, the share of openings written all on the passage), so every turn row that can be
   the passage pose is one fewer number the model must guess.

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

from geomjax.baselines.openings import ANCHOR_DISTANCE, anchor_xs, passage_pose
from geomjax.errors import UsageError
from geomjax.scene import Scene
from geomjax.se2 import wrap

ANCHOR_DISTANCES = (ANCHOR_DISTANCE, 0.35, 0.7)
"""Entry/exit distances from the wall (m), tried in turn."""

DECIMALS = 2
"""Rounding of canonical rows: the compact prompts' answer precision (1 cm)."""

X_MODES = ("nearest", "exact")
"""How anchored rows take their x: the nearest dense state's, or the anchor's exactly."""

OPENING_FORMS = ("passage", "entry", "exit", "centre", "expert")
"""How each opening's rows came out: all K on the passage, the entry half and the middle row
on it, the middle row and the exit half on it (those two with ``turns="split"`` only), the
middle row on it, or the expert's (anchored) rows."""

TURN_MODES = ("joint", "split")
"""Which passage forms are tried: all K or the middle row (joint), or also each half (split)."""

DEFAULT_X, DEFAULT_TURNS = X_MODES[0], TURN_MODES[0]
"""The modes every command defaults to, and the ones a manifest from before the settings
existed was written with: the single source for the Python defaults (the YAML defaults of
``augment``, ``selftrain`` and ``pipeline`` are checked against them by a test)."""


def check_modes(x: str, turns: str) -> None:
    """One-line errors naming the setting (``canonical_x`` / ``canonical_turns``) at fault."""
    if x not in X_MODES:
        raise UsageError(f"canonical_x={x!r}: one of {', '.join(X_MODES)}")
    if turns not in TURN_MODES:
        raise UsageError(f"canonical_turns={turns!r}: one of {', '.join(TURN_MODES)}")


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


def poses_at(states: np.ndarray, idx: Sequence[int], targets: Sequence[Sequence[float]]) -> np.ndarray:
    """The dense path's pose at each target x exactly: y and the heading (the shorter way
    round) interpolated between the states around it, next to the anchored index; where no
    neighbouring segment spans the target, the anchored state itself."""
    states = np.asarray(states, dtype=np.float64)
    flat = [float(x) for xs in targets for x in xs]
    out = states[list(idx)].copy()
    for row, (j, x) in enumerate(zip(idx, flat, strict=True)):
        for a, b in ((j - 1, j), (j, j + 1)):
            if a < 0 or b >= len(states):
                continue
            xa, xb = states[a, 0], states[b, 0]
            if xa == xb or not min(xa, xb) <= x <= max(xa, xb):
                continue
            f = (x - xa) / (xb - xa)
            phi = wrap(states[a, 2] + f * wrap(states[b, 2] - states[a, 2]))
            out[row] = [x, states[a, 1] + f * (states[b, 1] - states[a, 1]), phi]
            break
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
    x: str | None = None  # how the anchored rows took their x (one of X_MODES)


class Canonicaliser:
    """Rewrites certified plans into canonical rows (module docstring), verifying each."""

    def __init__(self, densifier, kernel, distances: Sequence[float] = ANCHOR_DISTANCES,
                 decimals: int = DECIMALS, x: str = DEFAULT_X, turns: str = DEFAULT_TURNS) -> None:
        check_modes(x, turns)
        self.densifier, self.kernel = densifier, kernel
        self.distances, self.decimals, self.x, self.turns = tuple(distances), int(decimals), x, turns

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
        n_open = len(scene.openings)
        states = self.densifier.densify(scene, plan).states
        base, used, used_x, targets = None, None, None, None
        tries = [(d, "nearest") for d in self.distances]
        if self.x == "exact":  # the first distance at the anchors exactly, then as before
            tries.insert(0, (self.distances[0], "exact"))
        for distance, mode in tries:
            targets = anchor_xs(scene, distance)
            idx = anchored_indices(states, targets)
            if idx is None:
                continue
            rows = poses_at(states, idx, targets) if mode == "exact" else states[idx]
            cand = rounded(rows, self.decimals)
            if self.feasible(scene, cand):
                base, used, used_x = cand, distance, mode
                break
        if base is None:
            return CanonicalResult(None, None, ["expert"] * n_open)
        forms = []
        for i in range(n_open):
            pose = passage_pose(scene, i)
            if pose is None:
                forms.append("expert")
                continue
            base, form = self._on_passage(scene, base, i, targets[i], pose)
            forms.append(form)
        return CanonicalResult(base.tolist(), used, forms, used_x)

    def _on_passage(self, scene: Scene, base: np.ndarray, i: int, xs: Sequence[float],
                    pose: tuple[float, float]) -> tuple[np.ndarray, str]:
        """Opening ``i``'s rows put on the passage pose, the most rows that still verify first."""
        k = scene.waypoints_per_opening
        y, phi = pose
        tries = [("passage", range(k))]
        if k % 2 == 1:
            if self.turns == "split" and k > 1:
                tries += [("entry", range(k // 2 + 1)), ("exit", range(k // 2, k))]
            tries.append(("centre", [k // 2]))
        for form, rows in tries:
            cand = base.copy()
            for r in rows:
                cand[i * k + r] = rounded([xs[r], y, phi], self.decimals)
            if self.feasible(scene, cand):
                return cand, form
        return base, "expert"


def count_forms(results: Sequence[CanonicalResult]) -> dict[str, int]:
    """Openings per form, and plans that kept the expert's own rows (``unanchored``)."""
    counts: Counter = Counter()
    for res in results:
        counts.update(res.forms if res.plan is not None else [])
        counts["unanchored"] += res.plan is None
    return {key: int(counts.get(key, 0)) for key in (*OPENING_FORMS, "unanchored")}


__all__ = ["ANCHOR_DISTANCES", "DECIMALS", "DEFAULT_TURNS", "DEFAULT_X", "OPENING_FORMS", "TURN_MODES", "X_MODES", "CanonicalResult", "Canonicaliser",
           "anchor_xs", "anchored_indices", "check_modes", "count_forms", "passage_pose", "poses_at", "rounded"]
