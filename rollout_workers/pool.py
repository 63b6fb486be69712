"""Rollout sources for the GRPO learner: Ray actors, or the same worker in-process.

Both implement :class:`rollout_workers.types.RolloutSource`.

* :class:`LocalRolloutPool`: one :class:`~rollout_workers.worker.RolloutWorker` in this
  process (``rollout.num_workers=0``): tests, one-process runs, debugging.
* :class:`RayRolloutPool`: N actors, each a ``RolloutWorker`` built from the same
  picklable :class:`~rollout_workers.worker.WorkerSpec`. A step's tasks are dealt
  round-robin to the workers and the groups come back sorted by task index. Since
  every task draws from its own (seed, index) stream, the split changes nothing: N
  workers return what one would.

Weights: :meth:`RayRolloutPool.sync` puts the adapter into the object store once
(``ray.put``) and hands every actor the reference, so N workers cost one copy; the pool
keeps that reference to re-sync replacements. Every worker answers with the digest of
the tensors it holds, checked against the learner's.

Fault tolerance: a worker that dies (``RayActorError`` and its subclasses
``ActorDiedError`` / ``ActorUnavailableError``, ``WorkerCrashedError``) or does not
answer within ``ray.timeout_s`` is killed, replaced by a fresh actor (Ray's own
``max_restarts`` would bring the actor back without its weights, so the pool does the
restart itself and re-syncs explicitly), synced to the latest weights, and given its
unfinished work again. The call still returns every task; ``restarts`` counts the
replacements. A call that needs more than ``max_restarts`` replacements fails with
:class:`RolloutPoolError` rather than looping on a worker that cannot live (out of
memory, say).

CPUs: actors ask for fractional CPUs (measured: two actors of 1 CPU each fill a 2-core
box, and any further actor, a replacement included, waits forever). The default leaves
room for two more workers' worth, so a replacement always schedules. Threads are the
spec's ``threads`` (set in each worker), not Ray's logical CPUs.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from typing import Any

from geomjax.errors import UserError
from rollout_workers.ray_session import RayConfig, RaySession, start_ray
from rollout_workers.types import AdapterWeights, RolloutGroup, RolloutTask
from rollout_workers.worker import RolloutWorker, WeightSyncError, WorkerSpec


class RolloutPoolError(RuntimeError):
    """Workers kept dying or a rollout came back incomplete."""


class RolloutPoolConfigError(UserError):
    """A pool setting (``rollout.num_workers``, ``rollout.cpus_per_worker`` ...) is unusable."""


def _check_groups(tasks: Sequence[RolloutTask], groups: Sequence[RolloutGroup],
                  group_size: int) -> list[RolloutGroup]:
    """Sorted by index; exactly one group of ``group_size`` per task, or an error."""
    by_index = {g.index: g for g in groups}
    wanted = sorted(t.index for t in tasks)
    if sorted(by_index) != wanted or len(groups) != len(wanted):
        raise RolloutPoolError(f"rollout returned groups for tasks {sorted(by_index)}, "
                               f"asked for {wanted}")
    short = [g.index for g in groups if g.group_size != group_size]
    if short:
        raise RolloutPoolError(f"rollout: tasks {short} came back with a group size other than {group_size}")
    return [by_index[i] for i in wanted]


def split_tasks(tasks: Sequence[RolloutTask], n: int) -> list[list[RolloutTask]]:
    """Tasks dealt round-robin (by index) to ``n`` workers; empty shares dropped.

    Round-robin rather than contiguous slices: neighbouring tasks often share a scene
    length, so each worker gets a similar mix.
    """
    order = sorted(tasks, key=lambda t: t.index)
    return [share for share in (order[w::n] for w in range(n)) if share]


class LocalRolloutPool:
    """The rollout worker in this process (``rollout.num_workers=0``)."""

    def __init__(self, spec: WorkerSpec, shared: Any = None) -> None:
        self.spec = spec.with_worker_id(0)
        self.worker = RolloutWorker(self.spec, shared=shared)
        self.restarts = 0
        self.num_workers = 1

    def sync(self, weights: AdapterWeights) -> None:
        """Load the weights into the worker and check the digest it reports."""
        version, digest = self.worker.sync(weights)
        if digest != weights.digest:
            raise WeightSyncError(f"adapter version {version}: the worker holds digest {digest}, "
                                  f"the learner sent {weights.digest}")

    def rollout(self, tasks: Sequence[RolloutTask], group_size: int, *, seed: int) -> list[RolloutGroup]:
        """G completions per task, scored; sorted by task index."""
        return _check_groups(tasks, self.worker.rollout(tasks, group_size, seed), group_size)

    def digests(self) -> list[tuple[int, str]]:
        return [self.worker.digest()]

    def close(self) -> None:
        self.worker = None  # type: ignore[assignment]  # frees the model

    def __enter__(self) -> LocalRolloutPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _WorkerActor:
    """The Ray actor: a RolloutWorker with the test fault hook enabled."""

    def __init__(self, spec: WorkerSpec) -> None:
        self.worker = RolloutWorker(spec, allow_fault=True)

    def ready(self) -> tuple[int, int]:
        return self.worker.worker_id, os.getpid()

    def sync(self, weights: AdapterWeights) -> tuple[int, str]:
        return self.worker.sync(weights)

    def digest(self) -> tuple[int, str]:
        return self.worker.digest()

    def rollout(self, tasks: Sequence[RolloutTask], group_size: int, seed: int) -> list[RolloutGroup]:
        return self.worker.rollout(tasks, group_size, seed)


def _death_errors() -> tuple[type[BaseException], ...]:
    import ray.exceptions as rex

    return (rex.RayActorError, rex.WorkerCrashedError, rex.ActorUnschedulableError)


def default_cpus_per_worker(num_workers: int, total_cpus: float) -> float:
    """Logical CPUs per actor: N workers plus two spare shares fit the cluster.

    2 workers on 2 cores: 0.5 each, leaving 1 CPU free for replacements and other
    Ray work; never more than 1 (threads, not logical CPUs, decide speed).
    """
    return round(min(1.0, max(0.01, float(total_cpus) / (num_workers + 2))), 4)


class RayRolloutPool:
    """``num_workers`` Ray actors sampling and scoring GRPO groups; see the module docstring."""

    def __init__(self, spec: WorkerSpec, num_workers: int = 2, cpus_per_worker: float | None = None,
                 ray_cfg: RayConfig | Mapping[str, Any] | None = None, *, max_restarts: int = 3) -> None:
        import ray

        if num_workers < 1:
            raise RolloutPoolConfigError(f"rollout.num_workers={num_workers}: the Ray pool needs >= 1 "
                                         "(0 means the in-process LocalRolloutPool)")
        if cpus_per_worker is not None and cpus_per_worker <= 0:
            raise RolloutPoolConfigError(f"rollout.cpus_per_worker={cpus_per_worker}: must be > 0")
        if max_restarts < 0:
            raise RolloutPoolConfigError(f"rollout.max_restarts={max_restarts}: must be >= 0")
        self.ray_cfg = RayConfig.from_cfg(ray_cfg)
        # Bound on each sync / rollout answer (``ray.timeout_s``); an attribute, so a
        # caller may tighten it for a short step or a test.
        self.timeout_s = float(self.ray_cfg.timeout_s)
        self.session: RaySession | None = start_ray(self.ray_cfg)
        self.spec = spec
        self.num_workers = int(num_workers)
        self.max_restarts = int(max_restarts)
        total = float(ray.cluster_resources().get("CPU", os.cpu_count() or 1))
        self.cpus_per_worker = float(cpus_per_worker or default_cpus_per_worker(num_workers, total))
        self._actor_cls = ray.remote(num_cpus=self.cpus_per_worker, max_restarts=0,
                                     max_task_retries=0)(_WorkerActor)
        self.restarts = 0
        self._restart_base = 0
        self._restart_budget = self.max_restarts
        self._weights_ref: Any = None
        self._weights_digest: str | None = None
        self._weights_version: int | None = None
        self.actors: list[Any] = [None] * self.num_workers
        try:
            for slot in range(self.num_workers):
                self.actors[slot] = self._actor_cls.remote(spec.with_worker_id(slot))
            # Loaded in parallel; an actor that cannot even start is a real error.
            self._get([a.ready.remote() for a in self.actors], what="start the rollout workers",
                      start=True)
        except BaseException:
            self.close()
            raise

    # -- plumbing --------------------------------------------------------------------

    def _get(self, refs: Any, what: str, start: bool = False) -> Any:
        import ray
        import ray.exceptions as rex

        timeout = max(self.ray_cfg.start_timeout_s, self.timeout_s) if start else self.timeout_s
        try:
            return ray.get(refs, timeout=timeout)
        except rex.GetTimeoutError:
            key = "start_timeout_s" if start else "timeout_s"
            raise RolloutPoolError(f"{what}: no answer within ray.{key}={timeout}") from None
        except rex.RayTaskError as err:
            raise err.as_instanceof_cause() from None

    def _replace(self, slot: int, why: str) -> None:
        """Kill the actor in ``slot``, start a fresh one, and sync it to the latest weights."""
        import ray

        if self.restarts >= self._restart_budget:
            raise RolloutPoolError(f"rollout worker {slot} failed ({why}) and the pool already "
                                   f"replaced {self.restarts - self._restart_base} workers in this "
                                   f"call (max_restarts={self.max_restarts})")
        self.restarts += 1
        old = self.actors[slot]
        if old is not None:
            try:
                ray.kill(old, no_restart=True)
            except Exception:  # noqa: BLE001 - it is dead already
                pass
        actor = self._actor_cls.remote(self.spec.with_worker_id(slot))
        self.actors[slot] = actor
        self._get(actor.ready.remote(), what=f"restart rollout worker {slot}", start=True)
        if self._weights_ref is not None:
            version, digest = self._get(actor.sync.remote(self._weights_ref),
                                        what=f"re-sync restarted rollout worker {slot}")
            self._check_digest(slot, version, digest)

    def _check_digest(self, slot: int, version: int, digest: str) -> None:
        if digest != self._weights_digest or version != self._weights_version:
            raise WeightSyncError(f"rollout worker {slot} holds adapter ({version}, {digest}), the learner "
                                  f"sent ({self._weights_version}, {self._weights_digest})")

    def _run(self, jobs: Mapping[int, tuple[str, tuple]]) -> dict[int, Any]:
        """Run ``{slot: (method, args)}`` on the actors; replace dead or hung ones and re-run.

        Each job has ``ray.timeout_s`` from its (re)submission; a job past it counts as a
        hung worker.
        """
        import ray

        self._restart_base = self.restarts
        self._restart_budget = self.restarts + self.max_restarts
        deaths = _death_errors()
        pending: dict[Any, tuple[int, float]] = {}

        def submit(slot: int) -> None:
            method, args = jobs[slot]
            ref = getattr(self.actors[slot], method).remote(*args)
            pending[ref] = (slot, time.monotonic() + self.timeout_s)

        for slot in jobs:
            submit(slot)
        results: dict[int, Any] = {}
        while pending:
            next_deadline = min(deadline for _, deadline in pending.values())
            wait_s = max(0.0, next_deadline - time.monotonic())
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=wait_s)
            if not ready:
                now = time.monotonic()
                for ref, (slot, deadline) in list(pending.items()):
                    if deadline <= now:
                        del pending[ref]
                        self._replace(slot, f"no answer within ray.timeout_s={self.timeout_s}")
                        submit(slot)
                continue
            ref = ready[0]
            slot, _ = pending.pop(ref)
            try:
                results[slot] = self._get(ref, what=f"rollout worker {slot}")
            except deaths as err:
                self._replace(slot, type(err).__name__)
                submit(slot)
        return results

    # -- RolloutSource ---------------------------------------------------------------

    def sync(self, weights: AdapterWeights) -> None:
        """Broadcast ``weights`` (one object-store copy) and check every worker's digest."""
        import ray

        previous = (self._weights_ref, self._weights_digest, self._weights_version)
        # Set before the broadcast: a worker replaced during it must get these weights.
        self._weights_ref = ray.put(weights)
        self._weights_digest = weights.digest
        self._weights_version = int(weights.version)
        try:
            answers = self._run({slot: ("sync", (self._weights_ref,)) for slot in range(self.num_workers)})
            for slot, (version, digest) in answers.items():
                self._check_digest(slot, version, digest)
        except BaseException:
            # Weights the workers refused (wrong names or shapes) must not be what later
            # replacements are synced to.
            self._weights_ref, self._weights_digest, self._weights_version = previous
            raise

    def rollout(self, tasks: Sequence[RolloutTask], group_size: int, *, seed: int) -> list[RolloutGroup]:
        """G completions per task over all workers, scored; sorted by task index."""
        shares = split_tasks(tasks, self.num_workers)
        if not shares:
            return []
        answers = self._run({slot: ("rollout", (share, int(group_size), int(seed)))
                             for slot, share in enumerate(shares)})
        return _check_groups(tasks, [g for slot in sorted(answers) for g in answers[slot]], group_size)

    def digests(self) -> list[tuple[int, str]]:
        """(version, digest) of every worker, in slot order."""
        answers = self._run({slot: ("digest", ()) for slot in range(self.num_workers)})
        return [tuple(answers[slot]) for slot in range(self.num_workers)]  # type: ignore[misc]

    def worker_pids(self) -> list[int]:
        """Process ids of the actors (for tests and diagnostics)."""
        answers = self._run({slot: ("ready", ()) for slot in range(self.num_workers)})
        return [int(answers[slot][1]) for slot in range(self.num_workers)]

    def close(self) -> None:
        """Kill the actors, then the Ray instance if this pool started it."""
        try:
            import ray

            for actor in getattr(self, "actors", []):
                if actor is not None and ray.is_initialized():
                    try:
                        ray.kill(actor, no_restart=True)
                    except Exception:  # noqa: BLE001 - already gone
                        pass
            self.actors = []
            self._weights_ref = None
        finally:
            if self.session is not None:
                self.session.close()
                self.session = None

    def __enter__(self) -> RayRolloutPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_rollout_pool(spec: WorkerSpec, num_workers: int, cpus_per_worker: float | None = None,
                      ray_cfg: RayConfig | Mapping[str, Any] | None = None,
                      max_restarts: int = 3, shared: Any = None) -> LocalRolloutPool | RayRolloutPool:
    """``rollout.num_workers=0``: the in-process pool (sampling with ``shared``, the
    learner's loaded policy, when given); otherwise the Ray pool."""
    if num_workers < 0:
        raise RolloutPoolConfigError(f"rollout.num_workers={num_workers}: must be >= 0")
    if num_workers == 0:
        return LocalRolloutPool(spec, shared=shared)
    return RayRolloutPool(spec, num_workers, cpus_per_worker, ray_cfg, max_restarts=max_restarts)


__all__ = ["LocalRolloutPool", "RayRolloutPool", "RolloutPoolConfigError", "RolloutPoolError",
           "default_cpus_per_worker", "make_rollout_pool", "split_tasks"]
