"""SFT on one GPU, sized to finish in under 8 minutes: throughput and a short learning run.

    python bench/sft_gpu.py --data data/demos/train.jsonl [--eval data/demos/eval_id.jsonl]
                            [--out bench/results/sft_gpu.json]

NOT RUN YET: no GPU was lent when this was written. What it does, in order (each part
has its own time cap and the script writes what it has after each part):

1. throughput: ``trainer.sft.train`` with SmolLM2-135M, LoRA r 16 on all projections,
   batch 8 x 1, bf16, 20 steps (the first not counted): tokens/s from log.csv;
2. learning: ``sft=gpu`` scaled down (``sft.limit=200 sft.epochs=3``) plain and
   failure-driven (``sft.notes_max_prompts=64``), about 3 minutes each;
3. eval of both adapters on the first 50 ID scenes (greedy, batch 32), Parse/Success.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def narrowpass(args: list[str], timeout: float) -> tuple[float, str]:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "narrowpass", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)
    if proc.returncode:
        raise SystemExit(f"narrowpass {' '.join(args)} failed:\n{proc.stderr[-3000:]}")
    return time.perf_counter() - start, proc.stdout


def main() -> None:
    import torch

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/demos/train.jsonl")
    parser.add_argument("--eval", default="data/demos/eval_id.jsonl")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "sft_gpu.json"))
    args = parser.parse_args()
    if not torch.cuda.is_available():
        raise SystemExit("sft_gpu.py: no CUDA device")
    out = Path(args.out)
    result: dict = {"device": torch.cuda.get_device_name(0)}

    def save() -> None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1) + "\n")

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "tput"
        secs, _ = narrowpass(["sft", f"data={args.data}", f"out={run}", "sft=gpu", "sft.batch_size=8",
                              "sft.grad_accum=1", "sft.max_steps=20", "sft.progress=false",
                              "sft.gradient_checkpointing=false"], 150)
        rows = (run / "log.csv").read_text().splitlines()
        head = rows[0].split(",")
        recs = [dict(zip(head, r.split(","), strict=True)) for r in rows[2:]]
        tokens = sum(float(r["tokens"]) for r in recs)
        seconds = sum(float(r["seconds"]) for r in recs)
        result["throughput"] = {"tokens_per_s": round(tokens / seconds, 1), "steps": len(recs),
                                "batch": 8, "wall_s": round(secs, 1)}
        save()
        for name, extra in (("sft", []), ("fd-sft", ["sft.failure_notes=true", "sft.notes_max_prompts=64"])):
            run = Path(tmp) / name
            secs, _ = narrowpass(["sft", f"data={args.data}", f"out={run}", "sft=gpu", "sft.limit=200",
                                  "sft.epochs=3", "sft.progress=false", *extra], 200)
            result[name] = {"train_s": round(secs, 1)}
            if (run / "notes" / "stats.json").is_file():
                result[name]["notes"] = json.loads((run / "notes" / "stats.json").read_text())
            secs, _ = narrowpass(["eval", "policy=llm", f"model.adapter={run / 'adapter'}",
                                  f"scenes={args.eval}", f"out={Path(tmp) / 'eval'}", f"eval.label={name}",
                                  "eval.limit=50", "generation.batch_size=32"], 100)
            metrics = json.loads((Path(tmp) / "eval" / name / "metrics.json").read_text())
            result[name]["eval"] = metrics["by_split"]["all"]
            result[name]["eval_s"] = round(secs, 1)
            save()
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
