"""Collect SFT / GRPO learning rows from evaluation folders into bench/results/sft_learning.json.

The learning runs are long (minutes each on 2 cores) and were run one by one
(``narrowpass sft ... prompt=compact`` then ``narrowpass eval policy=llm ...``); this script
only gathers what their ``metrics.json`` say, with each run's recipe from its
``config.json``, so the figures in the issue notes come from files, not from memory::

    python bench/sft_learning.py --eval /tmp/s10/eval --runs /tmp/s10/runs \\
        --labels p60b,fd60b,p60e8,fd60e8,fd60n2,b60e8,... --wall p60b=484,fd60b=612,...
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
from pathlib import Path

RECIPE_KEYS = ("limit", "epochs", "lr", "batch_size", "grad_accum", "threads", "gradient_checkpointing",
               "seed", "failure_notes", "notes_max_prompts")


def _recipe(runs: Path, label: str) -> dict | None:
    """The SFT recipe of the run behind ``label`` (a ``-exact`` label reuses its adapter)."""
    for name in (label, label.removesuffix("-exact")):
        config = runs / name / "config.json"
        if config.is_file():
            cfg = json.loads(config.read_text())
            sft = cfg.get("sft") or {}
            prompt = cfg.get("prompt") or {}
            recipe = {"run": name, "prompt": prompt.get("template"),
                      "answer_strip_zeros": prompt.get("answer_strip_zeros", True),
                      **{k: sft.get(k) for k in RECIPE_KEYS}}
            log = runs / name / "log.csv"
            if log.is_file():  # optimizer steps and their summed time (model load and note refreshes excluded)
                with log.open() as handle:
                    steps = list(csv.DictReader(handle))
                recipe["steps"] = len(steps)
                recipe["step_seconds"] = round(sum(float(r["seconds"]) for r in steps), 1)
            return recipe
    return None


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eval", required=True, help="the eval out= folder holding one folder per label")
    parser.add_argument("--runs", required=True, help="the folder holding the sft runs")
    parser.add_argument("--labels", required=True, help="comma list of eval labels")
    parser.add_argument("--wall", default="", help="label=seconds,...: training wall-clock times measured "
                        "with /usr/bin/time while the run had the machine to itself")
    parser.add_argument("--out", default="bench/results/sft_learning.json")
    args = parser.parse_args(argv)
    wall = {}
    for item in filter(None, args.wall.split(",")):
        label, _, seconds = item.partition("=")
        try:
            wall[label] = float(seconds)
        except ValueError:
            parser.error(f"--wall {item!r}: expected label=seconds")
    rows = []
    for label in args.labels.split(","):
        metrics = Path(args.eval) / label / "metrics.json"
        if not metrics.is_file():
            raise SystemExit(f"{metrics}: no such file (evaluate label {label} first)")
        data = json.loads(metrics.read_text())
        rows.append({"label": label, "recipe": _recipe(Path(args.runs), label),
                     "by_split": data["by_split"]})
        if label in wall:
            rows[-1]["train_wall_s_alone"] = wall[label]
    result = {"machine": {"platform": platform.platform(), "python": platform.python_version()},
              "settings": vars(args), "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    for row in rows:
        s = row["by_split"].get("id") or row["by_split"]["all"]
        print(f"{row['label']:>14}: n={s['n']} parse {s['parse_pct']:.0f}% success {s['success_pct']:.0f}% "
              f"reward {s['reward_mean']:.3f}")
    return result


if __name__ == "__main__":
    main()
