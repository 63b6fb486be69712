"""Evaluation benchmark: scenes per second and success of every classical policy on the
same ID and OOD scenes, side by side, and the base SmolLM2's speed per answer.

    python bench/eval_bench.py [--quick] [--n-id 10 --n-ood 10] [--out bench/results/eval.json]

Every policy goes through the real harness (narrowpass.eval.harness: answer, parse, densify,
verify), so the time per scene is what `narrowpass eval` costs. JAX compiles happen on a
warm-up scene first and are not counted. Writes JSON and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

POLICIES = ("expert", "astar_full", "prm_subgoal", "rrtconnect", "straight")


def _scenes(n_id: int, n_ood: int, seed: int):
    from geomjax.generator import generate_scenes, load_ranges
    from narrowpass.compose import compose, scene_ranges

    objects = compose("scenes_cmd", []).objects
    out = []
    for split, n in (("id", n_id), ("ood", n_ood)):
        out += list(generate_scenes(load_ranges(scene_ranges(split)), objects, n, seed))
    return out


def _policy_cfg(name: str):
    from omegaconf import OmegaConf

    from narrowpass.compose import compose

    cfg = OmegaConf.to_container(compose("eval_cmd", [f"policy={name}"]), resolve=True)
    return cfg, {"expert": cfg.get("expert"), "planner": cfg["policy"].get("planner"),
                 "prompt": cfg.get("prompt"), "model": cfg.get("model"),
                 "generation": cfg.get("generation")}


def bench_policy(name: str, scenes, warm, log) -> dict:
    from lmpolicy.answer_scoring import scorer_from_cfg
    from narrowpass.eval.harness import EvalSettings, evaluate
    from narrowpass.eval.policies import make_policy

    full, pcfg = _policy_cfg(name)
    scorer = scorer_from_cfg(full)
    try:
        policy = make_policy(name, pcfg, densifier=scorer.plans.densifier,
                             kernel_cfg=scorer.plans.kernel_cfg)
    except Exception as err:  # noqa: BLE001 - e.g. the ompl wheel missing
        return {"skipped": str(err)}
    settings = EvalSettings(batch_size=1, figures=0)
    with tempfile.TemporaryDirectory() as tmp:
        evaluate(policy, [warm], Path(tmp) / "warm", scorer, settings, progress=False,
                 log=lambda *_: None)
        t0 = time.perf_counter()
        metrics = evaluate(policy, scenes, Path(tmp) / name, scorer, settings, progress=False,
                           log=lambda *_: None)
        wall = time.perf_counter() - t0
        records = [json.loads(line) for line in (Path(tmp) / name / "scenes.jsonl").open()]
    plan_s = [r["attempts"][0]["plan_seconds"] for r in records]
    out = {"scenes": len(scenes), "wall_s": wall, "scenes_per_s": len(scenes) / wall,
           "plan_seconds_median": statistics.median(plan_s),
           "plan_seconds_max": max(plan_s),
           "by_split": {k: {"n": v["n"], "success_pct": v["success_pct"],
                            "parse_pct": v["parse_pct"], "reward_mean": v["reward_mean"]}
                        for k, v in metrics["by_split"].items()}}
    log(f"  {name:12s} {out['scenes_per_s']:.3f} scenes/s  "
        + "  ".join(f"{k} {v['success_pct']:.0f}%" for k, v in out["by_split"].items()))
    return out


def bench_llm(scenes, log) -> dict:
    """Base SmolLM2 through the llm policy: time per answer and new tokens per second."""
    from narrowpass.eval.policies import make_policy

    _, pcfg = _policy_cfg("llm")
    t0 = time.perf_counter()
    try:
        policy = make_policy("llm", pcfg)
    except Exception as err:  # noqa: BLE001 - no model here
        return {"skipped": str(err)}
    load_s = time.perf_counter() - t0
    policy.answer(scenes[:1], [None])  # warm-up
    rows = []
    for scene in scenes:
        t0 = time.perf_counter()
        out = policy.answer([scene], [None])[0]
        rows.append((time.perf_counter() - t0, out.info["new_tokens"]))
    t0 = time.perf_counter()
    batch = policy.answer(scenes, [None] * len(scenes))
    batch_s = time.perf_counter() - t0
    secs = [r[0] for r in rows]
    toks = sum(r[1] for r in rows)
    out = {"load_s": load_s, "answers": len(rows),
           "seconds_per_answer_median": statistics.median(secs),
           "new_tokens_per_s_single": toks / sum(secs),
           "batched_seconds_per_answer": batch_s / len(scenes),
           "batched_new_tokens_per_s": sum(o.info["new_tokens"] for o in batch) / batch_s}
    log(f"  llm (SmolLM2-135M, greedy): {out['seconds_per_answer_median']:.1f} s/answer, "
        f"{out['new_tokens_per_s_single']:.1f} tok/s single, "
        f"{out['batched_new_tokens_per_s']:.1f} tok/s batched x{len(scenes)}")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 + 3 scenes, 2 LLM answers")
    ap.add_argument("--n-id", type=int, default=10)
    ap.add_argument("--n-ood", type=int, default=10)
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--no-llm", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "eval.json"))
    a = ap.parse_args(argv)
    n_id, n_ood = (3, 3) if a.quick else (a.n_id, a.n_ood)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    scenes = _scenes(n_id, n_ood, a.seed)
    warm = _scenes(1, 0, a.seed + 1)[0]
    t_all = time.perf_counter()
    results = {"machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                           "loadavg_start": os.getloadavg()},
               "scenes": {"id": n_id, "ood": n_ood, "seed": a.seed}, "policies": {}}
    print(f"eval benchmark: {n_id} ID + {n_ood} OOD scenes (seed {a.seed})")
    for name in a.policies.split(","):
        results["policies"][name] = bench_policy(name, scenes, warm, print)
    if not a.no_llm:
        results["llm"] = bench_llm(scenes[: 2 if a.quick else 4], print)
    results["wall_seconds"] = time.perf_counter() - t_all
    results["machine"]["loadavg_end"] = os.getloadavg()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print()
    print(f"{'policy':12s} {'scenes/s':>9s} {'plan s (med)':>12s} {'ID success':>10s} "
          f"{'OOD success':>11s}")
    for name, r in results["policies"].items():
        if "skipped" in r:
            print(f"{name:12s} skipped: {r['skipped']}")
            continue
        s = r["by_split"]
        print(f"{name:12s} {r['scenes_per_s']:9.3f} {r['plan_seconds_median']:12.3f} "
              f"{s.get('id', {}).get('success_pct', float('nan')):9.0f}% "
              f"{s.get('ood', {}).get('success_pct', float('nan')):10.0f}%")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
