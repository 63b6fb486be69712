"""Host-side verifier: scenes + trajectories in, DESIGN.md verdicts out, in batches.

The kernels work on padded device batches; this module is the seam to Python objects and
files: it packs cases, calls :func:`geomjax.kernels.verify`, and turns codes back into
the verdict JSON that ``narrowpass verify`` writes. Files are streamed batch by batch, so
memory stays bounded whatever the input size.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geomjax.batch import SceneArrays, bucket_pow2, bucket_size, pack_batch
from geomjax.config import config_from_mapping
from geomjax.kernels import VIOLATIONS, KernelConfig, verify
from geomjax.runtime import DTYPES, require_dtype
from geomjax.scene import Scene, SceneError, iter_jsonl, parse_scene
from geomjax.se2 import interpolate


@dataclass(frozen=True)
class Case:
    """One trajectory to verify against its scene.

    ``segment`` is set for densified waypoint inputs: segment[h] indexes the waypoint of
    P = [start, w1..wn, goal] that ends the segment holding state h (geomjax.densify);
    the verdict then also names ``first_fail_waypoint``.
    """

    scene: Scene
    states: np.ndarray  # (T, 3)
    segment: np.ndarray | None = None  # (T,) int, only for waypoint inputs


@dataclass(frozen=True)
class VerifierConfig:
    """The ``verifier`` group (conf/verifier/default.yaml documents every field)."""

    collision: str = "exact"
    substeps: int = 8
    cost_substeps: bool = True
    batch_size: int = 256
    dtype: str = "float32"

    def __post_init__(self) -> None:
        if self.collision not in ("exact", "vertex"):
            raise ValueError(f"verifier.collision must be exact or vertex, got {self.collision!r}")
        if self.substeps < 0:
            raise ValueError(f"verifier.substeps must be >= 0, got {self.substeps!r}")
        if self.batch_size < 1:
            raise ValueError(f"verifier.batch_size must be >= 1, got {self.batch_size!r}")
        if self.dtype not in DTYPES:
            raise ValueError(f"verifier.dtype must be float32 or float64, got {self.dtype!r}")

    @classmethod
    def from_cfg(cls, cfg: Mapping | None) -> VerifierConfig:
        return cfg if isinstance(cfg, cls) else config_from_mapping(cls, cfg, "verifier")


@dataclass(frozen=True)
class RewardConfig:
    """The ``reward`` group: cost weights and alpha of R = 1 / (1 + alpha C)."""

    w_b: float = 1.0
    w_o: float = 1.0
    w_s: float = 1.0
    alpha: float = 1.0

    @classmethod
    def from_cfg(cls, cfg: Mapping | None) -> RewardConfig:
        return cfg if isinstance(cfg, cls) else config_from_mapping(cls, cfg, "reward")


def kernel_config(verifier: Mapping | VerifierConfig | None,
                  reward: Mapping | RewardConfig | None) -> KernelConfig:
    """KernelConfig from the ``verifier`` and ``reward`` groups (mappings or dataclasses)."""
    v, r = VerifierConfig.from_cfg(verifier), RewardConfig.from_cfg(reward)
    return KernelConfig(collision=v.collision, substeps=v.substeps, cost_substeps=v.cost_substeps,
                        w_b=r.w_b, w_o=r.w_o, w_s=r.w_s, alpha=r.alpha)


class Verifier:
    """Verifies batches of cases in one kernel call; caches each scene's arrays.

    Batches are padded to few fixed shapes (at least ``pad_verts`` vertices,
    ``pad_obstacles`` rectangles and a power-of-two state count of at least
    ``min_states``): padding never changes a verdict, and a stream of plans of different
    scenes compiles a handful of programs per process. ``kernel_calls`` counts the calls
    (tests hold "one group, one call" with it).
    """

    def __init__(self, cfg: KernelConfig | None = None, dtype: str = "float32",
                 pad_verts: int = 12, pad_obstacles: int = 8, min_states: int = 128):
        self.cfg = cfg or KernelConfig()
        self.dtype_name = require_dtype(dtype)
        self.dtype = np.float32 if dtype == "float32" else np.float64
        self.pad_verts, self.pad_obstacles, self.min_states = pad_verts, pad_obstacles, min_states
        self.kernel_calls = 0
        self._arrays: dict[str, SceneArrays] = {}

    def scene_arrays(self, scene: Scene) -> SceneArrays:
        key = scene.to_json()
        arrays = self._arrays.get(key)
        if arrays is None:
            if len(self._arrays) > 4096:
                self._arrays.clear()
            arrays = self._arrays[key] = SceneArrays.from_scene(scene)
        return arrays

    def verify(self, cases: Sequence[Case]) -> list[dict]:
        """Verdicts, in order: feasible, violation, first_fail_state, cost, reward.

        Cases with a ``segment`` (densified waypoints) also get ``first_fail_waypoint``.
        """
        if not cases:
            return []
        arrays = [self.scene_arrays(c.scene) for c in cases]
        longest = max(len(c.states) for c in cases)
        batch = pack_batch(
            arrays, [c.states for c in cases], dtype=self.dtype,
            pad_states=bucket_pow2(longest, self.min_states),
            pad_verts=max(self.pad_verts, bucket_size(max(len(a.verts) for a in arrays), 4)),
            pad_obstacles=max(self.pad_obstacles,
                              bucket_size(max(len(a.obstacles) for a in arrays))))
        self.kernel_calls += 1
        result = verify(batch, self.cfg)
        first = np.asarray(result.first_fail_state)
        code = np.asarray(result.code)
        cost = np.asarray(result.cost, dtype=np.float64)
        rew = np.asarray(result.reward, dtype=np.float64)
        verdicts = []
        for i, case in enumerate(cases):
            failed = int(code[i]) != 0
            verdict = {
                "feasible": not failed,
                "violation": VIOLATIONS[int(code[i])],
                "first_fail_state": int(first[i]) if failed else None,
                "cost": float(cost[i]),
                "reward": float(rew[i]),
            }
            if case.segment is not None:
                fail = verdict["first_fail_state"]
                verdict["first_fail_waypoint"] = None if fail is None else int(case.segment[fail])
            verdicts.append(verdict)
        return verdicts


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
    from geomjax.scoring import PlanInput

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


def straight_line(scene: Scene, fraction: float = 0.95) -> np.ndarray:
    """Dense start -> goal states on the straight line, each step within the C4 limits.

    The lower-bound baseline and a handy demo input: it passes through walls, so it
    shows the verifier at work.
    """
    lim = scene.limits
    return interpolate(scene.start, scene.goal, fraction * lim.max_step_lin,
                       fraction * lim.max_step_ang)
