"""GRPO rollout workers: sample G completions per prompt, score them, hand back groups.

* :mod:`rollout_workers.types`: the learner/worker contract (tasks, groups, weights).
* :mod:`lmpolicy.sampling`: the decode loop (per-task random streams, log-probs).
* :mod:`rollout_workers.worker`: :class:`WorkerSpec` and :class:`RolloutWorker`.
* :mod:`rollout_workers.ray_session`: starting or joining Ray (:class:`RayConfig`).
* :mod:`rollout_workers.pool`: :class:`RayRolloutPool` and :class:`LocalRolloutPool`.

Names are imported lazily, so ``import rollout_workers.types`` (the contract) pulls in
neither torch nor Ray.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "AdapterWeights": "types", "RolloutGroup": "types", "RolloutSource": "types",
    "RolloutTask": "types", "tensors_digest": "types",
    "RolloutWorker": "worker", "WorkerSpec": "worker", "RolloutConfigError": "worker",
    "WeightSyncError": "worker",
    "RayConfig": "ray_session", "RaySession": "ray_session", "start_ray": "ray_session",
    "LocalRolloutPool": "pool", "RayRolloutPool": "pool", "RolloutPoolError": "pool",
    "make_rollout_pool": "pool",
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rollout_workers' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rollout_workers.{module}"), name)


__all__ = sorted(_EXPORTS)
