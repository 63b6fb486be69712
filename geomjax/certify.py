"""Scene certificates: a scene is kept only if the whole-scene expert solves it.

:class:`Certifier` wraps an :class:`~geomjax.expert.Expert` (on the configured densifier,
``densify=local`` by default) and returns, for a scene it solves, the certificate stored
in the scene's ``certificate`` field::

    {"waypoints": [[x, y, phi], ...],     # K per opening, rounded as written in text
     "densify": "local",                  # the densifier they verify feasible under
     "dense_states": 143,                 # plan length in dense states ...
     "plan_length": 9.81,                 # ... and in metres travelled
     "expert_expansions": 2310,           # the expert's work (deterministic)
     "difficulty": {...}}                 # geomjax.difficulty.scene_difficulty

Verification is exact mode (the expert's ``verify_collision``). Everything in it is a pure
function of the scene and the config, so a certified scene file is byte-identical for any
worker count; the expert's wall-clock time is reported beside it (``seconds``), never
written into the scene.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from geomjax.scene import Scene


class Certifier:
    """``certify(scene) -> (certificate or None, reason)``; keeps the last timings."""

    def __init__(self, expert, densify_name: str = "local", difficulty: bool = True):
        self.expert = expert
        self.densify_name = densify_name
        self.difficulty = difficulty
        self.seconds: list[float] = []  # expert time per call (kept and rejected scenes)
        self.kept_seconds: list[float] = []
        self.rejected: dict[str, int] = {}  # layouts the expert could not solve, by reason

    @classmethod
    def from_cfg(cls, densify: Mapping | None, expert: Mapping | None, kernel=None,
                 densify_name: str = "local", difficulty: bool = True) -> Certifier:
        from geomjax.densify import Densifier, DensifyConfig
        from geomjax.expert import Expert, ExpertConfig
        from geomjax.kernels import KernelConfig

        densifier = Densifier(DensifyConfig.from_cfg(densify), kernel or KernelConfig())
        return cls(Expert(ExpertConfig.from_cfg(expert), densifier), densify_name, difficulty)

    def __call__(self, scene: Scene) -> tuple[dict | None, str | None]:
        t0 = time.perf_counter()
        result = self.expert.solve(scene)
        self.expert.densifier.clear_cache()  # each scene is seen once: keep memory flat
        seconds = time.perf_counter() - t0
        self.seconds.append(seconds)
        if not result.ok:
            self.rejected[result.reason] = self.rejected.get(result.reason, 0) + 1
            return None, result.reason
        self.kept_seconds.append(seconds)
        states = result.dense.states
        length = float(np.hypot(*np.diff(states[:, :2], axis=0).T).sum())
        cert = {
            "waypoints": result.waypoints.tolist(),
            "densify": self.densify_name,
            "dense_states": int(len(states)),
            "plan_length": round(length, 4),
            "expert_expansions": int(result.expansions),
        }
        if self.difficulty:
            from geomjax.difficulty import scene_difficulty

            cert["difficulty"] = scene_difficulty(scene)
        return cert, None


def reverify(scene: Scene, densifier=None, kernel=None) -> dict:
    """Densify the scene's certificate waypoints and verify them (exact mode): the verdict."""
    from dataclasses import replace

    from geomjax.densify import Densifier, verify_dense
    from geomjax.kernels import KernelConfig

    if scene.certificate is None:
        raise ValueError(f"scene {scene.id}: no certificate")
    densifier = densifier or Densifier()
    kernel = replace(kernel or KernelConfig(), collision="exact")
    dense = densifier.densify(scene, np.asarray(scene.certificate["waypoints"], dtype=np.float64))
    return verify_dense(scene, [dense], kernel)[0]
