"""Benchmark of the densifier and the expert (writes bench/results/densify.json).

What is measured (after a warm-up that compiles the kernels; float32, exact collision):

* the expert on generated ID and OOD scenes (own seeds): solve rate, failures by reason,
  median and p95 seconds per scene (whole-scene plan + extraction + densify + verify);
* densifying one expert plan of a 3-opening ID scene (9 waypoints, 10 segments):
  - ``cold``: a new Densifier, so the time includes building the scene's lattice
    (pose occupancy) and the edges its searches check;
  - ``warm``: the same plan again on that Densifier (the scene's lattice cached);
  - ``warm_perturbed``: G = 8 jittered copies of the plan (sigma 3 cm, 0.03 rad) on the
    warm Densifier: different waypoints on a cached scene, as for the G completions of
    one prompt;
  median and p95 seconds per plan, and plans per CPU-second (process CPU time, all
  threads: "plans per second per core");
* targets: warm median <= 50 ms per plan; expert solves >= 95 % of ID scenes (OOD reported).

Usage::

    python bench/densify_bench.py            # about 3-5 minutes on 2 cores
    python bench/densify_bench.py --quick    # about a minute (fewer scenes and plans)
    python bench/densify_bench.py --out /tmp/d.json --jax-cache auto
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from narrowpass.compose import scene_ranges

ROOT = Path(__file__).resolve().parent.parent
for _path in (ROOT, ROOT / "bench"):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

from omegaconf import OmegaConf  # noqa: E402

from geomjax.densify import Densifier, DensifyConfig, verify_dense  # noqa: E402
from geomjax.expert import Expert, ExpertConfig  # noqa: E402
from geomjax.generator import generate_scenes, load_ranges  # noqa: E402

CONF = ROOT / "conf"
SEEDS = {"warmup": 9000, "id": 9001, "ood": 9002, "jitter": 9003}


from cpu_monitor import CpuMonitor  # noqa: E402

CPU = CpuMonitor()


def scenes(split: str, n: int, seed: int):
    ranges = load_ranges(scene_ranges(split))
    objects = OmegaConf.to_container(OmegaConf.load(CONF / "objects" / "default.yaml"))
    return list(generate_scenes(ranges, objects, n, seed))


def summary(values: list[float]) -> dict:
    if not values:
        return {"n": 0, "median": None, "p95": None, "mean": None}
    arr = np.asarray(values)
    return {"n": len(values), "median": float(np.median(arr)), "p95": float(np.percentile(arr, 95)),
            "mean": float(arr.mean())}


def bench_expert(split: str, items, log) -> tuple[dict, list]:
    expert = Expert(ExpertConfig(), Densifier())
    rows, solved = [], []
    snap = CPU.start()
    for k, scene in enumerate(items):
        result = expert.solve(scene)
        rows.append({"id": scene.id, "object": scene.object.name, "openings": len(scene.openings),
                     "ok": result.ok, "reason": result.reason, "seconds": result.seconds,
                     "expansions": result.expansions})
        if result.ok:
            solved.append((scene, result.waypoints))
        expert.densifier.clear_cache()
        if (k + 1) % 10 == 0:
            log(f"  expert {split}: {k + 1}/{len(items)}")
    failures: dict[str, int] = {}
    for r in rows:
        if not r["ok"]:
            failures[r["reason"]] = failures.get(r["reason"], 0) + 1
    out = {
        "scenes": len(rows),
        "solved": sum(r["ok"] for r in rows),
        "solve_rate": sum(r["ok"] for r in rows) / max(len(rows), 1),
        "failures": failures,
        "seconds_per_scene": summary([r["seconds"] for r in rows]),
        "expansions_per_scene": summary([float(r["expansions"]) for r in rows]),
        "other_cpu_fraction": CPU.stop(snap),
        "rows": rows,
    }
    return out, solved


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    value = fn()
    return value, time.perf_counter() - t0, time.process_time() - c0


def bench_densify(plans, repeats: int, g: int) -> dict:
    rng = np.random.default_rng(SEEDS["jitter"])
    cold, warm, pert = [], [], []
    cpu = {"cold": 0.0, "warm": 0.0, "warm_perturbed": 0.0}
    feasible = {"warm": 0, "warm_perturbed": 0}
    verified = {"warm": 0, "warm_perturbed": 0}
    snap = CPU.start()
    for scene, wps in plans:
        densifier = Densifier()
        dense, wall, c = timed(lambda d=densifier, s=scene, w=wps: d.densify(s, w))
        cold.append(wall)
        cpu["cold"] += c
        for _ in range(repeats):
            again, wall, c = timed(lambda d=densifier, s=scene, w=wps: d.densify(s, w))
            warm.append(wall)
            cpu["warm"] += c
            assert np.array_equal(again.states, dense.states)  # the cache never changes results
        feasible["warm"] += verify_dense(scene, [dense])[0]["feasible"]
        verified["warm"] += 1
        jittered = [wps + np.column_stack([rng.normal(0, 0.03, (len(wps), 2)),
                                           rng.normal(0, 0.03, len(wps))]) for _ in range(g)]
        outs = []
        for jw in jittered:
            out, wall, c = timed(lambda d=densifier, s=scene, w=jw: d.densify(s, w))
            pert.append(wall)
            cpu["warm_perturbed"] += c
            outs.append(out)
        verdicts = verify_dense(scene, outs)
        feasible["warm_perturbed"] += sum(v["feasible"] for v in verdicts)
        verified["warm_perturbed"] += len(verdicts)
    counts = {"cold": len(cold), "warm": len(warm), "warm_perturbed": len(pert)}
    return {
        "plans": len(plans),
        "cold": summary(cold),
        "warm": summary(warm),
        "warm_perturbed": summary(pert),
        "plans_per_cpu_second": {k: (counts[k] / cpu[k] if cpu[k] > 0 else None) for k in cpu},
        "plans_per_wall_second": {
            "cold": 1.0 / statistics.median(cold) if cold else None,
            "warm": 1.0 / statistics.median(warm) if warm else None,
            "warm_perturbed": 1.0 / statistics.median(pert) if pert else None,
        },
        "feasible_fraction": {k: feasible[k] / max(verified[k], 1) for k in feasible},
        "other_cpu_fraction": CPU.stop(snap),
    }


def machine_info() -> dict:
    import jax

    model = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu_count": os.cpu_count(),
        "cpu_model": model,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "jax_compilation_cache_dir": jax.config.jax_compilation_cache_dir,
        "loadavg_start": list(os.getloadavg()),
    }


def format_table(res: dict) -> str:
    d, e = res["densify"], res["expert"]
    ms = lambda v: "-" if v is None else f"{1000 * v:8.1f}"  # noqa: E731
    lines = [
        f"densify one expert plan (3 openings, {d['plans']} plans)   median ms    p95 ms   plans/CPU-s",
    ]
    for key in ("cold", "warm", "warm_perturbed"):
        rate = d["plans_per_cpu_second"][key]
        lines.append(f"  {key:16s}                            {ms(d[key]['median'])}  {ms(d[key]['p95'])}"
                     f"   {rate:8.1f}" if rate else f"  {key:16s} -")
    lines.append(f"  feasible after densify: warm {d['feasible_fraction']['warm']:.3f}, "
                 f"perturbed {d['feasible_fraction']['warm_perturbed']:.3f}")
    lines.append("expert            scenes  solved  rate    median s   p95 s   failures")
    for split in ("id", "ood"):
        s = e[split]
        lines.append(f"  {split:4s}            {s['scenes']:6d}  {s['solved']:6d}  {s['solve_rate']:.3f}"
                     f"   {s['seconds_per_scene']['median']:7.3f}  {s['seconds_per_scene']['p95']:6.3f}"
                     f"   {s['failures'] or '-'}")
    for name, t in res["targets"].items():
        lines.append(f"target {name}: {t['value']} vs {t['target']} -> {'PASS' if t['pass'] else 'FAIL'}")
    lines.append(f"warm-up (compiles) {res['warmup_seconds']:.1f} s, total {res['wall_seconds']:.1f} s, "
                 f"other-process CPU {res['machine']['other_cpu_fraction_whole_run']}")
    return "\n".join(lines)


def run_benchmark(quick: bool = False, out: str | os.PathLike | None = None,
                  n_id: int | None = None, n_ood: int | None = None,
                  n_plans: int | None = None, jax_cache: str | None = None) -> dict:
    from narrowpass.data.demos import resolve_cache_dir, use_compilation_cache

    use_compilation_cache(resolve_cache_dir(jax_cache))
    t_all = time.perf_counter()
    snap_all = CPU.start()
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    n_id = n_id or (10 if quick else 80)
    n_ood = n_ood or (10 if quick else 80)
    n_plans = n_plans or (5 if quick else 25)
    repeats, g = (3, 4) if quick else (5, 8)
    log("warm-up (compiles the kernels) ...")
    t0 = time.perf_counter()
    warm_expert = Expert()
    for scene in scenes("id", 2, SEEDS["warmup"]) + scenes("ood", 1, SEEDS["warmup"]):
        result = warm_expert.solve(scene)
        if result.ok:
            verify_dense(scene, [result.dense])
    warmup = time.perf_counter() - t0
    results: dict = {"quick": quick, "seeds": SEEDS, "machine": machine_info(),
                     "config": {"densify": DensifyConfig().__dict__,
                                "expert": {k: list(v) if isinstance(v, tuple) else v
                                           for k, v in ExpertConfig().__dict__.items()}},
                     "warmup_seconds": warmup, "expert": {}}
    solved = {}
    for split, n in (("id", n_id), ("ood", n_ood)):
        log(f"expert on {n} {split} scenes ...")
        results["expert"][split], solved[split] = bench_expert(split, scenes(split, n, SEEDS[split]), log)
    plans = [(s, w) for s, w in solved["id"] if len(s.openings) == 3][:n_plans]
    log(f"densify timing on {len(plans)} expert plans ...")
    results["densify"] = bench_densify(plans, repeats, g)
    results["targets"] = {
        "warm_densify_median_s": {"target": 0.05, "value": results["densify"]["warm"]["median"],
                                  "pass": (results["densify"]["warm"]["median"] or 1e9) <= 0.05},
        "expert_id_solve_rate": {"target": 0.95, "value": results["expert"]["id"]["solve_rate"],
                                 "pass": results["expert"]["id"]["solve_rate"] >= 0.95},
        "expert_ood_solve_rate": {"target": "reported", "value": results["expert"]["ood"]["solve_rate"],
                                  "pass": True},
    }
    results["machine"]["loadavg_end"] = list(os.getloadavg())
    results["machine"]["other_cpu_fraction_whole_run"] = CPU.stop(snap_all)
    results["wall_seconds"] = time.perf_counter() - t_all
    out = Path(out) if out else ROOT / "bench" / "results" / "densify.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1, default=float) + "\n")
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer scenes and plans (~1 min)")
    parser.add_argument("--out", default=None, help="JSON path (default bench/results/densify.json)")
    parser.add_argument("--n-id", type=int, default=None, help="ID scenes for the expert")
    parser.add_argument("--n-ood", type=int, default=None, help="OOD scenes for the expert")
    parser.add_argument("--n-plans", type=int, default=None, help="expert plans to densify")
    parser.add_argument("--jax-cache", default=None,
                        help="persistent compilation cache: auto, a folder, or none (default)")
    args = parser.parse_args(argv)
    results = run_benchmark(args.quick, args.out, args.n_id, args.n_ood, args.n_plans, args.jax_cache)
    print(format_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
