"""`narrowpass demos out=DIR`: expert demonstrations and the evaluation scene sets.

Writes, in DIR:

- ``train.jsonl``: ``n_train`` ID demonstrations, one a line:
  ``{"scene": {...scene JSON...}, "waypoints": [[x, y, phi], ...], "expert": {...}}``
  with exactly K x openings waypoints (rounded to ``expert.decimals``), each verified
  feasible (exact mode) after densification with the configured densifier.
- ``eval_id.jsonl`` (``n_eval_id`` ID scenes, ``seed_eval_id``) and ``eval_ood.jsonl``
  (``n_eval_ood`` OOD scenes, ``seed_eval_ood``), the same records.

Every scene is certified: scene i's layout is redrawn (from its own RNG) until the expert
solves it, and the scene carries ``"certificate"`` (geomjax.certify). Rejected layouts are
counted by reason in the manifest (``rejection``: per set, ``rejected`` counts,
``rejection_rate`` and ``rejection_rate_by_reason``, over all layouts tried).
- ``manifest.json``: counts, seeds, the full config, and the rejection statistics. Its
  ``timing`` section is the only part that varies between runs.

``expert`` holds ``ok``, ``reason`` (null when solved), ``expansions`` and ``dense_states``.
Scene ids are ``id-train-NNNNNN``, ``id-eval-NNNNNN`` and ``ood-eval-NNNNNN``, unique
across the three files. Scene i of a set depends only on its seed and i, and results are
collected in index order, so every output file is identical for any ``jobs``.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from pathlib import Path

import numpy as np

from geomjax.errors import UserError
from geomjax.runtime import resolve_cache_dir, use_compilation_cache

SETS = ("train", "eval_id", "eval_ood")
PREFIX = {"train": "id-train", "eval_id": "id-eval", "eval_ood": "ood-eval"}

_LOCAL = threading.local()


# ----------------------------------------------------------------------------------------
# Worker side


def _certifier_for(setup: Mapping):
    """One Certifier (expert + densifier) and the scene ranges per worker, from a plain dict."""
    key = json.dumps(setup, sort_keys=True)
    if getattr(_LOCAL, "key", None) != key:
        from geomjax.certify import Certifier
        from geomjax.generator import load_ranges
        from geomjax.kernels import KernelConfig

        _LOCAL.certifier = Certifier.from_cfg(setup["densify"], setup["expert"],
                                              KernelConfig(**setup["kernel"]))
        _LOCAL.ranges = {name: load_ranges(r) for name, r in setup["ranges"].items()}
        _LOCAL.key = key
    return _LOCAL.certifier, _LOCAL.ranges


def solve_chunk(setup: Mapping, name: str, seed: int, indices: Sequence[int]) -> list[dict]:
    """Generate and certify scenes ``indices`` of set ``name``: one result dict each.

    Scene i redraws its layout from its own RNG until the expert certifies it, so the
    result depends on (seed, i) alone. The timing (``seconds``) is kept apart.
    """
    from geomjax.errors import UserError
    from geomjax.generator import generate_scene_detailed

    certifier, ranges = _certifier_for(setup)
    out = []
    for index in indices:
        n_before = len(certifier.seconds)
        try:
            scene, rejected = generate_scene_detailed(ranges[name], setup["objects"], seed, index,
                                                      certifier)
        except UserError as err:
            out.append({"ok": False, "reason": str(err), "rejected": {}, "scene": None,
                        "seconds": float(sum(certifier.seconds[n_before:]))})
            continue
        cert = scene.certificate
        out.append({
            "ok": True, "reason": None, "rejected": rejected, "scene": scene.to_json(),
            "waypoints": cert["waypoints"], "expansions": cert["expert_expansions"],
            "dense_states": cert["dense_states"],
            "seconds": float(certifier.kept_seconds[-1]),
            "seconds_all": float(sum(certifier.seconds[n_before:])),
        })
    return out


# ----------------------------------------------------------------------------------------
# Driver


def _init_worker(xla_flags: str, cache_dir: str | None) -> None:
    """Worker start-up, before JAX is imported there: one XLA thread per worker process,
    so that ``jobs`` workers share the cores instead of contending for them, and the
    persistent compilation cache, so that workers load the kernels instead of compiling."""
    os.environ["XLA_FLAGS"] = xla_flags
    use_compilation_cache(cache_dir)


class _Pool:
    """A ProcessPoolExecutor (spawn start method) whose workers run single-threaded XLA."""

    def __init__(self, jobs: int, cache_dir: str | None = None):
        import multiprocessing

        flags = os.environ.get("XLA_FLAGS", "")
        if "xla_cpu_multi_thread_eigen" not in flags:
            flags = (flags + " --xla_cpu_multi_thread_eigen=false"
                     " intra_op_parallelism_threads=1").strip()
        self.pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_init_worker, initargs=(flags, cache_dir))

    def __enter__(self) -> Executor:
        return self.pool

    def __exit__(self, *exc) -> None:
        self.pool.shutdown(cancel_futures=True)


def run_set(name: str, seed: int, n: int, setup: Mapping, *, executor: Executor | None,
            workers: int, chunk: int, max_draws: int, progress: bool
            ) -> tuple[list[tuple[object, dict]], dict]:
    """Generate ``n`` certified scenes of one set; ([(scene, result)], stats), index order.

    Each index yields a certified scene (its layout redrawn until the expert solves it);
    the rejections by reason are counted. Work goes out in chunks of indices, a window of
    them in flight; results are consumed strictly in index order, so the output does not
    depend on which worker finished first (or how many there are).
    """
    from tqdm import tqdm

    from geomjax.scene import Scene

    limit = max_draws if n > 0 else 0
    kept: list[tuple[object, dict]] = []
    stats = {"scenes": 0, "layouts_tried": 0, "rejected": Counter(), "failed_indices": 0}
    seconds: list[float] = []
    in_flight = 2 * workers if executor is not None else 1
    bar = tqdm(total=n, desc=f"demos {name}", unit="scene", disable=not progress)

    def chunks() -> Iterator[list[dict]]:
        nxt = 0
        pending = []
        while True:
            # Only as many indices as can still be needed (an index yields a certified
            # scene unless its max_attempts layouts are all rejected).
            need = min(limit, n + stats["failed_indices"] + len(pending) * 0)
            while len(pending) < in_flight and nxt < need:
                indices = list(range(nxt, min(nxt + chunk, need)))
                fut = (executor.submit(solve_chunk, setup, name, seed, indices) if executor
                       else _Done(solve_chunk(setup, name, seed, indices)))
                pending.append(fut)
                nxt += len(indices)
            if not pending:
                return
            yield pending.pop(0).result()

    gen = chunks()
    try:
        for results in gen:
            for result in results:
                if len(kept) >= n:
                    break
                if not result["ok"]:
                    stats["failed_indices"] += 1
                    stats["rejected"][result["reason"]] += 1
                    continue
                rejected = result["rejected"]
                stats["rejected"].update(rejected)
                stats["layouts_tried"] += 1 + sum(rejected.values())
                seconds.append(result["seconds"])
                scene = Scene.model_validate_json(result["scene"])
                kept.append((scene, result))
                bar.update(1)
            if len(kept) >= n:
                break
    finally:
        gen.close()
        bar.close()
    stats["scenes"] = len(kept)
    rej = sum(stats["rejected"].values())
    stats["rejected"] = dict(sorted(stats["rejected"].items()))
    stats["rejection_rate"] = rej / (rej + len(kept)) if rej + len(kept) else None
    stats["rejection_rate_by_reason"] = {k: v / (rej + len(kept)) for k, v in stats["rejected"].items()}
    if len(kept) < n:
        raise DemosError(f"{name}: only {len(kept)} certified scenes in {limit} indices; "
                         f"rejections: {stats['rejected']}")
    timing = {"expert_seconds_median_kept": float(np.median(seconds)) if seconds else None,
              "expert_seconds_total_kept": float(np.sum(seconds))}
    return kept, {**stats, "timing": timing}


class _Done:
    """A finished 'future' for the in-process path."""

    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


def _record(scene, result: dict, with_reason: bool) -> dict:
    expert = {"ok": result["ok"], "reason": result["reason"],
              "expansions": result["expansions"], "dense_states": result["dense_states"]}
    if not with_reason:
        expert.pop("reason")
    return {"scene": scene.model_dump(mode="json"), "waypoints": result["waypoints"],
            "expert": expert}


def _write_jsonl(path: Path, records: Iterator[dict]) -> int:
    tmp = path.with_name(path.name + ".tmp")
    count = 0
    with tmp.open("w") as handle:
        for record in records:
            handle.write(json.dumps(record, separators=(",", ":")) + "\n")
            count += 1
    tmp.replace(path)
    return count


def _overlap(sets: Mapping[str, list]) -> int:
    """Scenes (ignoring ids) that appear in more than one set: must be 0."""
    seen: dict[str, str] = {}
    dup = 0
    for name, items in sets.items():
        for scene, _ in items:
            data = scene.model_dump(mode="json")
            data.pop("id")
            key = json.dumps(data, sort_keys=True)
            if key in seen and seen[key] != name:
                dup += 1
            seen.setdefault(key, name)
    return dup


class DemosError(UserError):
    """A set cannot be filled: the expert solves too few of the scenes drawn."""


def build_demos(cfg, executor_factory: Callable[[int], object] | None = None) -> dict:
    """Write the three sets and the manifest under cfg.out; returns the manifest."""
    from omegaconf import OmegaConf

    from geomjax.densify import DensifyConfig
    from geomjax.errors import UsageError
    from geomjax.expert import ExpertConfig
    from geomjax.generator import load_ranges
    from geomjax.verifier import kernel_config

    sizes = {"train": int(cfg.n_train), "eval_id": int(cfg.n_eval_id), "eval_ood": int(cfg.n_eval_ood)}
    for name, value in sizes.items():
        if value < 0:
            raise UsageError(f"n_{name}={value}: must be >= 0")
    seeds = {"train": int(cfg.seed_train), "eval_id": int(cfg.seed_eval_id),
             "eval_ood": int(cfg.seed_eval_ood)}
    if seeds["train"] == seeds["eval_id"]:
        raise UsageError(f"seed_eval_id={seeds['eval_id']}: must differ from seed_train "
                         "(the ID sets would share scenes)")
    jobs, chunk = int(cfg.jobs), int(cfg.chunk)
    if jobs < 1:
        raise UsageError(f"jobs={jobs}: must be >= 1")
    if chunk < 1:
        raise UsageError(f"chunk={chunk}: must be >= 1")
    factor = float(cfg.max_draw_factor)
    if factor < 1:
        raise UsageError(f"max_draw_factor={factor}: must be >= 1")
    try:
        kcfg = kernel_config(cfg.verifier, cfg.reward)
        dcfg = DensifyConfig.from_cfg({**cfg.densify, "dtype": str(cfg.verifier.dtype)})
        ecfg = ExpertConfig.from_cfg({**cfg.expert, "dtype": str(cfg.verifier.dtype)})
    except ValueError as err:
        raise UsageError(str(err)) from None
    ranges = {"id": load_ranges(cfg.scenes_id), "ood": load_ranges(cfg.scenes_ood)}
    objects = OmegaConf.to_container(cfg.objects, resolve=True)
    setup = {
        "objects": objects,
        "ranges": {name: ranges["ood" if name == "eval_ood" else "id"].model_copy(
            update={"id_prefix": PREFIX[name]}).model_dump(mode="json") for name in SETS},
        "densify": {f: getattr(dcfg, f) for f in dcfg.__dataclass_fields__},
        "expert": {f: list(v) if isinstance(v := getattr(ecfg, f), tuple) else v
                   for f in ecfg.__dataclass_fields__},
        "kernel": {f: getattr(kcfg, f) for f in kcfg.__dataclass_fields__},
    }
    progress = sys.stderr.isatty() if str(cfg.progress) == "auto" else bool(cfg.progress)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # The command already applied runtime.compile_cache in this process; workers get it too.
    cache_dir = resolve_cache_dir((cfg.get("runtime") or {}).get("compile_cache", "auto"))
    if executor_factory is None:
        if jobs > 1:
            executor_factory = lambda j: _Pool(j, cache_dir)  # noqa: E731
        else:
            executor_factory = lambda j: _NullPool()  # noqa: E731
    results: dict[str, list] = {}
    stats: dict[str, dict] = {}
    files = {}
    with executor_factory(jobs) as executor:
        for name in SETS:
            results[name], stats[name] = run_set(
                name, seeds[name], sizes[name], setup, executor=executor, workers=jobs,
                chunk=chunk, max_draws=int(sizes[name] * factor) + 20, progress=progress)
            # Each set is on disk as soon as it is done (a long run keeps what it finished).
            path = out / f"{name}.jsonl"
            _write_jsonl(path, (_record(s, r, with_reason=name != "train")
                                for s, r in results[name]))
            files[name] = path.name
    timing = {name: stats[name].pop("timing") for name in SETS}
    timing["wall_seconds"] = time.perf_counter() - t0
    timing["jobs"] = jobs
    manifest = {
        "format": "narrowpass-demos/1",
        "records": {
            "train": "{scene, waypoints: [[x, y, phi]] * (K x openings), expert: {ok, expansions, dense_states}}",
            "eval": "{scene, waypoints: [[x, y, phi]] * (K x openings) or null, expert: {ok, reason, expansions, dense_states}}",
        },
        "files": files,
        "counts": {name: len(results[name]) for name in SETS},
        "seeds": seeds,
        "rejection": stats,
        "scene_overlap_between_sets": _overlap(results),
        "config": {
            "densify": setup["densify"], "expert": setup["expert"], "kernel": setup["kernel"],
            "scenes_id": OmegaConf.to_container(cfg.scenes_id, resolve=True),
            "scenes_ood": OmegaConf.to_container(cfg.scenes_ood, resolve=True),
            "objects": objects, "max_draw_factor": factor, "chunk": chunk,
        },
        "timing": timing,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


class _NullPool:
    """No executor: solve in this process."""

    def __enter__(self):
        return None

    def __exit__(self, *exc) -> None:
        return None
