"""``narrowpass demo``: generate small ID and OOD sets, verify straight-line plans, draw.

A newcomer's first run: it touches the scene generator, the JSONL contracts, the
streaming verifier and the figures, at a scale that takes seconds on a laptop CPU.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from geomjax.generator import generate_scenes, load_ranges
from geomjax.plot import save_scene_grid
from geomjax.scene import load_scenes, save_scenes
from geomjax.verifier import Verifier, kernel_config, straight_line, verify_file


def run_demo(cfg, ranges_by_split) -> dict:
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for split, n in (("id", int(cfg.n_id)), ("ood", int(cfg.n_ood))):
        ranges = load_ranges(ranges_by_split[split])
        paths[split] = out / f"scenes_{split}.jsonl"
        save_scenes(generate_scenes(ranges, cfg.objects, n, int(cfg.seed)), paths[split])
        print(f"wrote {n} {split} scenes to {paths[split]}")

    scenes = load_scenes(paths["id"]) + load_scenes(paths["ood"])
    cases_path = out / "straight_cases.jsonl"
    with cases_path.open("w") as handle:
        for scene in scenes:
            record = {"scene": scene.model_dump(mode="json"),
                      "states": straight_line(scene).round(6).tolist()}
            handle.write(json.dumps(record) + "\n")
    verdicts_path = out / "straight_verdicts.jsonl"
    verifier = Verifier(kernel_config(cfg.verifier, cfg.reward), dtype=str(cfg.verifier.dtype))
    verify_file(cases_path, verdicts_path, verifier, progress=False)
    verdicts = [json.loads(line) for line in verdicts_path.read_text().splitlines()]
    tally = Counter(v["violation"] or "feasible" for v in verdicts)
    mean_reward = sum(v["reward"] for v in verdicts) / len(verdicts)
    print(f"verified {len(verdicts)} straight-line trajectories -> {verdicts_path}")
    print("  verdicts: " + ", ".join(f"{k}={v}" for k, v in sorted(tally.items())))
    print(f"  mean reward: {mean_reward:.4f}")

    k = int(cfg.plot_scenes)
    shown = scenes[: k // 2] + load_scenes(paths["ood"])[: k - k // 2]
    figure = save_scene_grid(shown, out / "scenes.png",
                             trajectories=[straight_line(s) for s in shown])
    print(f"figure: {figure}")
    return {"verdicts": dict(tally), "mean_reward": mean_reward}
