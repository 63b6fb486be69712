"""Difficulty of the scene distribution (issue 9): baseline success under both densifiers.

    python bench/difficulty_bench.py --id data/id.jsonl --ood data/ood.jsonl \
        [--planner-n 30] [--rrt-budget 5] [--out bench/results/difficulty.json]

Scene files are certified scene sets from ``narrowpass scenes`` (each scene carries its
certificate). Rows: ``opening_centres``, ``opening_best_heading``, ``straight`` (K x
openings waypoints on the start-goal line through the densifier), ``expert`` (solved
anew), ``certificate`` (the stored certificate re-densified and re-verified) under
``densify=local`` and ``densify=search``; the dense-state planners (``straight`` dense,
``astar_full``, ``prm_subgoal`` at its default budget, ``rrtconnect`` at ``--rrt-budget``
seconds) do not go through a densifier and are run once, on the first ``--planner-n``
scenes of each split (they cost up to their budget per scene). Verification is exact mode.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _densifier(name: str):
    from geomjax.densify import Densifier, DensifyConfig
    from narrowpass.compose import compose

    preset = compose("densify_cmd", [f"densify={name}"], allow_missing=True).densify
    return Densifier(DensifyConfig.from_cfg(preset))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--id", default=None)
    ap.add_argument("--ood", default=None)
    ap.add_argument("--planner-n", type=int, default=30)
    ap.add_argument("--rrt-budget", type=float, default=5.0)
    ap.add_argument("--skip", default="", help="comma-separated rows to skip")
    ap.add_argument("--out", default=str(ROOT / "bench/results/difficulty.json"))
    args = ap.parse_args()

    from geomjax.baselines.openings import opening_best_heading_waypoints, opening_centres_waypoints
    from geomjax.densify import verify_dense
    from geomjax.expert import Expert, ExpertConfig
    from geomjax.kernels import KernelConfig
    from geomjax.scene import load_scenes
    from narrowpass.compose import config_node
    from narrowpass.eval.policies import make_policy, straight_waypoints

    skip = set(filter(None, args.skip.split(",")))
    kernel = KernelConfig(collision="exact")
    dens = {name: _densifier(name) for name in ("local", "search")}
    expert_cfg = ExpertConfig()
    splits = {k: load_scenes(v) for k, v in (("id", args.id), ("ood", args.ood)) if v}
    table: dict[str, dict] = {}

    def record(row: str, split: str, ok: list[bool], seconds: list[float], extra=None):
        cell = {"success": float(np.mean(ok)) if ok else None, "n": len(ok), "solved": int(sum(ok)),
                "seconds_median": float(np.median(seconds)) if seconds else None}
        if extra:
            cell.update(extra)
        table.setdefault(row, {})[split] = cell
        print(f"{row:36s} {split:4s} {cell['solved']:4d}/{cell['n']:<4d} "
              f"median {cell['seconds_median'] or 0:.2f}s", flush=True)

    waypoint_rows = {
        "opening_centres": opening_centres_waypoints,
        "opening_best_heading": opening_best_heading_waypoints,
        "straight_through_densifier": straight_waypoints,
    }
    for split, scenes in splits.items():
        for dname, densifier in dens.items():
            for row, fn in waypoint_rows.items():
                if row in skip or f"{row} [densify={dname}]" in skip:
                    continue
                ok, secs = [], []
                for scene in scenes:
                    t0 = time.perf_counter()
                    dense = densifier.densify(scene, fn(scene))
                    ok.append(verify_dense(scene, [dense], kernel)[0]["feasible"])
                    secs.append(time.perf_counter() - t0)
                record(f"{row} [densify={dname}]", split, ok, secs)
            if "certificate" not in skip:
                ok = []
                for scene in scenes:
                    wps = np.asarray(scene.certificate["waypoints"])
                    ok.append(verify_dense(scene, [densifier.densify(scene, wps)], kernel)[0]["feasible"])
                record(f"certificate [densify={dname}]", split, ok, [])
            if "expert" not in skip and f"expert [densify={dname}]" not in skip:
                expert = Expert(expert_cfg, densifier)
                ok, secs = [], []
                for scene in scenes:
                    r = expert.solve(scene)
                    densifier.clear_cache()
                    ok.append(bool(r.ok))
                    secs.append(r.seconds)
                record(f"expert [densify={dname}]", split, ok, secs)
        planners = {
            "straight (dense)": ("straight", {"planner": {"through_densifier": False}}),
            "astar_full": ("astar_full", {"planner": {"heuristic_weight": 1.5},
                                          "expert": dict(expert_cfg.__dict__)}),
            "prm_subgoal": ("prm_subgoal", {"planner": config_node("baselines", "prm_subgoal")}),
            "rrtconnect": ("rrtconnect", {"planner": {**config_node("baselines", "rrtconnect"),
                                                      "time_budget_s": args.rrt_budget}}),
        }
        sub = scenes[: args.planner_n]
        for row, (name, cfg) in planners.items():
            if name in skip:
                continue
            n_scenes = scenes if name == "straight" else sub
            try:
                policy = make_policy(name, cfg, densifier=dens["search"], kernel_cfg=kernel)
            except Exception as err:  # noqa: BLE001  (a planner missing here is reported)
                table.setdefault(row, {})[split] = {"error": str(err)}
                continue
            ok, secs = [], []
            for scene in n_scenes:
                t0 = time.perf_counter()
                out = policy.answer([scene], [None])[0]
                secs.append(time.perf_counter() - t0)
                if out.states is None:
                    ok.append(False)
                    continue
                ok.append(bool(verify_dense(scene, [out.states], kernel)[0]["feasible"]))
            record(row, split, ok, secs)
    result = {"scenes": {k: str(v) for k, v in (("id", args.id), ("ood", args.ood)) if v},
              "n": {k: len(v) for k, v in splits.items()}, "planner_n": args.planner_n,
              "rrt_budget_s": args.rrt_budget, "verifier": "exact", "table": table}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
