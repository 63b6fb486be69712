"""Which rows of a model's answers are wrong: each row against the canonical rows of the
scene's certificate, by its role in its opening, and which rows would fix the answer.

Why: a scene fails if any one segment fails, so success alone cannot say what a model has
and has not learned. The canonical rows (:mod:`narrowpass.data.canonical`) are one feasible
answer written the way the model was taught, so the distance of each row from them, split
by role (the ``entry`` row before a wall, the ``middle`` rows through it, the ``exit`` row
after it), says which part of the task the model has learned. The swap tests then say which
part is *enough*: the model's answer with its entry and exit rows replaced by the canonical
ones (``turns_canonical``), and so on, re-verified in exact mode. If the model's own middle
rows with canonical turns verify on most scenes, the turns between openings are the gap.

``python bench/row_errors.py --scenes SCENES.jsonl --answers EVAL/LABEL/scenes.jsonl --out FILE.json
[--canonical-x exact] [--canonical-turns split]`` (the canonical rows the model was trained on)
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from geomjax.errors import UsageError
from geomjax.se2 import wrap as wrapped  # heading differences in [-pi, pi)

ROLES = ("entry", "middle", "exit")
"""A row's role in its opening's block of K rows: the first, the inner ones, the last."""

EXACT = {"x": 0.005, "y": 0.005, "phi": 0.005}
"""Within half the answers' last digit (2 decimals) of the canonical row: the same text."""

SWAPS: dict[str, tuple[str, ...]] = {
    "model": (),
    "x_canonical": ("x",),
    "entry_canonical": ("entry",),
    "exit_canonical": ("exit",),
    "turns_canonical": ("entry", "exit"),
    "middle_canonical": ("middle",),
}
"""The answers re-verified: the model's rows with these roles (or the x column) replaced by
the canonical rows'."""


def row_roles(k: int, n_openings: int) -> np.ndarray:
    """Each answer row's role: K=1 is a middle row alone; K=2 an entry and an exit."""
    if k < 1 or n_openings < 1:
        raise UsageError(f"waypoints_per_opening={k}, openings={n_openings}: both must be at least 1")
    block = ["middle"] if k == 1 else ["entry", *["middle"] * (k - 2), "exit"]
    return np.array(block * n_openings)


def row_differences(model: np.ndarray, canonical: np.ndarray) -> np.ndarray:
    """|dx|, |dy|, |dphi| (wrapped) of each row."""
    model, canonical = np.asarray(model, dtype=np.float64), np.asarray(canonical, dtype=np.float64)
    out = np.abs(model - canonical)
    out[:, 2] = np.abs(wrapped(model[:, 2] - canonical[:, 2]))
    return out


def swapped(model: np.ndarray, canonical: np.ndarray, roles: np.ndarray, what: Sequence[str]) -> np.ndarray:
    """The model's rows with the rows of roles ``what`` (or the ``x`` column) canonical."""
    out = np.array(model, dtype=np.float64)
    for part in what:
        if part == "x":
            out[:, 0] = canonical[:, 0]
        else:
            out[roles == part] = canonical[roles == part]
    return out


def summarise(diffs: Mapping[str, list[np.ndarray]]) -> dict[str, dict[str, Any]]:
    """Per role: rows, the median and 90th percentile of each difference, the share exact."""
    out = {}
    for role in ROLES:
        rows = np.concatenate(diffs[role]) if diffs[role] else np.zeros((0, 3))
        entry: dict[str, Any] = {"rows": int(len(rows))}
        for j, name in enumerate(("x", "y", "phi")):
            col = rows[:, j]
            entry[name] = ({"median": float(np.median(col)), "p90": float(np.percentile(col, 90)),
                            "exact_pct": float(100 * np.mean(col < EXACT[name]))} if len(col) else None)
        out[role] = entry
    return out


class RowErrors:
    """Compares answers with the canonical rows of each scene's certificate."""

    def __init__(self, augmenter: Any = None) -> None:
        if augmenter is None:
            from narrowpass.data.augment import Augmenter

            augmenter = Augmenter(difficulty=False)
        self.augmenter = augmenter

    def canonical_rows(self, scene: Mapping[str, Any]) -> tuple[np.ndarray, bool]:
        """The canonical rows of the certificate (or its own rows where none verify) and
        whether they are canonical."""
        cert = (scene.get("certificate") or {}).get("waypoints")
        if not cert:
            raise UsageError(f"scene {scene.get('id')!r}: no certificate.waypoints (a certified scene, "
                             "as `narrowpass demos` writes it)")
        record, result = self.augmenter.canonical({"scene": dict(scene), "waypoints": cert})
        return np.asarray(record["waypoints"], dtype=np.float64), result.plan is not None

    def analyse(self, scenes: Iterable[Mapping[str, Any]], answers: Mapping[str, Mapping[str, Any]]) -> dict:
        from geomjax.scene import parse_scene

        diffs: dict[str, list[np.ndarray]] = {r: [] for r in ROLES}
        swaps = dict.fromkeys(SWAPS, 0)
        counts = {"scenes": 0, "compared": 0, "no_answer": 0, "unparsed_or_wrong_rows": 0,
                  "certificate_not_canonical": 0}
        for scene_dict in scenes:
            counts["scenes"] += 1
            answer = answers.get(scene_dict.get("id"))
            if answer is None:
                counts["no_answer"] += 1
                continue
            canonical, is_canonical = self.canonical_rows(scene_dict)
            counts["certificate_not_canonical"] += not is_canonical
            rows = answer.get("waypoints")
            if not rows or len(rows) != len(canonical):
                counts["unparsed_or_wrong_rows"] += 1
                continue
            model = np.asarray(rows, dtype=np.float64)
            scene = parse_scene(scene_dict)
            roles = row_roles(scene.waypoints_per_opening, len(scene.openings))
            d = row_differences(model, canonical)
            for role in ROLES:
                diffs[role].append(d[roles == role])
            for name, what in SWAPS.items():
                swaps[name] += self.augmenter.verifies(scene, swapped(model, canonical, roles, what))
            counts["compared"] += 1
        n = counts["compared"]
        return {**counts, "roles": summarise(diffs),
                "feasible": {k: {"scenes": v, "pct": (100 * v / n) if n else None} for k, v in swaps.items()}}


def _jsonl(path: Path, what: str) -> list[dict]:
    if not path.is_file():
        raise UsageError(f"--{what} {path}: no such file")
    out = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as err:
            raise UsageError(f"--{what} {path}, line {i}: not JSON ({err.msg})") from None
    return out


def load_inputs(scenes_file: Path, answers_file: Path) -> tuple[list[dict], dict[str, dict]]:
    """The scenes (``demos``' eval_id.jsonl lines or bare scenes) and an eval's per-scene
    answers by scene id."""
    scenes = [rec.get("scene", rec) for rec in _jsonl(scenes_file, "scenes")]
    answers = {}
    for i, rec in enumerate(_jsonl(answers_file, "answers"), 1):
        if "scene_id" not in rec:
            raise UsageError(f"--answers {answers_file}, line {i}: no scene_id (an eval's "
                             "OUT/LABEL/scenes.jsonl)")
        answers[rec["scene_id"]] = rec
    return scenes, answers


def table(report: Mapping[str, Any]) -> str:
    """The report as Markdown: one line per role, then the swap tests."""
    lines = ["| role | rows | median dx / dy / dphi | exact x / y / phi % |", "|---|---|---|---|"]
    for role, entry in report["roles"].items():
        if not entry["rows"]:
            continue
        med = " / ".join(f"{entry[c]['median']:.3f}" for c in ("x", "y", "phi"))
        exact = " / ".join(f"{entry[c]['exact_pct']:.0f}" for c in ("x", "y", "phi"))
        lines.append(f"| {role} | {entry['rows']} | {med} | {exact} |")
    lines += ["", "| answer | feasible scenes |", "|---|---|"]
    n = report["compared"]
    for name, entry in report["feasible"].items():
        lines.append(f"| {name} | {entry['scenes']} of {n} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=Path, required=True, help="certified scenes (demos' eval_id.jsonl)")
    parser.add_argument("--answers", type=Path, required=True, help="an eval's OUT/LABEL/scenes.jsonl")
    parser.add_argument("--out", type=Path, required=True, help="report JSON (a .md table beside it)")
    from narrowpass.data.canonical import DEFAULT_TURNS, DEFAULT_X, TURN_MODES, X_MODES

    parser.add_argument("--canonical-x", default=DEFAULT_X, choices=X_MODES,
                        help="the canonical rows compared with: as `augment canonical_x=` writes them "
                             "(the data the model was trained on)")
    parser.add_argument("--canonical-turns", default=DEFAULT_TURNS, choices=TURN_MODES,
                        help="the canonical rows' turn forms: as `augment canonical_turns=` writes them")
    args = parser.parse_args(argv)
    try:
        from narrowpass.data.augment import Augmenter

        scenes, answers = load_inputs(args.scenes, args.answers)
        report = RowErrors(Augmenter(difficulty=False, canonical_x=args.canonical_x,
                                     canonical_turns=args.canonical_turns)).analyse(scenes, answers)
    except UsageError as err:
        print(f"row_errors: {err}", file=sys.stderr)
        return 2
    report = {"scenes_file": str(args.scenes), "answers_file": str(args.answers),
              "canonical_x": args.canonical_x, "canonical_turns": args.canonical_turns, **report}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(table(report) + "\n")
    print(table(report))
    return 0
