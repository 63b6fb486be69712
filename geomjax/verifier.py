"""Host-side verifier: scenes + trajectories in, verdicts (docs/design.md#verdict) out, in batches.

The kernels work on padded device batches; this module is the seam to Python objects and
files: it packs cases, calls :func:`geomjax.kernels.verify`, and turns codes back into
the verdict JSON that ``narrowpass verify`` writes. Files are streamed batch by batch, so
memory stays bounded whatever the input size.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from geomjax.batch import SceneArrays, bucket_pow2, bucket_size, pack_batch
from geomjax.config import config_from_mapping, setting
from geomjax.kernels import VIOLATIONS, KernelConfig, verify
from geomjax.runtime import DTYPES, require_dtype
from geomjax.scene import Scene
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
    """Verifier semantics (docs/design.md#verifier-semantics), the ``verifier`` group."""

    collision: str = setting("exact",
                             "exact: polygon/rectangle intersection; vertex: the paper's "
                             "vertex-in-rectangle test")
    substeps: int = setting(8, "S: swept-check substeps between consecutive dense states (C3)")
    cost_substeps: bool = setting(True,
                                  "also sum C_b and C_o over the C3 substeps (so R == 1 iff "
                                  "feasible)")
    batch_size: int = setting(256, "trajectories verified per kernel call by the CLI")
    dtype: str = setting("float32", "float32 or float64 (float64 enables JAX x64)")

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
    """Violation cost C(tau) weights and reward R = 1 / (1 + alpha * C)
    (docs/design.md#violation-cost-and-reward), the ``reward`` group."""

    w_b: float = setting(1.0, "weight of the boundary term C_b (C1)")
    w_o: float = setting(1.0,
                         "weight of the obstacle term C_o (C2; exact mode adds edge and corner "
                         "terms)")
    w_s: float = setting(1.0, "weight of the step-size term C_s (C4)")
    alpha: float = setting(1.0, "reward sensitivity: how fast R decays with the cost")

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


def straight_line(scene: Scene, fraction: float = 0.95) -> np.ndarray:
    """Dense start -> goal states on the straight line, each step within the C4 limits.

    The lower-bound baseline and a handy demo input: it passes through walls, so it
    shows the verifier at work.
    """
    lim = scene.limits
    return interpolate(scene.start, scene.goal, fraction * lim.max_step_lin,
                       fraction * lim.max_step_ang)
