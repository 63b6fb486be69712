"""Benchmark of the JAX verifier kernels against vectorised NumPy and the loop reference.

What is measured (all after warm-up, float32, S = 8 substeps, i.e. 9 poses per dense state):

* ``geomjax.kernels.verify`` in ``exact`` and ``vertex`` mode: dense states verified and
  costed per second, B * H / seconds (median of >= 3 repeats) for B in {1, 64, 1024, 8192};
* ``bench/numpy_verify.py::numpy_verify`` (the fastest vectorised NumPy) on the very same
  padded arrays, same B values (8192 is skipped where it would take more than ~60 s), and
  the ratio JAX / NumPy per B and mode from the same run;
* ``tests/reference.py::reference_verify`` (plain loops, float64, shapely) on a few
  trajectories: dense states per second;
* jit compile time per mode (first call minus steady-state call), and the compiles of a
  stream of 50 batches of random sizes through ``pack_batch`` + ``verify`` (counted with a
  ``jax.monitoring`` listener on the backend-compile event, cross-checked against the
  ``_cache_size()`` of the kernels' module-level jitted functions).

Workloads. One scene: a 12-vertex I-shaped object (a 1.6 x 0.2 stem, a 1.0 x 0.2 bar at one
end and a 0.6 x 0.2 bar at the other) in a 16 x 8 workspace with four door-like walls (two
rectangles each, sharing an x-interval and leaving a corridor in y), limits 0.25 / 0.2618.

* ``realistic``: H = 256 states travelling left to right through the corridors with small
  steps and noise, seeded; a mix of trajectories that are meant to be feasible, ones that
  clip a wall (a lateral or heading bump at one door) and ones with a few big steps;
* ``random_walk``: uniform start, gaussian steps: the object is anywhere, so the exact
  mode's broad phase lets through many more (state, obstacle) pairs.

The kernels are timed on a batch packed once (``pack_batch`` is host work, reported
separately); NumPy gets the same padded arrays as NumPy arrays.

Usage::

    python bench/verify_bench.py            # full run, writes bench/results/verify.json
    python bench/verify_bench.py --quick    # smoke run (B in {1, 64}), well under a minute
    python bench/verify_bench.py --out /tmp/v.json

Importable: ``run_benchmark(quick=..., out=...)`` returns the results dict, and the
workload builders (``scene_arrays``, ``realistic_trajectories``, ``random_walk_trajectories``)
are reusable.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
for _path in (ROOT, ROOT / "bench"):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

import jax  # noqa: E402
import jax.monitoring as jax_monitoring  # noqa: E402

from geomjax import batch as batch_mod  # noqa: E402
from geomjax import kernels  # noqa: E402
from geomjax.batch import SceneArrays, pack_batch  # noqa: E402
from geomjax.kernels import KernelConfig, verify  # noqa: E402

__all__ = [
    "i_shape_vertices",
    "door_obstacles",
    "scene_arrays",
    "realistic_trajectories",
    "random_walk_trajectories",
    "run_benchmark",
    "main",
]

# ----------------------------------------------------------------------------------------
# Workload

WORKSPACE = (0.0, 16.0, 0.0, 8.0)
LIMITS = (0.25, 0.2618)
SUBSTEPS = 8
H_DENSE = 256
# Four walls: x-interval and the centre of the corridor left open in y.
WALL_X = ((3.0, 3.4), (6.4, 6.8), (9.8, 10.2), (13.2, 13.6))
CORRIDOR_Y = (2.0, 5.5, 3.0, 5.0)
CORRIDOR_GAP = 1.4  # the long bar is 1.0 tall: 0.2 clearance each side at phi = 0
# Path waypoints keep the object (half-length 1.0) this far from a wall's x-interval
# while it changes y between doors.
WALL_STANDOFF = 1.15
X_START, X_END = 1.2, WALL_X[-1][1] + WALL_STANDOFF

MODES = ("exact", "vertex")
B_FULL = (1, 64, 1024, 8192)
B_QUICK = (1, 64)
TARGET_B = 1024
TARGETS = {
    "vertex_states_per_s": 2.0e6,
    "exact_states_per_s": 0.5e6,
    "jax_over_numpy": 10.0,
}
KERNEL_FUNCS = ("_dense_stage", "_gather", "_boundary_pair_terms", "_vertex_pair_terms",
                "_edge_terms", "_corner_terms", "_scatter", "_finish_stage")
COMPILE_EVENTS = {
    "/jax/core/compile/backend_compile_duration": "backend_compile",
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
}


def i_shape_vertices() -> np.ndarray:
    """The 12-vertex I-shape, counter-clockwise, centred on the stem.

    Stem 1.6 x 0.2 along x; a 0.2 x 1.0 bar at the +x end and a 0.2 x 0.6 bar at -x.
    """
    return np.array([
        (1.0, -0.5), (1.0, 0.5), (0.8, 0.5), (0.8, 0.1),
        (-0.8, 0.1), (-0.8, 0.3), (-1.0, 0.3), (-1.0, -0.3),
        (-0.8, -0.3), (-0.8, -0.1), (0.8, -0.1), (0.8, -0.5),
    ], dtype=np.float64)


def door_obstacles() -> np.ndarray:
    """(8, 4) rows (x0, x1, y0, y1): per wall the rectangle below and above its corridor."""
    _, _, y0, y1 = WORKSPACE
    rows = []
    for (a0, a1), c in zip(WALL_X, CORRIDOR_Y, strict=True):
        rows.append((a0, a1, y0, c - CORRIDOR_GAP / 2))
        rows.append((a0, a1, c + CORRIDOR_GAP / 2, y1))
    return np.array(rows, dtype=np.float64)


def scene_arrays(obstacle_subset=None) -> SceneArrays:
    """The benchmark scene; ``obstacle_subset`` (indices) keeps only some obstacles."""
    obs = door_obstacles()
    if obstacle_subset is not None:
        obs = obs[np.asarray(obstacle_subset, dtype=int)].reshape(-1, 4)
    return SceneArrays(verts=i_shape_vertices(), obstacles=obs,
                       workspace=np.array(WORKSPACE, dtype=np.float64),
                       limits=np.array(LIMITS, dtype=np.float64))


def _waypoints(y_start: float) -> np.ndarray:
    pts = [(X_START, y_start)]
    for (a0, a1), c in zip(WALL_X, CORRIDOR_Y, strict=True):
        pts.append((a0 - WALL_STANDOFF, c))
        pts.append((a1 + WALL_STANDOFF, c))
    return np.array(pts, dtype=np.float64)


def _smooth_noise(rng, t: np.ndarray, n_waves: int = 4) -> np.ndarray:
    """A smooth signal on t in [0, 1] with max |value| <= 1 (sum of random sinusoids)."""
    freq = rng.uniform(0.5, 6.0, n_waves)
    phase = rng.uniform(0, 2 * np.pi, n_waves)
    amp = rng.uniform(0.3, 1.0, n_waves)
    sig = (amp[:, None] * np.sin(2 * np.pi * freq[:, None] * t[None, :] + phase[:, None])).sum(0)
    return sig / amp.sum()


KINDS = ("feasible", "clip", "big_steps")
KIND_P = (0.5, 0.3, 0.2)


def realistic_trajectories(n: int, H: int = H_DENSE, seed: int = 0):
    """(n, H, 3) left-to-right trajectories through the doors, and their kind labels.

    ``feasible``: the corridor path, arc-length resampled with uneven small steps, plus a
    smooth lateral and heading wobble (<= 0.05) and a little white noise;
    ``clip``: the same with a lateral (0.3-0.7) or heading (0.15-0.4 rad) bump at one
    door, so that the object hits a wall; ``big_steps``: 1-3 steps of 0.3-0.8 (over the
    0.25 limit). Deterministic in ``seed``.
    """
    rng = np.random.default_rng(seed)
    out = np.empty((n, H, 3), np.float64)
    kinds = rng.choice(len(KINDS), size=n, p=KIND_P)
    t = np.linspace(0.0, 1.0, H)
    for i in range(n):
        kind = KINDS[kinds[i]]
        wp = _waypoints(CORRIDOR_Y[0] + rng.uniform(-1.0, 1.0))
        seg = np.hypot(*np.diff(wp, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        total = cum[-1]
        d = 1.0 + 0.3 * rng.uniform(-1.0, 1.0, H - 1)
        if kind == "big_steps":
            k = int(rng.integers(1, 4))
            idx = rng.choice(np.arange(5, H - 5), size=k, replace=False)
            big = rng.uniform(0.3, 0.8, k)
            rest = np.ones(H - 1, bool)
            rest[idx] = False
            d[rest] *= (total - big.sum()) / d[rest].sum()
            d[idx] = big
        else:
            d *= total / d.sum()
        s = np.concatenate([[0.0], np.cumsum(d)])
        x = np.interp(s, cum, wp[:, 0])
        y = np.interp(s, cum, wp[:, 1])
        y = y + 0.05 * _smooth_noise(rng, t) + rng.normal(0, 0.004, H)
        phi = 0.05 * _smooth_noise(rng, t) + rng.normal(0, 0.003, H)
        if kind == "clip":
            w = int(rng.integers(len(WALL_X)))
            xw = 0.5 * (WALL_X[w][0] + WALL_X[w][1])
            bump = np.exp(-(((x - xw) / 0.9) ** 2))
            sign = rng.choice([-1.0, 1.0])
            if rng.random() < 0.6:
                y = y + sign * rng.uniform(0.3, 0.7) * bump
            else:
                phi = phi + sign * rng.uniform(0.15, 0.4) * bump
        out[i, :, 0], out[i, :, 1], out[i, :, 2] = x, y, phi
    return out, [KINDS[k] for k in kinds]


def random_walk_trajectories(n: int, H: int = H_DENSE, seed: int = 1) -> np.ndarray:
    """(n, H, 3): uniform start in the workspace, gaussian steps (0.06, 0.06, 0.05)."""
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = WORKSPACE
    start = np.stack([rng.uniform(x0 + 1, x1 - 1, n), rng.uniform(y0 + 1, y1 - 1, n),
                      rng.uniform(-np.pi, np.pi, n)], axis=1)
    steps = rng.normal(0.0, 1.0, (n, H, 3)) * np.array([0.06, 0.06, 0.05])
    steps[:, 0] = 0.0
    return start[:, None, :] + np.cumsum(steps, axis=1)


# ----------------------------------------------------------------------------------------
# Helpers


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, mod)
    spec.loader.exec_module(mod)
    return mod


class CompileCounter:
    """Counts jit compiles through ``jax.monitoring`` duration events, per function name."""

    def __init__(self):
        self.events: list[tuple[str, str, float]] = []  # (kind, fun_name, seconds)
        self.available = hasattr(jax_monitoring, "register_event_duration_secs_listener")
        if self.available:
            jax_monitoring.register_event_duration_secs_listener(self._on_duration)

    def _on_duration(self, event, duration, **kwargs):
        kind = COMPILE_EVENTS.get(event)
        if kind is not None:
            self.events.append((kind, str(kwargs.get("fun_name", "?")), float(duration)))

    def close(self):
        if self.available and hasattr(jax_monitoring, "unregister_event_duration_listener"):
            try:
                jax_monitoring.unregister_event_duration_listener(self._on_duration)
            except Exception:  # noqa: BLE001 - listener bookkeeping only
                pass

    def mark(self) -> int:
        return len(self.events)

    def since(self, mark: int) -> dict:
        ev = self.events[mark:]
        by_fun: dict[str, int] = {}
        for kind, fun, _ in ev:
            if kind == "backend_compile":
                by_fun[fun] = by_fun.get(fun, 0) + 1
        secs = {k: round(sum(d for kk, _, d in ev if kk == k), 4) for k in COMPILE_EVENTS.values()}
        kernel_names = {f"jit({n})" for n in KERNEL_FUNCS}
        kernel = {f: c for f, c in by_fun.items() if f in kernel_names}
        kernel_s = sum(d for kk, f, d in ev if kk == "backend_compile" and f in kernel_names)
        return {"compiles": sum(by_fun.values()), "by_function": by_fun, "seconds": secs,
                "kernel_compiles": sum(kernel.values()),
                "kernel_backend_compile_s": round(kernel_s, 4),
                "other_compiles": sum(by_fun.values()) - sum(kernel.values()),
                "other_backend_compile_s": round(secs["backend_compile"] - kernel_s, 4)}


def _cache_sizes() -> dict:
    sizes = {}
    for name in KERNEL_FUNCS:
        fn = getattr(kernels, name, None)
        try:
            sizes[name] = int(fn._cache_size())
        except Exception:  # noqa: BLE001 - not every jax version has it
            sizes[name] = None
    return sizes


def _machine_info() -> dict:
    model = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    try:
        import jaxlib

        jaxlib_version = jaxlib.__version__
    except Exception:  # noqa: BLE001
        jaxlib_version = None
    return {
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "cpu_model": model,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib_version,
        "numpy": np.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
        "jax_compilation_cache_dir": jax.config.jax_compilation_cache_dir,
        "XLA_FLAGS": os.environ.get("XLA_FLAGS"),
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        # The code under test is edited concurrently: identify the version that ran.
        "source_sha256": {
            str(f.relative_to(ROOT)): hashlib.sha256(f.read_bytes()).hexdigest()[:16]
            for f in (ROOT / "geomjax" / "kernels.py", ROOT / "geomjax" / "batch.py",
                      ROOT / "bench" / "numpy_verify.py", ROOT / "tests" / "reference.py")
            if f.exists()
        },
    }


def _timed(fn, repeats: int, min_total: float, max_repeats: int):
    times = []
    result = None
    while len(times) < repeats or (sum(times) < min_total and len(times) < max_repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return times, result


def _np_inputs(batch):
    return tuple(np.asarray(a) for a in (batch.states, batch.state_mask, batch.verts,
                                          batch.vert_mask, batch.obstacles,
                                          batch.obstacle_mask, batch.workspace, batch.limits))


def _kernel_chunk() -> int | None:
    """Rows per kernel call where ``verify`` splits big batches (None: it does not)."""
    buckets = getattr(batch_mod, "BATCH_BUCKETS", None)
    return int(buckets[-1]) if buckets else None


def _kernel_shape(shape) -> tuple:
    """The (B, T, N, M) the jitted programs see: a chunk of a big batch where chunked."""
    b, t, n, m = shape
    chunk = _kernel_chunk()
    if chunk is not None and b > chunk and b % chunk == 0:
        return (chunk, t, n, m)
    return (b, t, n, m)


def _active_pairs(batch, cfg) -> dict | None:
    """The broad phase's selection on the first kernel chunk (kernels.selection_counts)."""
    try:
        return kernels.selection_counts(batch, cfg)
    except Exception as exc:  # noqa: BLE001 - diagnostics only
        return {"error": repr(exc)}


from cpu_monitor import CpuMonitor  # noqa: E402

CPU = CpuMonitor()


def _agreement(jax_res, np_res, traj_mask) -> dict:
    m = np.asarray(traj_mask)
    jf = np.asarray(jax_res.first_fail_state)[m]
    jc = np.asarray(jax_res.code)[m]
    jcost = np.asarray(jax_res.cost, dtype=np.float64)[m]
    nf, nc, ncost, _ = np_res
    nf, nc, ncost = np.asarray(nf)[m], np.asarray(nc)[m], np.asarray(ncost)[m]
    rel = np.abs(jcost - ncost) / np.maximum(1e-6, np.maximum(np.abs(jcost), np.abs(ncost)))
    return {
        "n": int(m.sum()),
        "first_fail_equal": int((jf == nf).sum()),
        "code_equal": int((jc == nc).sum()),
        "cost_max_rel_diff": float(rel.max()) if rel.size else 0.0,
        "mismatch_rows": [int(i) for i in np.flatnonzero((jf != nf) | (jc != nc))[:10]],
    }


def _verdicts(res, traj_mask) -> dict:
    m = np.asarray(traj_mask)
    codes = np.asarray(res.code)[m]
    names = [v or "feasible" for v in kernels.VIOLATIONS]
    return {names[c]: int((codes == c).sum()) for c in range(len(names)) if (codes == c).any()}


# ----------------------------------------------------------------------------------------
# Benchmark parts


def bench_throughput(counter, numpy_verify, workload: str, trajs: np.ndarray, b_values,
                     modes, repeats: int, numpy_budget_s: float, log) -> dict:
    scene = scene_arrays()
    H = trajs.shape[1]
    out = {"H": H, "by_mode": {}}
    np_prev: dict = {}  # (mode, impl) -> (B, seconds) of the largest B measured
    packed = {}
    for B in b_values:
        t0 = time.perf_counter()
        batch = pack_batch([scene] * B, list(trajs[:B]))
        jax.block_until_ready(batch)
        packed[B] = (batch, time.perf_counter() - t0)
    out["pack_seconds"] = {str(B): round(p[1], 4) for B, p in packed.items()}
    for mode in modes:
        cfg = KernelConfig(collision=mode, substeps=SUBSTEPS)
        rows = {}
        for B in b_values:
            batch, _ = packed[B]
            row = {"B": B, "shape": list(batch.shape),
                   "kernel_shape": list(_kernel_shape(batch.shape))}
            snap = CPU.start()
            # --- JAX: first call (compile), warm-up, then repeats
            mk = counter.mark()
            t0 = time.perf_counter()
            res = jax.block_until_ready(verify(batch, cfg))
            first = time.perf_counter() - t0
            first_compiles = counter.since(mk)
            jax.block_until_ready(verify(batch, cfg))  # warm-up
            mk = counter.mark()
            times, res = _timed(lambda b=batch, c=cfg: jax.block_until_ready(verify(b, c)),
                                repeats, 0.5, 30)
            med = statistics.median(times)
            row["jax"] = {
                "seconds_median": med, "seconds_min": min(times), "repeats": len(times),
                "states_per_s": B * H / med, "first_call_s": first,
                "compile_s": max(0.0, first - med),
                "first_call_compiles": first_compiles,
                "steady_compiles": counter.since(mk)["compiles"],
            }
            row["verdicts"] = _verdicts(res, batch.traj_mask)
            if mode == "exact":
                row["broad_phase"] = _active_pairs(batch, cfg)
            # --- NumPy on the same padded arrays: the kernels' algorithm (broad phase,
            # the honest baseline) and the dense all-pairs path (the previous design)
            args = _np_inputs(batch)
            for impl, broad in (("numpy", True), ("numpy_dense", False)):
                prev = np_prev.get((mode, impl))
                est = None if prev is None else prev[1] * B / prev[0]
                if est is not None and est * repeats > numpy_budget_s:
                    row[impl] = {"skipped": True, "estimated_seconds_per_call": est,
                                 "reason": f"~{est * repeats:.0f} s for {repeats} calls "
                                           f"> {numpy_budget_s:.0f} s budget"}
                    continue
                call = lambda a=args, md=mode, bp=broad: numpy_verify(  # noqa: E731
                    *a, collision=md, substeps=SUBSTEPS, broad_phase=bp)
                if est is None or est < 2.0:
                    call()  # warm-up (allocator, caches); pointless for big batches
                ntimes, nres = _timed(call, repeats, 0.5, 30)
                nmed = statistics.median(ntimes)
                np_prev[(mode, impl)] = (B, nmed)
                row[impl] = {"seconds_median": nmed, "seconds_min": min(ntimes),
                             "repeats": len(ntimes), "states_per_s": B * H / nmed}
                row[f"agreement_jax_vs_{impl}"] = _agreement(res, nres, batch.traj_mask)
            for impl in ("numpy", "numpy_dense"):
                key = "ratio_jax_over_numpy" + ("" if impl == "numpy" else "_dense")
                row[key] = (row["jax"]["states_per_s"] / row[impl]["states_per_s"]
                            if "states_per_s" in row[impl] else None)
            row["other_cpu_fraction"] = CPU.stop(snap)
            rows[str(B)] = row
            log(f"  {workload:11s} {mode:6s} B={B:5d}  jax {row['jax']['states_per_s']:11.4g}/s"
                f"  numpy {row['numpy'].get('states_per_s', float('nan')):11.4g}/s"
                f"  first call {first:6.2f} s")
        out["by_mode"][mode] = rows
    return out


def bench_reference(ref_mod, trajs, kinds, modes, n_traj: int, log) -> dict:
    """Loop reference on a few trajectories (one of each kind first), vs the JAX verdicts."""
    order = []
    for kind in KINDS:
        order += [i for i, k in enumerate(kinds) if k == kind][:1]
    order += [i for i in range(len(kinds)) if i not in order]
    idx = order[:n_traj]
    scene = scene_arrays()
    sel = trajs[idx]
    batch = pack_batch([scene] * len(idx), list(sel))
    out = {"trajectories": [int(i) for i in idx], "kinds": [kinds[i] for i in idx],
           "H": int(trajs.shape[1]), "by_mode": {}}
    for mode in modes:
        cfg = ref_mod.RefConfig(collision=mode, substeps=SUBSTEPS)
        jres = verify(batch, KernelConfig(collision=mode, substeps=SUBSTEPS))
        secs, agree, rows = 0.0, 0, []
        for j, traj in enumerate(sel):
            t0 = time.perf_counter()
            r = ref_mod.reference_verify(scene.workspace, scene.obstacles, scene.verts,
                                         scene.limits, traj, cfg)
            secs += time.perf_counter() - t0
            ref_first = -1 if r["first_fail_state"] is None else int(r["first_fail_state"])
            jf = int(jres.first_fail_state[j])
            jviol = kernels.VIOLATIONS[int(jres.code[j])]
            jcost = float(jres.cost[j])
            same = jf == ref_first and jviol == r["violation"]
            agree += same
            rows.append({"ref_first_fail": ref_first, "ref_violation": r["violation"],
                         "ref_cost": r["cost"], "jax_first_fail": jf, "jax_violation": jviol,
                         "jax_cost": jcost})
        states = len(idx) * trajs.shape[1]
        out["by_mode"][mode] = {"seconds": secs, "states_per_s": states / secs,
                                "verdicts_agree_with_jax": f"{agree}/{len(idx)}",
                                "rows": rows}
        log(f"  reference   {mode:6s} {len(idx)} traj  {states / secs:9.4g} states/s")
    return out


def bench_stream(counter, n_batches: int, mode: str, b_max: int, h_range, seed: int,
                 log) -> dict:
    """Batches of random size through pack_batch + verify; counts compiles."""
    rng = np.random.default_rng(seed)
    cfg = KernelConfig(collision=mode, substeps=SUBSTEPS)
    sizes0 = _cache_sizes()
    snap = CPU.start()
    mk = counter.mark()
    shapes, per_batch = [], []
    t_start = time.perf_counter()
    pool, _ = realistic_trajectories(256, h_range[1], seed=seed + 1)
    for _ in range(n_batches):
        B = int(rng.integers(1, b_max + 1))
        H = int(rng.integers(h_range[0], h_range[1] + 1))
        n_scenes = -(-B // 8)  # groups of 8 completions share a scene
        scenes = []
        for _ in range(n_scenes):
            m = int(rng.integers(0, 9))
            subset = np.sort(rng.choice(8, size=m, replace=False))
            scenes.append(scene_arrays(subset))
        scenes = [scenes[i // 8] for i in range(B)]
        # Trajectories resampled from the pool to H states (same path, coarser or finer).
        src = pool[rng.integers(0, len(pool), B)]
        u = np.linspace(0, src.shape[1] - 1, H)
        trajs = [np.stack([np.interp(u, np.arange(src.shape[1]), s[:, c]) for c in range(3)],
                          axis=1) for s in src]
        mb = counter.mark()
        t0 = time.perf_counter()
        batch = pack_batch(scenes, trajs)
        res = jax.block_until_ready(verify(batch, cfg))
        dt = time.perf_counter() - t0
        c = counter.since(mb)
        shapes.append(tuple(batch.shape))
        per_batch.append({"B": B, "H": H, "M_real": max(s.obstacles.shape[0] for s in scenes),
                          "shape": list(batch.shape), "seconds": round(dt, 4),
                          "compiles": c["compiles"],
                          "feasible": int((np.asarray(res.code)[:B] == 0).sum())})
    wall = time.perf_counter() - t_start
    total = counter.since(mk)
    sizes1 = _cache_sizes()
    cache_delta = {n: (None if sizes0[n] is None or sizes1[n] is None else sizes1[n] - sizes0[n])
                   for n in KERNEL_FUNCS}
    distinct = sorted(set(shapes))
    distinct_kernel = sorted({_kernel_shape(sh) for sh in shapes})
    out = {
        "mode": mode, "batches": n_batches, "B_range": [1, b_max], "H_range": list(h_range),
        "distinct_bucketed_shapes": len(distinct),
        "distinct_kernel_shapes": len(distinct_kernel),
        "kernel_shapes": [list(k) for k in distinct_kernel],
        "other_cpu_fraction": CPU.stop(snap),
        "compiles_monitoring": total["compiles"] if counter.available else None,
        "kernel_compiles_monitoring": total["kernel_compiles"] if counter.available else None,
        "other_compiles_monitoring": total["other_compiles"] if counter.available else None,
        "other_compiles_note": "compiles outside geomjax.kernels' jitted functions: eager "
                               "ops, once per new array shape: pack_batch's jnp.asarray "
                               "(convert_element_type, stage) and, where verify chunks a "
                               "big batch, the slicing and concatenation "
                               "(dynamic_slice, concatenate)",
        "compiles_by_function": total["by_function"],
        "compile_seconds": total["seconds"],
        "kernel_backend_compile_s": total["kernel_backend_compile_s"],
        "other_backend_compile_s": total["other_backend_compile_s"],
        "compiles_cache_size_delta": cache_delta,
        "compiles_cache_size_total": (sum(v for v in cache_delta.values() if v is not None)
                                      if any(v is not None for v in cache_delta.values())
                                      else None),
        "counting_method": ("jax.monitoring " + "/jax/core/compile/backend_compile_duration"
                            if counter.available else "_cache_size()"),
        "wall_seconds": wall,
        "batches_that_compiled": sum(1 for p in per_batch if p["compiles"]),
        "per_batch": per_batch,
    }
    log(f"  stream ({mode}): {n_batches} batches, {len(distinct)} distinct shapes, "
        f"{out['kernel_compiles_monitoring']} kernel + {out['other_compiles_monitoring']} other "
        f"compiles (kernel cache_size delta "
        f"{out['compiles_cache_size_total']}), {wall:.1f} s wall, "
        f"{total['seconds']['backend_compile']:.1f} s backend compile")
    return out


# ----------------------------------------------------------------------------------------
# Report


def _targets(results) -> dict:
    rt = results["throughput"]["realistic"]["by_mode"]
    key = str(TARGET_B)
    out = {}

    def rate(mode, impl):
        row = rt.get(mode, {}).get(key)
        return None if row is None else row[impl].get("states_per_s")

    for mode, name in (("vertex", "vertex_states_per_s"), ("exact", "exact_states_per_s")):
        v = rate(mode, "jax")
        out[f"{mode}_jax_states_per_s_at_B{TARGET_B}"] = {
            "target": TARGETS[name], "value": v,
            "pass": None if v is None else bool(v >= TARGETS[name])}
    for mode in MODES:
        j, n = rate(mode, "jax"), rate(mode, "numpy")
        r = None if j is None or n is None else j / n
        out[f"{mode}_jax_over_numpy_at_B{TARGET_B}"] = {
            "target": TARGETS["jax_over_numpy"], "value": r,
            "pass": None if r is None else bool(r >= TARGETS["jax_over_numpy"])}
    return out


def format_table(results) -> str:
    lines = []
    m = results["machine"]
    lines.append(f"verify benchmark  ({m['cpu_count']} CPUs {m['cpu_model']}, jax {m['jax']} "
                 f"{m['jax_backend']}, numpy {m['numpy']}, float32, S={SUBSTEPS}, "
                 f"{'quick' if results['quick'] else 'full'} run)")
    lines.append(f"load average at start {m['loadavg_start']}, at end {m.get('loadavg_end')}; "
                 f"CPU used by other processes over the run: "
                 f"{m.get('other_cpu_fraction_whole_run')} of the machine (0 = quiet)")
    for workload, wres in results["throughput"].items():
        lines.append("")
        lines.append(f"[{workload}]  H={wres['H']}  dense states verified+costed per second "
                     "(median)")
        lines.append(f"{'mode':6s} {'B':>5s} {'kernel B':>8s} {'JAX':>11s} {'NumPy':>11s} "
                     f"{'JAX/NumPy':>9s} {'NumPy dense':>11s} {'JAX/dense':>9s} "
                     f"{'first call':>10s} {'compile':>8s} {'other CPU':>9s}  verdicts (JAX)")
        for mode, rows in wres["by_mode"].items():
            for row in rows.values():
                j = row["jax"]
                n = row["numpy"]
                ns = "skipped" if n.get("skipped") else f"{n['states_per_s']:.4g}"
                ratio = row["ratio_jax_over_numpy"]
                rs = "-" if ratio is None else f"{ratio:.2f}x"
                nd = row["numpy_dense"]
                nds = "skipped" if nd.get("skipped") else f"{nd['states_per_s']:.4g}"
                rd = row["ratio_jax_over_numpy_dense"]
                rds = "-" if rd is None else f"{rd:.1f}x"
                verd = ", ".join(f"{k} {v}" for k, v in row["verdicts"].items())
                kb = row["kernel_shape"][0]
                kbs = f"{kb}" if kb == row["shape"][0] else f"{row['shape'][0] // kb}x{kb}"
                oc = row.get("other_cpu_fraction")
                ocs = "-" if oc is None else f"{oc:.2f}"
                lines.append(f"{mode:6s} {row['B']:5d} {kbs:>8s} {j['states_per_s']:11.4g} "
                             f"{ns:>11s} {rs:>9s} {nds:>11s} {rds:>9s} {j['first_call_s']:9.2f}s "
                             f"{j['compile_s']:7.2f}s {ocs:>9s}  {verd}")
                for impl in ("numpy", "numpy_dense"):
                    if row[impl].get("skipped"):
                        lines.append(f"{'':13s}({impl} B={row['B']} skipped: "
                                     f"{row[impl]['reason']})")
    ref = results.get("reference")
    lines.append("")
    if ref and "by_mode" in ref:
        lines.append(f"[loop reference, {len(ref['trajectories'])} realistic trajectories "
                     f"({', '.join(ref['kinds'])}), H={ref['H']}]")
        for mode, r in ref["by_mode"].items():
            lines.append(f"{mode:6s} {r['states_per_s']:11.4g} states/s   verdicts agree with "
                         f"JAX: {r['verdicts_agree_with_jax']}")
    else:
        lines.append(f"[loop reference] skipped: {ref}")
    comp = results.get("compile_at_B1024")
    if comp:
        lines.append("")
        lines.append(f"[jit compile time at B={TARGET_B}, realistic, first call minus steady]")
        for mode, c in comp.items():
            lines.append(f"{mode:6s} {c['compile_s']:6.2f} s  ({c['compiles']} programs, backend "
                         f"{c['backend_compile_s']:.2f} s, trace {c['trace_s']:.2f} s, lower "
                         f"{c['lower_s']:.2f} s)")
    s = results.get("stream")
    if s:
        lines.append("")
        lines.append(f"[compiles in a stream: {s['batches']} batches, mode {s['mode']}, "
                     f"B in {s['B_range']}, H in {s['H_range']}, random obstacle subsets]")
        lines.append(f"distinct bucketed batch shapes {s['distinct_bucketed_shapes']} "
                     f"({s['distinct_kernel_shapes']} shapes seen by the jitted programs), "
                     f"batches that compiled {s['batches_that_compiled']}, wall "
                     f"{s['wall_seconds']:.1f} s, other-process CPU {s['other_cpu_fraction']}")
        lines.append(f"kernel compiles {s['kernel_compiles_monitoring']} (jax.monitoring) / "
                     f"{s['compiles_cache_size_total']} (_cache_size delta), backend compile "
                     f"{s['kernel_backend_compile_s']:.1f} s (+ trace "
                     f"{s['compile_seconds']['trace']:.1f} s, lower "
                     f"{s['compile_seconds']['lower']:.1f} s, all functions)")
        lines.append(f"other compiles {s['other_compiles_monitoring']} (eager ops: pack_batch "
                     f"conversions, chunk slicing), {s['other_backend_compile_s']:.2f} s")
        lines.append("by function: " + ", ".join(f"{k.replace('jit(', '').rstrip(')')} {v}"
                                                 for k, v in s["compiles_by_function"].items()))
    lines.append("")
    lines.append(f"[targets at B={TARGET_B}, realistic workload]")
    for name, t in results["targets"].items():
        v = t["value"]
        vs = "not measured" if v is None else f"{v:.4g}"
        verdict = "n/a" if t["pass"] is None else ("PASS" if t["pass"] else "FAIL")
        lines.append(f"{name:36s} target >= {t['target']:<8.3g} got {vs:>12s}  {verdict}")
    lines.append(f"\ntotal wall time {results['wall_seconds']:.0f} s")
    return "\n".join(lines)


def run_benchmark(quick: bool = False, out: str | os.PathLike | None = None, seed: int = 0,
                  stream_batches: int | None = None, stream_mode: str = "exact",
                  log=print) -> dict:
    t_all = time.perf_counter()
    snap_all = CPU.start()
    counter = CompileCounter()
    np_mod = _load(ROOT / "bench" / "numpy_verify.py", "_bench_numpy_verify")
    try:
        ref_mod = _load(ROOT / "tests" / "reference.py", "_tests_reference")
    except Exception as exc:  # noqa: BLE001 - shapely is a dev dependency
        ref_mod = None
        ref_err = repr(exc)
    b_values = B_QUICK if quick else B_FULL
    repeats = 3
    results = {"quick": quick, "seed": seed, "machine": _machine_info()}
    results["workload"] = {
        "object": {"n_vertices": 12, "vertices": i_shape_vertices().tolist(),
                   "description": "I-shape: stem 1.6 x 0.2, long bar 1.0 x 0.2 (+x end), "
                                  "short bar 0.6 x 0.2 (-x end)"},
        "workspace": list(WORKSPACE), "obstacles": door_obstacles().tolist(),
        "limits": {"max_step_lin": LIMITS[0], "max_step_ang": LIMITS[1]},
        "substeps": SUBSTEPS, "poses_per_dense_state": SUBSTEPS + 1, "H": H_DENSE,
        "dtype": "float32",
        "realistic": "left-to-right corridor path, uneven small steps, smooth wobble; kinds "
                     f"{dict(zip(KINDS, KIND_P, strict=True))} (see realistic_trajectories)",
        "random_walk": "uniform start, gaussian steps sigma (0.06, 0.06, 0.05)",
        "timing": "kernels on a batch packed once; median of >= 3 repeats after a warm-up "
                  "call; states/s = B * H / seconds",
    }
    n_max = max(b_values)
    real, kinds = realistic_trajectories(n_max, H_DENSE, seed=seed)
    walk = random_walk_trajectories(n_max, H_DENSE, seed=seed + 1)
    results["workload"]["realistic_kind_counts"] = {k: kinds.count(k) for k in KINDS}

    log("throughput:")
    results["throughput"] = {}
    results["throughput"]["realistic"] = bench_throughput(
        counter, np_mod.numpy_verify, "realistic", real, b_values, MODES, repeats,
        numpy_budget_s=60.0, log=log)
    walk_b = b_values
    results["throughput"]["random_walk"] = bench_throughput(
        counter, np_mod.numpy_verify, "random_walk", walk, walk_b, MODES, repeats,
        numpy_budget_s=60.0, log=log)

    comp = {}
    for mode in MODES:
        row = results["throughput"]["realistic"]["by_mode"][mode].get(str(TARGET_B))
        if row is not None:
            fc = row["jax"]["first_call_compiles"]
            comp[mode] = {"compile_s": row["jax"]["compile_s"],
                          "first_call_s": row["jax"]["first_call_s"],
                          "steady_s": row["jax"]["seconds_median"],
                          "compiles": fc["compiles"], "by_function": fc["by_function"],
                          "backend_compile_s": fc["seconds"]["backend_compile"],
                          "trace_s": fc["seconds"]["trace"], "lower_s": fc["seconds"]["lower"]}
    results["compile_at_B1024"] = comp or None

    log("reference:")
    if ref_mod is not None:
        results["reference"] = bench_reference(ref_mod, real, kinds, MODES,
                                               n_traj=1 if quick else 3, log=log)
    else:
        results["reference"] = {"skipped": ref_err}

    log("stream:")
    n_stream = stream_batches if stream_batches is not None else (3 if quick else 50)
    results["stream"] = bench_stream(counter, n_stream, stream_mode,
                                     b_max=64 if quick else 1024,
                                     h_range=(16, 64) if quick else (16, 256),
                                     seed=seed + 7, log=log)
    counter.close()

    results["targets"] = _targets(results)
    results["machine"]["loadavg_end"] = (list(os.getloadavg()) if hasattr(os, "getloadavg")
                                         else None)
    results["wall_seconds"] = time.perf_counter() - t_all
    results["machine"]["other_cpu_fraction_whole_run"] = CPU.stop(snap_all)
    results["machine"]["kernel_batch_chunk"] = _kernel_chunk()
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(json.dumps(results, indent=1, default=_json_default))
        os.replace(tmp, out)
    return results


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: B in {1, 64}, small compile stream (under ~60 s)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "verify.json"),
                    help="JSON output path (default bench/results/verify.json)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stream-batches", type=int, default=None,
                    help="batches in the compile stream (default 50, --quick 3)")
    ap.add_argument("--stream-mode", choices=MODES, default="exact")
    a = ap.parse_args(argv)
    results = run_benchmark(quick=a.quick, out=a.out, seed=a.seed,
                            stream_batches=a.stream_batches, stream_mode=a.stream_mode)
    print()
    print(format_table(results))
    print(f"\nwrote {a.out}")


if __name__ == "__main__":
    main()
