"""Benchmark of the classical planner baselines: success and time per scene, ID and OOD.

For each planner (``prm_subgoal``; ``rrtconnect`` when OMPL is installed) and split, it
plans ``n`` generated scenes (conf/scene_ranges/<split>.yaml, seed 0) with the planner's
default config (conf/baselines/<name>.yaml) and seed 0, and verifies every returned path
with :class:`geomjax.verifier.Verifier` (exact mode, independent of the planner's own
check). Reported per planner and split: planner-ok %, verified-feasible % (of all scenes),
failure reasons, and planning seconds per scene (mean, median, max; one-time JIT warmup
excluded and reported apart). ``ok`` that does not verify is counted as ``ok_not_feasible``
and must be 0.

Usage::

    python bench/planners_bench.py                 # 20 ID + 20 OOD, writes bench/results/planners.json
    python bench/planners_bench.py --n 5 --out /tmp/p.json
    python bench/planners_bench.py --planners prm_subgoal
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from geomjax.baselines import make_planner
from geomjax.generator import generate_scenes, load_ranges
from geomjax.verifier import Case, Verifier
from narrowpass.compose import compose, config_node, scene_ranges

ROOT = Path(__file__).resolve().parents[1]


def planner_config(name: str) -> dict:
    return config_node("baselines", name)


def run(planners: list[str], n: int, out: Path | None) -> dict:
    objects = compose("scenes_cmd", []).objects
    scenes = {split: list(generate_scenes(load_ranges(scene_ranges(split)), objects, n, 0))
              for split in ("id", "ood")}
    verifier = Verifier()
    results: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                 "load_avg_1m": os.getloadavg()[0]},
                     "n_per_split": n, "seed": 0, "planners": {}}
    for name in planners:
        try:
            planner = make_planner(name, planner_config(name))
        except ImportError as err:
            results["planners"][name] = {"skipped": str(err)}
            continue
        t0 = time.perf_counter()
        warm = planner.warmup(scenes["id"][0])
        per_split = {"warmup_s": round(time.perf_counter() - t0, 2)}
        for split, items in scenes.items():
            secs, reasons, ok, feasible, bad_ok = [], Counter(), 0, 0, 0
            rows = []
            for scene in tqdm(items, desc=f"{name} {split}", unit="scene"):
                res = planner.plan(scene, seed=0)
                verdict = (verifier.verify([Case(scene, res.states)])[0]
                           if res.states is not None else None)
                is_feasible = bool(verdict and verdict["feasible"])
                ok += res.ok
                feasible += res.ok and is_feasible
                bad_ok += res.ok and not is_feasible
                secs.append(res.seconds)
                reasons[res.reason or "ok"] += 1
                rows.append({"id": scene.id, "object": scene.object.name,
                             "openings": len(scene.openings), "ok": res.ok,
                             "reason": res.reason, "seconds": round(res.seconds, 3),
                             "verdict": verdict and verdict["violation"]})
            per_split[split] = {
                "ok_pct": 100.0 * ok / len(items),
                "success_pct": 100.0 * feasible / len(items),
                "ok_not_feasible": bad_ok,
                "reasons": dict(reasons),
                "seconds_mean": round(statistics.mean(secs), 3),
                "seconds_median": round(statistics.median(secs), 3),
                "seconds_max": round(max(secs), 3),
                "scenes_per_s": round(len(secs) / sum(secs), 3),
                "scenes": rows,
            }
        per_split["warmup_s"] = round(max(per_split["warmup_s"], warm), 2)
        results["planners"][name] = per_split
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=1) + "\n")
    return results


def table(results: dict) -> str:
    lines = [f"{'planner':12s} {'split':5s} {'ok%':>6s} {'succ%':>6s} {'s/scene':>8s} "
             f"{'median':>7s} {'max':>6s}  reasons"]
    for name, res in results["planners"].items():
        if "skipped" in res:
            lines.append(f"{name:12s} skipped: {res['skipped']}")
            continue
        for split in ("id", "ood"):
            r = res[split]
            lines.append(f"{name:12s} {split:5s} {r['ok_pct']:6.1f} {r['success_pct']:6.1f} "
                         f"{r['seconds_mean']:8.2f} {r['seconds_median']:7.2f} "
                         f"{r['seconds_max']:6.2f}  {r['reasons']}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20, help="scenes per split")
    parser.add_argument("--planners", nargs="+", default=["prm_subgoal", "rrtconnect"])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "planners.json")
    args = parser.parse_args()
    results = run(args.planners, args.n, args.out)
    print(table(results))


if __name__ == "__main__":
    main()
