"""Mirror augmentation of certified demonstrations: more scene variety at no expert cost.

A demonstration is a scene and a plan that verifies. Reflecting both across a workspace
axis gives another scene of the same family with a plan that is, in exact arithmetic,
feasible too: every body point moves with the reflection, so clearances are preserved.
Three reflections keep the motion's direction (start on the left, goal on the right):

* ``y``: y -> y0 + y1 - y, phi -> -phi; the body is reflected in its own frame (v_y -> -v_y).
* ``x``: x -> x0 + x1 - x, phi -> pi - phi, the body reflected likewise, and the plan run
  backwards (start and goal swap, the waypoints reverse), so it still goes left to right
  and each opening's K rows are again approach ... exit.
* ``xy``: both: a half-turn of the scene (phi -> phi + pi, the body unchanged), backwards.

The reflected waypoints are rounded as the expert rounds (4 decimals) and no longer sit on
the lattice the local connector repairs on, so "in exact arithmetic" is not enough: every
mirrored demonstration is densified with the run's connector and verified in exact mode,
and only those that verify feasible are written (DESIGN.md: only demonstrations whose
densified trajectory verifies enter a data set). Rejected ones are counted per transform.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from geomjax.errors import UsageError
from narrowpass.data.canonical import DEFAULT_TURNS, DEFAULT_X

TRANSFORMS = ("y", "x", "xy")
DECIMALS = 4


def _wrap(angle: float) -> float:
    """Into [-pi, pi): the range the expert writes."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def mirror_pose(pose: Sequence[float], transform: str, workspace: Mapping[str, Sequence[float]]) -> list[float]:
    """One pose (x, y, phi) under ``transform`` (no rounding)."""
    (x0, x1), (y0, y1) = workspace["x"], workspace["y"]
    x, y, phi = (float(v) for v in pose)
    if "y" in transform:
        y, phi = y0 + y1 - y, -phi
    if "x" in transform:
        x, phi = x0 + x1 - x, math.pi - phi
    return [x, y, _wrap(phi)]


def mirror_vertices(vertices: Sequence[Sequence[float]], transform: str) -> list[list[float]]:
    """The body polygon under ``transform``: reflected (v_y -> -v_y, boundary order reversed
    to keep its orientation) for ``y`` and ``x``, unchanged for ``xy`` (a half-turn)."""
    verts = [[float(a), float(b)] for a, b in vertices]
    if transform == "xy":
        return verts
    return [[a, -b] for a, b in verts][::-1]


def _rect(rect: Mapping[str, Sequence[float]], transform: str, workspace) -> dict:
    (x0, x1), (y0, y1) = workspace["x"], workspace["y"]
    out = dict(rect)
    if "y" in transform:
        out["y"] = [y0 + y1 - rect["y"][1], y0 + y1 - rect["y"][0]]
    if "x" in transform:
        out["x"] = [x0 + x1 - rect["x"][1], x0 + x1 - rect["x"][0]]
    return out


def _round(values: Iterable[float]) -> list[float]:
    return [round(float(v), DECIMALS) + 0.0 for v in values]  # + 0.0: no "-0.0" in the text


def mirror_scene(scene: Mapping[str, Any], waypoints: Sequence[Sequence[float]],
                 transform: str) -> tuple[dict, list[list[float]]]:
    """The scene dict and the plan under ``transform`` (see the module docstring); the scene
    keeps its fields but its ``certificate`` (the caller writes a new one), and its id gains
    ``-m<transform>``."""
    if transform not in TRANSFORMS:
        raise UsageError(f"transform {transform!r}: one of {', '.join(TRANSFORMS)}")
    ws = scene["workspace"]
    out = {k: v for k, v in json.loads(json.dumps(scene)).items() if k != "certificate"}
    out["id"] = f"{scene['id']}-m{transform}"
    out["obstacles"] = [{**r, "x": _round(r["x"]), "y": _round(r["y"])}
                        for r in (_rect(r, transform, ws) for r in scene["obstacles"])]
    openings = [{**r, "x": _round(r["x"]), "y": _round(r["y"])}
                for r in (_rect(r, transform, ws) for r in scene["openings"])]
    out["openings"] = sorted(openings, key=lambda r: r["x"][0]) if "x" in transform else openings
    out["object"] = {**scene["object"], "vertices": [_round(v) for v in
                                                     mirror_vertices(scene["object"]["vertices"], transform)]}
    start = _round(mirror_pose(scene["start"], transform, ws))
    goal = _round(mirror_pose(scene["goal"], transform, ws))
    plan = [_round(mirror_pose(w, transform, ws)) for w in waypoints]
    if "x" in transform:  # run backwards: still left to right
        start, goal, plan = goal, start, plan[::-1]
    out["start"], out["goal"] = start, goal
    return out, plan


class Augmenter:
    """Mirrors demonstrations and keeps those the run's connector and verifier accept."""

    def __init__(self, densify: Mapping | None = None, kernel: Any = None, difficulty: bool = True,
                 canonical_x: str = DEFAULT_X, canonical_turns: str = DEFAULT_TURNS):
        from dataclasses import replace

        from geomjax.densify import Densifier, DensifyConfig
        from geomjax.kernels import KernelConfig

        cfg = DensifyConfig.from_cfg(densify) if densify else DensifyConfig.local()
        self.kernel = replace(kernel or KernelConfig(), collision="exact")
        self.densifier = Densifier(cfg, self.kernel)
        self.difficulty = difficulty
        self.canonical_x, self.canonical_turns = canonical_x, canonical_turns
        self._canonicaliser = None

    def certify(self, scene_dict: dict, plan: list[list[float]], source: Mapping) -> tuple[dict | None, str | None]:
        """The record of a mirrored demonstration, or (None, the verdict's violation)."""
        from geomjax.densify import verify_dense
        from geomjax.scene import parse_scene

        scene = parse_scene(scene_dict)
        dense = self.densifier.densify(scene, np.asarray(plan, dtype=np.float64))
        verdict = verify_dense(scene, [dense], self.kernel)[0]
        self.densifier.clear_cache()
        if not verdict.get("feasible"):
            return None, str(verdict.get("violation") or "infeasible")
        states = dense.states
        old = dict(source["scene"].get("certificate") or {})
        cert = {"waypoints": plan, "densify": old.get("densify", "local"), "dense_states": int(len(states)),
                "plan_length": round(float(np.hypot(*np.diff(states[:, :2], axis=0).T).sum()), 4),
                "expert_expansions": old.get("expert_expansions")}
        if self.difficulty:
            from geomjax.difficulty import scene_difficulty

            cert["difficulty"] = scene_difficulty(scene)
        record = {"scene": {**scene_dict, "certificate": cert}, "waypoints": plan,
                  "expert": {**(source.get("expert") or {}), "dense_states": int(len(states))},
                  "augmented": {"from": source["scene"]["id"], "transform": scene_dict["id"].rsplit("-m", 1)[1]}}
        return record, None

    def _rewriter(self):
        """The canonical-rows rewriter on this augmenter's connector and verifier (built once)."""
        from narrowpass.data.canonical import Canonicaliser

        if self._canonicaliser is None:
            self._canonicaliser = Canonicaliser(self.densifier, self.kernel, x=self.canonical_x,
                                                turns=self.canonical_turns)
        return self._canonicaliser

    def verifies(self, scene: Any, rows: Any) -> bool:
        """Whether ``rows`` (waypoints of a parsed scene) densify and verify, exactly as a
        canonical candidate is checked."""
        try:
            return self._rewriter().feasible(scene, np.asarray(rows, dtype=np.float64))
        finally:
            self.densifier.clear_cache()

    def canonical(self, record: Mapping) -> tuple[dict, Any]:
        """``record`` with canonical rows where they verify (its own rows otherwise), and the
        :class:`~narrowpass.data.canonical.CanonicalResult`."""
        from geomjax.scene import parse_scene

        res = self._rewriter().canonical(parse_scene(record["scene"]), record["waypoints"])
        if res.plan is None:
            return dict(record), res
        return {**record, "waypoints": res.plan,
                "canonical": {"distance": res.distance, "x": res.x, "turns": self.canonical_turns,
                              "openings": res.forms}}, res

    def mirrored(self, record: Mapping, transforms: Sequence[str]) -> tuple[list[dict], Counter]:
        """The feasible mirrors of one demonstration, and the rejections by transform/reason."""
        if "scene" not in record or "waypoints" not in record:
            raise UsageError("a demonstration line needs 'scene' and 'waypoints' (narrowpass demos' train.jsonl)")
        kept: list[dict] = []
        rejected: Counter = Counter()
        for transform in transforms:
            scene_dict, plan = mirror_scene(record["scene"], record["waypoints"], transform)
            rec, reason = self.certify(scene_dict, plan, record)
            if rec is None:
                rejected[f"{transform}:{reason}"] += 1
            else:
                kept.append(rec)
        return kept, rejected


def augment_file(data: Path, out: Path, transforms: Sequence[str], *, densify: Mapping | None = None,
                 limit: int | None = None, progress: bool = False, canonical: bool = False,
                 canonical_x: str = DEFAULT_X, canonical_turns: str = DEFAULT_TURNS) -> dict:
    """``out/train.jsonl``: every demonstration of ``data`` followed by its feasible mirrors;
    ``out/manifest.json``: the counts. ``canonical``: every demonstration written (mirrors
    included) is first rewritten into canonical rows where those verify
    (:mod:`narrowpass.data.canonical`; ``canonical_x``: how anchored rows take their x;
    ``canonical_turns``: whether each turn half may go on the passage alone), and
    keeps its own rows where not. Written to a
    temporary file and renamed at the end, so an interrupted run leaves nothing half-written."""
    from narrowpass.data.jsonl import iter_scene_records

    bad = [t for t in transforms if t not in TRANSFORMS]
    if bad or not (transforms or canonical):
        raise UsageError(f"transforms={list(transforms)}: a list of {', '.join(TRANSFORMS)}, "
                         "non-empty unless canonical=true")
    from narrowpass.data.canonical import check_modes

    check_modes(canonical_x, canonical_turns)  # before the output folder exists
    if not data.is_file():
        raise UsageError(f"data={data}: no such file (a narrowpass demos train.jsonl)")
    records = []
    for _, where, record, _scene in iter_scene_records(data):  # a bad line: file:line:field
        if "waypoints" not in record:
            raise UsageError(f"{where}: missing field 'waypoints' (a narrowpass demos train.jsonl line)")
        records.append(record)
        if limit is not None and len(records) >= limit:
            break
    out.mkdir(parents=True, exist_ok=True)
    aug = Augmenter(densify, canonical_x=canonical_x, canonical_turns=canonical_turns)
    rejected: Counter = Counter()
    kept = 0
    tmp = out / "train.jsonl.tmp"
    from tqdm import tqdm

    results = []
    with tmp.open("w") as handle:
        for record in tqdm(records, desc="augment", disable=not progress):
            mirrors, rej = aug.mirrored(record, transforms) if transforms else ([], Counter())
            rejected.update(rej)
            kept += len(mirrors)
            for rec in [record, *mirrors]:
                if canonical:
                    rec, res = aug.canonical(rec)
                    results.append(res)
                handle.write(json.dumps(rec) + "\n")
    tmp.replace(out / "train.jsonl")
    manifest = {"source": str(data), "transforms": list(transforms), "canonical": bool(canonical),
                "demonstrations": len(records), "mirrors_kept": kept,
                "mirrors_rejected": dict(sorted(rejected.items())), "train": len(records) + kept}
    if canonical:
        from narrowpass.data.canonical import count_forms

        manifest["canonical_x"] = canonical_x
        manifest["canonical_turns"] = canonical_turns
        manifest["canonical_openings"] = count_forms(results)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


__all__ = ["TRANSFORMS", "Augmenter", "augment_file", "mirror_pose", "mirror_scene", "mirror_vertices"]
