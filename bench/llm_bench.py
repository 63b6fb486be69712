"""Benchmark of the base SmolLM2-135M-Instruct on this CPU: one scene prompt, greedy and sampled.

What is measured (``lmpolicy`` loading and generation end to end, after a short warm-up call):

* load: ``load_model(model=smollm2)`` from the cached conversion (the first run converts
  the GGUF, ~20 s, reported separately as ``convert_s``);
* the prompt: tokens of ``PromptBuilder`` (the default prompt) for the first ID
  scene with three openings (seed 0), K = 3, so 9 rows; ``max_new_tokens`` is the auto
  budget for 9 rows;
* prefill: one forward pass over the prompt (best and median of 5);
* greedy: one answer; tokens/s = generated tokens / wall time, time per answer;
* sampled: 4 samples of the same prompt in one batch (temperature 0.7, top_p 0.95, the
  GRPO setting): tokens/s over all 4, time per answer = wall / 4;
* each generation is repeated 3 times (1 with --quick): the best time is the headline
  (other agents' load on a shared CPU only ever slows a run down), the median is kept;
* for each dtype in ``--dtypes`` (float32 and bfloat16: this CPU may have AMX-BF16).

The base model does not write the CSV; it rarely stops by itself, so the
answers run to the budget and the numbers are a worst case per answer. The machine is
shared: the load average at the start is recorded next to the numbers.

Usage::

    python bench/llm_bench.py            # full budget, writes bench/results/llm.json
    python bench/llm_bench.py --quick    # 48 new tokens per answer, float32 only
    python bench/llm_bench.py --out /tmp/llm.json --dtypes bfloat16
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

from narrowpass.compose import config_node, scene_ranges

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from lmpolicy.chat import max_new_tokens_for, prompt_ids  # noqa: E402
from lmpolicy.generation import generate, generate_detailed  # noqa: E402
from lmpolicy.gguf_cache import smollm2_folder  # noqa: E402
from lmpolicy.loading import load_model  # noqa: E402
from lmpolicy.parsing import parse_waypoints  # noqa: E402
from lmpolicy.prompts import PromptBuilder  # noqa: E402


def scene_prompt():
    """The benchmark's scene (first 3-opening ID scene of seed 0) and its messages."""
    from geomjax.config import conf_dir
    from geomjax.generator import generate_scenes, load_ranges

    ranges = OmegaConf.to_container(scene_ranges("id"))
    objects = OmegaConf.to_container(OmegaConf.load(conf_dir() / "objects" / "default.yaml"))
    scene = next(s for s in generate_scenes(load_ranges(ranges), objects, 20, 0)
                 if len(s.openings) == 3)
    builder = PromptBuilder(config_node("prompt"))
    return scene, builder, builder.messages(scene)


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def bench_dtype(dtype: str, messages, rows: int, max_new: int | None, reps: int) -> dict:
    """Load in ``dtype`` and time prefill, greedy and 4 samples on the scene prompt."""
    loaded, load_s = _timed(lambda: load_model({"source": "smollm2", "dtype": dtype,
                                                       "device": "cpu"}))
    tok = loaded.tokenizer
    gen = config_node("generation")
    if max_new is not None:
        gen["max_new_tokens"] = max_new
    budget = max_new_tokens_for(tok, rows, gen)
    ids = torch.tensor([prompt_ids(tok, messages)])
    generate(loaded, [messages], {**gen, "max_new_tokens": 4}, expected_rows=rows)  # warm-up
    prefill = []
    for _ in range(5):
        with torch.inference_mode():
            _, sec = _timed(lambda: loaded.model(input_ids=ids))
        prefill.append(sec)
    result = {"dtype": dtype, "load_s": round(load_s, 3), "prompt_tokens": int(ids.shape[1]),
              "max_new_tokens": budget, "prefill_s": round(min(prefill), 3),
              "prefill_s_median": round(statistics.median(prefill), 3)}
    settings = {"greedy": ({**gen}, 1),
                "sampled_x4": ({**gen, "do_sample": True, "temperature": 0.7, "top_p": 0.95,
                                "batch_size": 4}, 4)}
    for name, (cfg, n) in settings.items():
        times, comps = [], []
        for _ in range(reps):
            out, sec = _timed(lambda cfg=cfg, n=n: generate_detailed(
                loaded, [messages], cfg, n_samples=n, expected_rows=rows))
            times.append(sec)
            comps = out[0]  # same seed, same answers every repeat
        tokens = sum(c.n_tokens + int(c.finished) for c in comps)
        best = min(times)
        result[name] = {
            "answers": n, "repeats": reps, "seconds_best": round(best, 3),
            "seconds_median": round(statistics.median(times), 3), "new_tokens": tokens,
            "tokens_per_s": round(tokens / best, 2),
            "tokens_per_s_median": round(tokens / statistics.median(times), 2),
            "seconds_per_answer": round(best / n, 3),
            "finished": sum(c.finished for c in comps),
            "parsed": sum(parse_waypoints(c.text, rows).ok for c in comps),
            "first_answer_head": comps[0].text[:120],
        }
    result["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    return result


def _cpu_flags() -> list[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = next((ln.split(":", 1)[1].split() for ln in text.splitlines() if ln.startswith("flags")), [])
    return sorted(f for f in flags if f.startswith(("amx", "avx512_bf16", "avx512f")))


def run_benchmark(quick: bool = False, out: Path | None = None,
                  dtypes: list[str] | None = None) -> dict:
    """Run the benchmark; write the JSON to ``out`` (if given) and return it."""
    dtypes = dtypes or (["float32"] if quick else ["float32", "bfloat16"])
    _, convert_s = _timed(lambda: smollm2_folder({}))
    scene, builder, messages = scene_prompt()
    rows = builder.expected_rows(scene)
    results = {
        "benchmark": "llm_bench", "quick": quick, "scene": scene.id, "object": scene.object.name,
        "rows": rows, "convert_s": round(convert_s, 2),
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "torch": torch.__version__, "cpu_count": os.cpu_count(),
                    "torch_threads": torch.get_num_threads(),
                    "loadavg_at_start": [round(x, 2) for x in os.getloadavg()],
                    "cpu_flags": _cpu_flags()},
        "runs": [bench_dtype(d, messages, rows, 48 if quick else None, 1 if quick else 3)
                 for d in dtypes],
    }
    results["machine"]["loadavg_at_end"] = [round(x, 2) for x in os.getloadavg()]
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=2) + "\n")
    return results


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="48 new tokens, float32 only")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "llm.json")
    parser.add_argument("--dtypes", type=lambda s: s.split(","), default=None,
                        help="comma-separated: float32,bfloat16")
    args = parser.parse_args(argv)
    res = run_benchmark(args.quick, args.out, args.dtypes)
    for run in res["runs"]:
        g, s = run["greedy"], run["sampled_x4"]
        print(f"{run['dtype']:>9}: prompt {run['prompt_tokens']} tok, prefill {run['prefill_s']} s; "
              f"greedy {g['tokens_per_s']} tok/s, {g['seconds_per_answer']} s/answer; "
              f"4 samples {s['tokens_per_s']} tok/s, {s['seconds_per_answer']} s/answer "
              f"({run['max_new_tokens']} new tokens max)")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
