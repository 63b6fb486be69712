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

from geomjax.batch import SceneArrays, pack_batch
from geomjax.kernels import VIOLATIONS, KernelConfig, verify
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


def kernel_config(verifier: Mapping, reward: Mapping) -> KernelConfig:
    """KernelConfig from the Hydra ``verifier`` and ``reward`` groups."""
    return KernelConfig(
        collision=str(verifier.get("collision", "exact")),
        substeps=int(verifier.get("substeps", 8)),
        cost_substeps=bool(verifier.get("cost_substeps", True)),
        w_b=float(reward.get("w_b", 1.0)),
        w_o=float(reward.get("w_o", 1.0)),
        w_s=float(reward.get("w_s", 1.0)),
        alpha=float(reward.get("alpha", 1.0)),
    )


class Verifier:
    """Verifies batches of cases; caches each scene's arrays (G answers share a scene)."""

    def __init__(self, cfg: KernelConfig | None = None, dtype: str = "float32"):
        if dtype not in ("float32", "float64"):
            raise ValueError(f"verifier.dtype must be float32 or float64, got {dtype!r}")
        if dtype == "float64":
            import jax

            jax.config.update("jax_enable_x64", True)
        self.cfg = cfg or KernelConfig()
        self.dtype = np.float32 if dtype == "float32" else np.float64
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
        batch = pack_batch([self.scene_arrays(c.scene) for c in cases],
                           [c.states for c in cases], dtype=self.dtype)
        result = verify(batch, self.cfg)
        first = np.asarray(result.first_fail_state)
        code = np.asarray(result.code)
        cost = np.asarray(result.cost, dtype=np.float64)
        rew = np.asarray(result.reward, dtype=np.float64)
        verdicts = [
            {
                "feasible": bool(code[i] == 0),
                "violation": VIOLATIONS[int(code[i])],
                "first_fail_state": int(first[i]) if code[i] else None,
                "cost": float(cost[i]),
                "reward": float(rew[i]),
            }
            for i in range(len(cases))
        ]
        for case, verdict in zip(cases, verdicts, strict=True):
            if case.segment is not None:
                fail = verdict["first_fail_state"]
                verdict["first_fail_waypoint"] = None if fail is None else int(case.segment[fail])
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


def iter_cases(path: str | Path, densifier_factory=None) -> Iterator[tuple[int, dict, Case]]:
    """(line, raw record, case) per input line of a verify JSONL file; errors name the line.

    A ``waypoints`` line is densified (geomjax.densify) into a case with a ``segment``;
    the densifier comes from ``densifier_factory()`` the first time one is needed (a
    default Densifier when no factory is given).
    """
    densifier = None
    for lineno, where, record, scene in iter_scene_records(path):
        if "states" in record:
            states = parse_states(record["states"], where)
        elif "waypoints" in record:
            waypoints = parse_waypoints(record["waypoints"], where)
            if densifier is None:
                if densifier_factory is None:
                    from geomjax.densify import Densifier

                    densifier_factory = Densifier
                densifier = densifier_factory()
            dense = densifier.densify(scene, waypoints)
            yield lineno, record, Case(scene, dense.states, dense.segment)
            continue
        else:
            raise SceneError(f"{where}: give either 'states' or 'waypoints'")
        yield lineno, record, Case(scene, states)


def verify_file(input_path: str | Path, output_path: str | Path, verifier: Verifier,
                batch_size: int = 256, progress: bool = True, densifier=None) -> int:
    """Stream ``input_path`` to verdicts in ``output_path``; returns the number written.

    ``waypoints`` lines are densified by ``densifier`` (by default a Densifier with its
    default config, checking with this verifier's kernel config and dtype), made only
    when the file holds such a line.

    On a bad line the verdicts of every earlier line are written and flushed first, so a
    failure loses nothing already done; then the SceneError propagates.
    """
    output_path = Path(output_path)
    output_path.parent.mkdir(parents=True, exist_ok=True)
    written = 0
    pending: list[tuple[dict, Case]] = []
    bar = _progress(progress)

    def densifier_factory():
        if densifier is not None:
            return densifier
        from geomjax.densify import Densifier, DensifyConfig

        dtype = "float64" if verifier.dtype == np.float64 else "float32"
        return Densifier(DensifyConfig(dtype=dtype), kernel_cfg=verifier.cfg)

    with output_path.open("w") as out:

        def flush() -> None:
            nonlocal written
            verdicts = verifier.verify([c for _, c in pending])
            for (_, case), verdict in zip(pending, verdicts, strict=True):
                out.write(json.dumps({"id": case.scene.id, **verdict}) + "\n")
            out.flush()
            written += len(pending)
            bar.update(len(pending))
            pending.clear()

        try:
            for _, record, case in iter_cases(input_path, densifier_factory):
                pending.append((record, case))
                if len(pending) >= batch_size:
                    flush()
        finally:
            if pending:
                flush()
            bar.close()
    return written


def _progress(enabled: bool):
    from tqdm import tqdm

    return tqdm(desc="verify", unit="traj", disable=not enabled)


def straight_line(scene: Scene, fraction: float = 0.95) -> np.ndarray:
    """Dense start -> goal states on the straight line, each step within the C4 limits.

    The lower-bound baseline and a handy demo input: it passes through walls, so it
    shows the verifier at work.
    """
    lim = scene.limits
    return interpolate(scene.start, scene.goal, fraction * lim.max_step_lin,
                       fraction * lim.max_step_ang)
