"""SFT benchmark: training tokens/s, ours vs TRL's SFTTrainer, fp32 and bf16; note refresh time.

    python bench/sft_bench.py [--data data/demos/train.jsonl] [--steps 4] [--threads 1]
                              [--refresh 8] [--out bench/results/sft.json]

Same model (SmolLM2-135M-Instruct, the cached conversion), same LoRA (the sft defaults:
r 16, alpha 32, all 7 projections), same sequences (the demos' first ``steps`` examples
with the default prompt: chat-formatted prompt + demonstration CSV, completion-only loss),
batch 1, no gradient accumulation, no gradient checkpointing, AdamW, same learning rate.
Ours is the real ``trainer.sft.train`` (tokens/s from its log.csv); TRL is
``trl.SFTTrainer`` with ``completion_only_loss=True`` on prompt/completion pairs of the
same texts (step times from a callback, tokens from the same tokenization). The first
step of each run is warm-up and not counted. Runs alternate ours/TRL so load noise from
other processes hits both alike.

The refresh time is one failure-note refresh (``trainer.sft.refresh_notes``: batched
greedy generation + the shared scorer) on ``--refresh`` training prompts with the base
model, scaled to 100 prompts, three ways: fp32 weights under bf16 autocast, fp32 weights
(what a CPU run does: ``sft.notes_autocast=auto``) and a bf16-stored base (``sft=cpu``);
the scorer's JIT warm-up is excluded.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _cfg(data: str, out: str, overrides: list[str]) -> dict:
    from omegaconf import OmegaConf

    from narrowpass.compose import compose

    return OmegaConf.to_container(compose("sft_cmd", [f"data={data}", f"out={out}", *overrides]),
                                  resolve=True)


def ours(data: str, steps: int, mp: str, threads: int) -> dict:
    from trainer.sft import train

    with tempfile.TemporaryDirectory() as tmp:
        cfg = _cfg(data, tmp, [f"sft.max_steps={steps}", "sft.grad_accum=1", "sft.batch_size=1",
                               f"sft.mixed_precision={mp}", f"sft.threads={threads}",
                               f"sft.limit={steps}", "sft.epochs=1", "sft.progress=false",
                               "sft.warmup_ratio=0", "sft.checkpoint_keep=1"])
        start = time.perf_counter()
        train(cfg)
        wall = time.perf_counter() - start
        rows = (Path(tmp) / "log.csv").read_text().splitlines()
    head = rows[0].split(",")
    recs = [dict(zip(head, r.split(","), strict=True)) for r in rows[1:]]
    timed = recs[1:]
    tokens = sum(float(r["tokens"]) for r in timed)
    seconds = sum(float(r["seconds"]) for r in timed)
    return {"impl": "ours", "mixed_precision": mp, "steps_timed": len(timed),
            "tokens": tokens, "seconds": round(seconds, 2),
            "tokens_per_s": round(tokens / seconds, 1), "wall_s": round(wall, 1)}


def trl_run(data: str, steps: int, mp: str, threads: int) -> dict:
    import torch
    from datasets import Dataset
    from peft import LoraConfig
    from transformers import TrainerCallback
    from trl import SFTConfig as TRLConfig
    from trl import SFTTrainer

    from lmpolicy.chat import chat_text
    from lmpolicy.loading import load_model
    from lmpolicy.prompts import PromptBuilder
    from trainer.sft_config import SFTConfig
    from trainer.sft_data import completion_text, load_demos, tokenize_example

    torch.set_num_threads(threads)
    cfg = _cfg(data, "/tmp/unused", [])
    sc = SFTConfig.from_cfg(cfg["sft"])
    loaded = load_model(cfg["model"])
    tok = loaded.tokenizer
    prompts = PromptBuilder(cfg["prompt"])
    demos = load_demos(data, prompts, steps)
    rows = [{"prompt": chat_text(tok, prompts.messages(d.scene)),
             "completion": completion_text(tok, d.answer)} for d in demos]
    lengths = [len(tokenize_example(tok, prompts.messages(d.scene), d.answer)) for d in demos]

    class Timer(TrainerCallback):
        def __init__(self):
            self.times = []

        def on_step_begin(self, args, state, control, **kw):
            self.t = time.perf_counter()

        def on_step_end(self, args, state, control, **kw):
            self.times.append(time.perf_counter() - self.t)

    timer = Timer()
    with tempfile.TemporaryDirectory() as tmp:
        args = TRLConfig(output_dir=tmp, max_steps=steps, per_device_train_batch_size=1,
                         gradient_accumulation_steps=1, learning_rate=sc.lr, lr_scheduler_type="constant",
                         warmup_steps=0, logging_steps=1, save_strategy="no", report_to=[],
                         bf16=(mp == "bf16"), use_cpu=True, completion_only_loss=True,
                         max_length=sc.max_length, dataloader_num_workers=0, seed=sc.seed,
                         gradient_checkpointing=False, disable_tqdm=True, packing=False,
                         include_num_input_tokens_seen="all")
        lora = LoraConfig(r=sc.lora_r, lora_alpha=sc.lora_alpha, lora_dropout=sc.lora_dropout,
                          target_modules=list(sc.target_modules), bias="none", task_type="CAUSAL_LM")
        loaded.model.train()
        trainer = SFTTrainer(model=loaded.model, args=args, train_dataset=Dataset.from_list(rows),
                             processing_class=tok, peft_config=lora, callbacks=[timer])
        start = time.perf_counter()
        trainer.train()
        wall = time.perf_counter() - start
        seen = getattr(trainer.state, "num_input_tokens_seen", None)
    timed = timer.times[1:]
    # TRL shuffles: tokens per step are the mean sequence length (same texts as ours)
    per_seq = (seen / steps) if seen else sum(lengths) / len(lengths)
    tokens = per_seq * len(timed)
    return {"impl": "trl", "mixed_precision": mp, "steps_timed": len(timed), "tokens": round(tokens),
            "seconds": round(sum(timed), 2), "tokens_per_s": round(tokens / sum(timed), 1),
            "wall_s": round(wall, 1), "tokens_seen_reported": seen}


def refresh(data: str, n: int, threads: int) -> dict:
    import torch
    from omegaconf import OmegaConf

    from lmpolicy.answer_scoring import scorer_from_cfg
    from lmpolicy.loading import load_model
    from lmpolicy.prompts import PromptBuilder
    from narrowpass.compose import compose_command
    from trainer.sft import refresh_notes
    from trainer.sft_data import load_demos

    torch.set_num_threads(threads)
    cfg = OmegaConf.to_container(compose_command("sft_cmd", [f"data={data}"]), resolve=True)
    scorer = scorer_from_cfg(cfg)
    prompts = PromptBuilder(cfg["prompt"])
    demos = load_demos(data, prompts, n)
    t = time.perf_counter()
    scorer.score_text_groups([(d.scene, [d.answer]) for d in demos])  # JIT warm-up, untimed
    warm = time.perf_counter() - t
    modes = {}
    # fp32 weights under bf16 autocast (the refresh before sft.notes_autocast), fp32 weights
    # without autocast (what sft.notes_autocast=auto does on the CPU), and the bf16-stored
    # base of sft=cpu (sft.base_dtype=bfloat16) without autocast.
    for mode, dtype, autocast in (("fp32_weights+bf16_autocast", "float32", True),
                                  ("fp32_weights", "float32", False),
                                  ("bf16_base", "bfloat16", False)):
        loaded = load_model({**cfg["model"], "dtype": dtype})
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if autocast else None
        out = refresh_notes(loaded, prompts, scorer, demos, [None] * n, list(range(n)), cfg["generation"],
                            batch_size=8, autocast=ctx)
        modes[mode] = out.stats
        del loaded
    return {**modes["fp32_weights"], "scorer_warmup_s": round(warm, 1), "autocast": "none (fp32)",
            "modes": modes}


def learning(eval_dir: str, runs: list[str]) -> dict:
    """Collect an already-run learning experiment: eval metrics per label, notes per run."""
    root = Path(eval_dir)
    out: dict = {"eval_dir": str(root), "policies": {}, "runs": {}}
    for metrics in sorted(root.glob("*/metrics.json")):
        m = json.loads(metrics.read_text())["by_split"]["all"]
        out["policies"][metrics.parent.name] = m
    for run in runs:
        run_dir = Path(run)
        entry = json.loads((run_dir / "summary.json").read_text())
        cfg = json.loads((run_dir / "config.json").read_text())
        entry["sft"] = cfg["sft"]
        rows = (run_dir / "log.csv").read_text().splitlines()
        head = rows[0].split(",")
        recs = [dict(zip(head, r.split(","), strict=True)) for r in rows[1:]]
        entry["loss_first_last"] = [float(recs[0]["loss"]), float(recs[-1]["loss"])]
        entry["train_seconds"] = round(sum(float(r["seconds"]) for r in recs), 1)
        out["runs"][run_dir.name] = entry
    if (root / "table.md").is_file():
        out["table"] = (root / "table.md").read_text()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/demos/train.jsonl")
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--refresh", type=int, default=8)
    parser.add_argument("--skip", default="", help="comma list: ours,trl,refresh")
    parser.add_argument("--learning-eval", default=None,
                        help="record an eval DIR (narrowpass eval out=DIR) of SFT adapters")
    parser.add_argument("--learning-runs", default="", help="comma list of sft out= DIRs to record")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "sft.json"))
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    out = Path(args.out)
    result = json.loads(out.read_text()) if out.is_file() else {}
    result.update({"machine": {"platform": platform.platform(), "python": platform.python_version()},
                   "settings": vars(args)})
    if args.learning_eval:
        result["learning"] = learning(args.learning_eval, list(filter(None, args.learning_runs.split(","))))
        skip |= {"ours", "trl", "refresh"} if args.skip == "" else set()
    runs = []
    for mp in ("no", "bf16"):
        order = [("ours", ours), ("trl", trl_run)]
        if mp == "bf16":
            order.reverse()  # alternate who goes first
        for name, fn in order:
            if name in skip:
                continue
            rec = fn(args.data, args.steps, mp, args.threads)
            print(json.dumps(rec), flush=True)
            runs.append(rec)
    if runs:
        result["throughput"] = runs
    if "refresh" not in skip:
        rec = refresh(args.data, args.refresh, args.threads)
        print(json.dumps(rec), flush=True)
        result["refresh"] = rec
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
