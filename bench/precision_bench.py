"""fp32 against bf16 on this CPU, side by side in one run, next to what ``auto`` decides.

The precision decision (:mod:`lmpolicy.precision`) reads the CPU's flags; this script checks
it with the three numbers that matter, each measured for both dtypes one right after the
other (the machines are noisy: ratios from one run, absolute figures beside them):

* matmul: 512x576 @ 576x1536 (a SmolLM2-135M MLP projection of a 512-token batch), one
  thread, median of repeats;
* SFT step: the ``sft=cpu`` recipe (``prompt=compact``) for a few optimizer steps on the
  first 2 demonstrations (a small frozen-layer cache: on an AVX2-only CPU the bf16 path is
  minutes per step), frozen base stored in fp32 (and no autocast) against the bf16 base with
  bf16 autocast (what ``auto`` picks where bf16 is fast); median step seconds from log.csv,
  the first step (warm-up) left out;
* greedy evaluation: tokens/s of ``generate`` for a batch of compact scene prompts with the
  base model loaded in each dtype.

Usage::

    python bench/precision_bench.py --data data/demos/train.jsonl      # bench/results/precision.json
    python bench/precision_bench.py --data ... --quick                 # fewer repeats and steps
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from cpu_monitor import cpu_name  # noqa: E402  (bench/ is on the path when run as a script)

from lmpolicy import precision  # noqa: E402


def matmul_ms(dtype: torch.dtype, repeats: int) -> float:
    torch.set_num_threads(1)
    a = torch.randn(512, 576).to(dtype)
    b = torch.randn(576, 1536).to(dtype)
    a @ b  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def sft_step_s(data: str, dtype: str, steps: int, threads: int) -> dict:
    from omegaconf import OmegaConf

    from narrowpass.compose import compose
    from trainer.sft import train

    mixed = "bf16" if dtype == "bfloat16" else "no"
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose("sft_cmd", [f"data={data}", f"out={tmp}/run", "sft=cpu", "prompt=compact",
                                  f"sft.base_dtype={dtype}", f"sft.mixed_precision={mixed}",
                                  f"sft.max_steps={steps}", f"sft.threads={threads}",
                                  "sft.limit=2", "sft.progress=false"])
        t0 = time.perf_counter()
        train(OmegaConf.to_container(cfg, resolve=True))
        wall = time.perf_counter() - t0
        with (Path(tmp) / "run" / "log.csv").open() as handle:
            seconds = [float(row["seconds"]) for row in csv.DictReader(handle)]
    later = seconds[1:] or seconds
    return {"steps": len(seconds), "step_s_median": round(statistics.median(later), 3),
            "step_s": [round(s, 3) for s in seconds], "wall_s": round(wall, 1)}


def greedy_tokens_per_s(dtype: str, n_prompts: int, new_tokens: int, threads: int) -> dict:
    from lmpolicy.generation import generate_detailed
    from lmpolicy.loading import load_model
    from lmpolicy.model_config import GenerationConfig
    from lmpolicy.prompts import PromptBuilder
    from narrowpass.compose import compose

    torch.set_num_threads(threads)
    cfg = compose("eval_cmd", ["prompt=compact", f"model.dtype={dtype}"])
    loaded = load_model(cfg.model)
    prompts = PromptBuilder(cfg.prompt)
    scenes = _scenes(n_prompts)
    msgs = [prompts.messages(s, None) for s in scenes]
    gen = GenerationConfig(max_new_tokens=new_tokens, batch_size=n_prompts)
    generate_detailed(loaded, msgs[:1], GenerationConfig(max_new_tokens=4), 1)  # warm-up
    t0 = time.perf_counter()
    outs = generate_detailed(loaded, msgs, gen, 1)
    wall = time.perf_counter() - t0
    tokens = sum(o[0].n_tokens for o in outs)
    return {"prompts": n_prompts, "tokens": tokens, "seconds": round(wall, 2),
            "tokens_per_s": round(tokens / wall, 2)}


def _scenes(n: int):
    from omegaconf import OmegaConf

    from geomjax.config import conf_dir
    from geomjax.generator import generate_scenes, load_ranges
    from narrowpass.compose import scene_ranges

    ranges = load_ranges(OmegaConf.to_container(scene_ranges("id")))
    objects = OmegaConf.to_container(OmegaConf.load(conf_dir() / "objects" / "default.yaml"))
    return list(generate_scenes(ranges, objects, n, 0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="demonstrations (narrowpass demos' train.jsonl)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "precision.json"))
    ap.add_argument("--quick", action="store_true", help="fewer repeats, 2 SFT steps")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the SFT and generation runs")
    args = ap.parse_args()
    info = precision.cpu_bf16()
    result = {"cpu": cpu_name(), "torch_capability": str(torch.backends.cpu.get_cpu_capability()),
              "decision": {"bf16_fast": info.fast, "reason": info.reason,
                           "model_dtype_auto": precision.dtype_name(
                               precision.storage_dtype("auto", torch.device("cpu")))},
              "python": platform.python_version(), "torch": torch.__version__,
              "load_average_start": os.getloadavg()[0]}
    reps = 5 if args.quick else 20
    mm = {d: matmul_ms(getattr(torch, d), reps) for d in ("float32", "bfloat16")}
    result["matmul_ms_1thread"] = {k: round(v, 3) for k, v in mm.items()}
    result["matmul_bf16_over_fp32"] = round(mm["bfloat16"] / mm["float32"], 2)
    print(json.dumps(result, indent=1), flush=True)
    steps = 2 if args.quick else 4
    sft = {d: sft_step_s(args.data, d, steps, args.threads) for d in ("float32", "bfloat16")}
    result["sft_cpu_step"] = sft
    result["sft_bf16_over_fp32"] = round(sft["bfloat16"]["step_s_median"] / sft["float32"]["step_s_median"], 2)
    n_prompts, new_tokens = (2, 8) if args.quick else (4, 32)
    gen = {d: greedy_tokens_per_s(d, n_prompts, new_tokens, args.threads) for d in ("float32", "bfloat16")}
    result["greedy_eval"] = gen
    result["greedy_fp32_over_bf16_tokens_per_s"] = round(
        gen["float32"]["tokens_per_s"] / gen["bfloat16"]["tokens_per_s"], 2)
    fastest = "bfloat16" if result["sft_bf16_over_fp32"] < 1 else "float32"
    result["measured_faster_for_sft"] = fastest
    result["decision_agrees"] = (fastest == "bfloat16") == info.fast
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
