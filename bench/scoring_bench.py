"""Scoring benchmark: answers scored per second, grouped vs one at a time, side by side.

    python bench/scoring_bench.py [--scenes 8] [--groups 1,4,8,16] [--out bench/results/scoring.json]

The GRPO reward scores G sampled completions of one prompt; this measures the shared
pipeline (lmpolicy.answer_scoring: parse + densify + verify) on such groups. The answers are
model-like samples: K waypoints per opening across each corridor with Gaussian noise
(sigma 0.08 m, 0.15 rad), one in eight of them made unparseable. For every G the same
answers are scored (a) as one group, ``score_texts(scene, texts)``, and (b) one at a time,
G calls; which goes first alternates per scene so that load noise hits both alike. In the
``cold`` rows each timed run starts from a cold scene (the densifier's per-scene lattice
cache cleared), as a GRPO step meets a new prompt; in (b) the G calls share the lattice
the first one built. In the ``warm`` rows the scene's lattice is already cached (a prompt
seen again within the LRU's reach).
Kernels are compiled by warm-up passes that are not timed. The time split (densify vs
verify vs parse) is measured inside the grouped runs.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from cpu_monitor import CpuMonitor  # noqa: E402


def sample_answers(scene, g: int, rng: np.random.Generator) -> list[str]:
    """``g`` model-like CSV answers for ``scene`` (noisy corridor-centre waypoints)."""
    k = scene.waypoints_per_opening
    texts = []
    for i in range(g):
        rows = []
        for opening in scene.openings:
            xs = np.linspace(opening.x[0] - 0.3, opening.x[1] + 0.3, k)
            for x in xs:
                rows.append([x + rng.normal(0, 0.08), sum(opening.y) / 2 + rng.normal(0, 0.08),
                             rng.normal(0, 0.15)])
        text = "x,y,phi\n" + "\n".join(",".join(f"{v:.3f}" for v in r) for r in rows)
        if i % 8 == 7:
            text = "Here is the plan:\n" + text  # extra text: unparseable
        texts.append(text)
    return texts


class Timers:
    """Wall time spent in the densifier and the verifier (wrapped methods)."""

    def __init__(self, scorer):
        self.densify = self.verify = 0.0
        plans = scorer.plans
        densifier, verifier = plans.densifier, plans.verifier
        dm, vv = densifier.densify_many, verifier.verify

        def densify_many(*a, **k):
            t0 = time.perf_counter()
            try:
                return dm(*a, **k)
            finally:
                self.densify += time.perf_counter() - t0

        def verify(*a, **k):
            t0 = time.perf_counter()
            try:
                return vv(*a, **k)
            finally:
                self.verify += time.perf_counter() - t0

        densifier.densify_many, verifier.verify = densify_many, verify

    def reset(self):
        self.densify = self.verify = 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--groups", default="1,4,8,16")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--warm-passes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "scoring.json"))
    args = ap.parse_args()

    from geomjax.generator import generate_scenes, load_ranges
    from lmpolicy.answer_scoring import scorer_from_cfg
    from narrowpass.compose import compose, scene_ranges

    cfg = compose("eval_cmd", ["runtime.compile_cache=null"])
    objects = compose("scenes_cmd", []).objects
    scenes = list(generate_scenes(load_ranges(scene_ranges("id")), objects, args.scenes, args.seed))
    scorer = scorer_from_cfg(cfg)
    timers = Timers(scorer)
    rng = np.random.default_rng(args.seed)
    groups = [int(g) for g in args.groups.split(",")]
    t0 = time.perf_counter()
    for _ in range(args.warm_passes):  # warm: kernels compiled for the shapes these groups produce
        for scene in scenes:
            for g in groups:
                texts = sample_answers(scene, g, rng)
                scorer.plans.densifier.clear_cache()
                scorer.score_texts(scene, texts)
                scorer.plans.densifier.clear_cache()
                for t in texts:
                    scorer.score_texts(scene, [t])
    warm_s = time.perf_counter() - t0
    monitor = CpuMonitor()
    results = []
    for g, condition in [(g, c) for c in ("cold", "warm") for g in groups]:
        answers = {s.id: sample_answers(s, g, np.random.default_rng([args.seed, g, k]))
                   for k, s in enumerate(scenes)}
        grouped = single = 0.0
        split = {"densify": 0.0, "verify": 0.0, "total": 0.0}
        agree = True
        snap = monitor.start()
        for _ in range(args.repeats):
            for k, scene in enumerate(scenes):
                texts = answers[scene.id]
                runs = [("grouped", lambda s=scene, t=texts: scorer.score_texts(s, t)),
                        ("single", lambda s=scene, t=texts: [scorer.score_texts(s, [x])[0] for x in t])]
                got = {}
                for name, fn in (runs if k % 2 == 0 else runs[::-1]):
                    if condition == "cold":  # a new prompt; "warm": its lattice is cached
                        scorer.plans.densifier.clear_cache()
                    timers.reset()
                    t1 = time.perf_counter()
                    got[name] = fn()
                    dt = time.perf_counter() - t1
                    if name == "grouped":
                        grouped += dt
                        split["densify"] += timers.densify
                        split["verify"] += timers.verify
                        split["total"] += dt
                    else:
                        single += dt
                together, alone = got["grouped"], got["single"]
                agree &= all(a.verdict == b.verdict for a, b in zip(alone, together, strict=True))
        other = monitor.stop(snap)
        n = g * len(scenes) * args.repeats
        row = {"G": g, "condition": condition, "answers": n, "grouped_answers_per_s": n / grouped,
               "single_answers_per_s": n / single, "speedup": single / grouped,
               "grouped_ms_per_group": 1000 * grouped / (len(scenes) * args.repeats),
               "share_densify": split["densify"] / split["total"],
               "share_verify": split["verify"] / split["total"],
               "share_parse_and_rest": 1 - (split["densify"] + split["verify"]) / split["total"],
               "same_verdicts": bool(agree), "other_cpu_load": other}
        results.append(row)
        print(f"{condition} G={g:3d}  grouped {row['grouped_answers_per_s']:8.1f}/s  one-by-one "
              f"{row['single_answers_per_s']:8.1f}/s  speedup {row['speedup']:.2f}x  "
              f"densify {100 * row['share_densify']:.0f}%  verify {100 * row['share_verify']:.0f}%  "
              f"(other load {other})", flush=True)
    import jax

    out = {"benchmark": "scoring", "scenes": len(scenes), "repeats": args.repeats,
           "densify": dict(cfg.densify), "verifier": dict(cfg.verifier), "warm_up_s": warm_s,
           "results": results,
           "machine": {"python": platform.python_version(), "cpus": __import__("os").cpu_count(),
                       "jax": jax.__version__, "platform": platform.platform()}}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
