"""The JSONL plan files of ``narrowpass verify`` and ``narrowpass densify``: reading them
line by line with errors that name file:line:field, and scoring them in batches into an
output file that loses nothing already written when a later line is bad."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from geomjax.scene import Scene, SceneError, iter_jsonl, parse_scene
from geomjax.scoring import PlanInput


def parse_states(value: object, where: str, field: str = "states") -> np.ndarray:
    """A (T, 3) float array from JSON, or SceneError naming the row at fault."""
    if not isinstance(value, list) or not value:
        raise SceneError(f"{where}: field '{field}' must be a non-empty list of [x, y, phi]")
    for k, row in enumerate(value):
        if (not isinstance(row, list) or len(row) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in row)):
            raise SceneError(f"{where}: field '{field}[{k}]' must be [x, y, phi] numbers, got {row!r}")
        if not all(math.isfinite(v) for v in row):
            raise SceneError(f"{where}: field '{field}[{k}]' holds a non-finite number: {row!r}")
    return np.asarray(value, dtype=np.float64)


def parse_waypoints(value: object, where: str, field: str = "waypoints") -> np.ndarray:
    """An (n, 3) float array from JSON (n may be 0: P = [start, goal]), or SceneError."""
    if isinstance(value, list) and not value:
        return np.zeros((0, 3))
    return parse_states(value, where, field)


def iter_scene_records(path: str | Path) -> Iterator[tuple[int, str, dict, Scene]]:
    """(line, "file:line", record, scene) per line of a ``{"scene": ..., ...}`` JSONL file.

    The shared front of ``verify`` and ``densify`` inputs; SceneError names file:line:field.
    """
    for lineno, record in iter_jsonl(path):
        where = f"{path}:{lineno}"
        if not isinstance(record, dict):
            raise SceneError(f"{where}: each line must be a JSON object")
        if "scene" not in record:
            raise SceneError(f"{where}: missing field 'scene'")
        yield lineno, where, record, parse_scene(record["scene"], where, prefix="scene.")


def iter_plans(path: str | Path) -> Iterator[tuple[int, dict, Scene, object]]:
    """(line, raw record, scene, PlanInput) per line of a verify/densify JSONL file.

    A ``states`` line is verified as given, a ``waypoints`` line is densified first; errors
    are SceneErrors naming file:line and the field.
    """
    yield from _iter_plans(path, ("states", "waypoints"))


def _iter_plans(path, kinds: tuple[str, ...]):
    for lineno, where, record, scene in iter_scene_records(path):
        if "states" in record and "states" in kinds:
            plan = PlanInput(states=parse_states(record["states"], where))
        elif "waypoints" in record and "waypoints" in kinds:
            plan = PlanInput(waypoints=parse_waypoints(record["waypoints"], where))
        elif kinds == ("waypoints",):
            raise SceneError(f"{where}: missing field 'waypoints' (a list of [x, y, phi])")
        else:
            raise SceneError(f"{where}: give either 'states' or 'waypoints'")
        yield lineno, record, scene, plan


def stream_scored(input_path: str | Path, output_path: str | Path, scorer, to_record,
                  batch_size: int = 256, progress: bool = True, desc: str = "verify",
                  kinds: tuple[str, ...] = ("states", "waypoints")) -> int:
    """Score ``input_path`` in batches with ``scorer`` (a PlanScorer) and write one JSON
    line per input line, ``to_record(scene, raw record, PlanScore)``; returns the count.

    Each batch is one ``score_groups`` call (plans of one scene densified together, one
    kernel call). On a bad line the results of every earlier line are written and
    flushed first, so a failure loses nothing already done; then the SceneError propagates.
    """
    output_path = Path(output_path)
    output_path.parent.mkdir(parents=True, exist_ok=True)
    written = 0
    pending: list[tuple[dict, Scene, object]] = []
    bar = _progress(progress, desc)
    with output_path.open("w") as out:

        def flush() -> None:
            nonlocal written
            groups: dict[str, tuple[Scene, list[int]]] = {}
            for k, (_, scene, _) in enumerate(pending):
                groups.setdefault(scene.to_json(), (scene, []))[1].append(k)
            order = list(groups.values())
            scored = scorer.score_groups([(scene, [pending[k][2] for k in idx]) for scene, idx in order])
            results: list = [None] * len(pending)
            for (_, idx), group in zip(order, scored, strict=True):
                for k, score in zip(idx, group, strict=True):
                    results[k] = score
            for (record, scene, _), score in zip(pending, results, strict=True):
                out.write(json.dumps(to_record(scene, record, score)) + "\n")
            out.flush()
            written += len(pending)
            bar.update(len(pending))
            pending.clear()

        try:
            for _, record, scene, plan in _iter_plans(input_path, kinds):
                pending.append((record, scene, plan))
                if len(pending) >= batch_size:
                    flush()
        finally:
            if pending:
                flush()
            bar.close()
    return written


def verify_file(input_path: str | Path, output_path: str | Path, scorer,
                batch_size: int = 256, progress: bool = True) -> int:
    """``narrowpass verify``: one verdict line (``{"id", **verdict}``) per input line."""
    return stream_scored(input_path, output_path, scorer,
                         lambda scene, record, score: {"id": scene.id, **score.verdict},
                         batch_size=batch_size, progress=progress)


def _progress(enabled: bool, desc: str = "verify"):
    from tqdm import tqdm

    return tqdm(desc=desc, unit="plan", disable=not enabled)
