"""GRPO rollout benchmark: completions/s and the generate/score split per engine (HF, vLLM),
Ray workers, ``eval policy=llm``, and TRL's GRPOTrainer beside them.

    python bench/grpo_bench.py [--engines hf,vllm] [--adapter DIR] [--prompt compact]
                               [--steps 2] [--layouts 1x1,2x1,1x2] [--prompts 4] [--group-size 8]
                               [--max-new-tokens 256] [--eval-scenes 20] [--device cpu]
                               [--skip-trl] [--trl-full-step] [--out bench/results/grpo.json]

One GRPO rollout step = ``--prompts`` hard ID scenes (conf/scene_ranges/id.yaml, seed 0,
the ``--prompt`` template) x ``--group-size`` completions of SmolLM2-135M-Instruct (fp32,
the cached conversion) with ``--adapter`` (the SFT adapter: it writes whole CSV answers;
without it a fresh LoRA of the SFT shape, which is the base model), temperature 1, at most
``--max-new-tokens`` new tokens, scored by the shared scorer. Every run is done once per
engine of ``--engines`` (default: hf, plus vllm where it is installed).

* ``eval``: ``narrowpass eval policy=llm`` (greedy) on the first ``--eval-scenes`` of the
  same scenes per engine, timed in-process (model and engine start-up apart).
* ``--device cuda`` is the GPU variant (model and engines on the GPU, 1 worker in-process
  instead of Ray, TRL skipped); it is the script to run when a GPU is lent.

* ``ray``: :class:`rollout_workers.pool.RayRolloutPool` with N workers on a local Ray
  (dashboard off); each worker runs ``--threads`` torch threads (default 1: on this
  shared 2-core box a 900-token prefill took 2.0-2.4 s on 1 thread and 5.2-5.8 s on 2,
  because other processes hold the second core). Per step: wall time,
  completions/s = P x G / wall, and the workers' own split (sums over groups of
  ``timings.generate_s`` and ``score_s``). The weights are synced first (timed apart).
* ``batching``: one in-process worker, the same tasks, each task decoded alone
  (``batch_size`` 0, the default) vs all tasks in one left-padded batch; generation time
  only, and whether the samples are identical (they must be: per-task random streams).
* ``scoring_parsed``: the base model almost never writes a parseable CSV, so its answers
  cost the scorer almost nothing. This times the scorer on P x G answers that all parse
  (each scene's opening centres, jittered), warm (after one compile call), as the
  realistic bound on the scoring share of a step.
* ``trl``: ``trl.GRPOTrainer`` with the same model, LoRA, G, prompts (as conversations),
  temperature and max completion length, reward ``trainer.rewards.NarrowpassReward``,
  ``beta=0`` (no reference model), generation batch = P x G in one ``generate`` call,
  ``--threads`` torch threads (as one of our workers).
  Its ``_generate_and_score_completions`` (tokenise, HF generate, reward, advantages) is
  timed by a wrapper, with ``_generate`` and ``_calculate_rewards`` inside it; then the
  run is stopped before the optimizer part (the rollout is what is compared) unless
  ``--trl-full-step``, which also times the full training step.

The machine is shared: load averages at the start and the end are recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from cpu_monitor import cpu_name  # noqa: E402  (bench/ is on the path when run as a script)

MODEL = {"source": "smollm2", "dtype": "float32", "device": "cpu", "adapter": None}
PROMPT: dict = {}
TEMPERATURE = 1.0


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _ratios(result: dict) -> dict:
    """vLLM over HF, side by side in this run: rollout completions/s per worker count, eval."""
    out = {}
    best = {(r["engine"], r["workers"], r["threads_per_worker"]): r["best"]["completions_per_s"]
            for r in result["ray"]}
    for (engine, workers, threads), value in best.items():
        if engine == "vllm" and ("hf", workers, threads) in best:
            out[f"rollout_{workers}x{threads}_vllm_over_hf"] = round(value / best[("hf", workers, threads)], 2)
    hf = [v for (e, _, _), v in best.items() if e == "hf"]
    vllm = [v for (e, _, _), v in best.items() if e == "vllm"]
    if hf and vllm:  # each engine at its best layout on this machine
        out["rollout_best_vllm_over_best_hf"] = round(max(vllm) / max(hf), 2)
    evals = {r["engine"]: r["wall_s"] for r in result.get("eval", [])}
    if "hf" in evals and "vllm" in evals:
        out["eval_vllm_over_hf"] = round(evals["hf"] / evals["vllm"], 2)
    return out


def bench_scenes(n: int):
    """The first ``n`` ID scenes of seed 0 (hard: narrow thin walls, zig-zag corridors)."""
    from omegaconf import OmegaConf

    from geomjax.config import conf_dir
    from geomjax.generator import generate_scenes, load_ranges
    from narrowpass.compose import scene_ranges

    ranges = OmegaConf.to_container(scene_ranges("id"))
    objects = OmegaConf.to_container(OmegaConf.load(conf_dir() / "objects" / "default.yaml"))
    return list(generate_scenes(load_ranges(ranges), objects, n, 0))


def make_tasks(scenes):
    from lmpolicy.prompts import PromptBuilder
    from rollout_workers.types import RolloutTask

    builder = PromptBuilder(PROMPT or None)
    return [RolloutTask(index=i, scene=s.model_dump(mode="json"), messages=builder.messages(s),
                        expected_rows=builder.expected_rows(s)) for i, s in enumerate(scenes)], builder


def worker_spec(max_new: int, threads: int, **extra):
    from dataclasses import asdict

    from rollout_workers.worker import WorkerSpec
    from trainer.sft_config import SFTConfig

    lora = {k: v for k, v in asdict(SFTConfig()).items()
            if k in ("lora_r", "lora_alpha", "lora_dropout", "target_modules", "seed")}
    return WorkerSpec(model=MODEL, lora=lora, temperature=TEMPERATURE, max_new_tokens=max_new,
                      threads=threads, **extra)


def fresh_weights():
    """The learner's side: the adapter's own tensors (or the same fresh LoRA), version 1."""
    from lmpolicy.loading import load_model
    from lmpolicy.lora import add_lora
    from rollout_workers.types import AdapterWeights
    from rollout_workers.worker import lora_state
    from trainer.sft_config import SFTConfig

    if MODEL.get("adapter"):
        model = load_model(MODEL).model
        tensors = {k: v.detach().float().numpy().copy() for k, v in lora_state(model).items()}
        return AdapterWeights(version=1, tensors=tensors)
    model = add_lora(load_model(MODEL).model, SFTConfig())
    tensors = {k: v.detach().float().numpy().copy() for k, v in lora_state(model).items()}
    return AdapterWeights(version=1, tensors=tensors)


def _step_stats(groups, wall: float) -> dict:
    completions = sum(g.group_size for g in groups)
    tokens = sum(len(ids) for g in groups for ids in g.completion_ids)
    by_worker: dict[int, float] = {}
    for g in groups:
        by_worker[g.worker_id] = by_worker.get(g.worker_id, 0.0) + g.timings["generate_s"] + g.timings["score_s"]
    gen = sum(g.timings["generate_s"] for g in groups)
    score = sum(g.timings["score_s"] for g in groups)
    return {"wall_s": round(wall, 2), "completions": completions,
            "completions_per_s": round(completions / wall, 3), "new_tokens": tokens,
            "tokens_per_s": round(tokens / wall, 1),
            "generate_s_sum": round(gen, 2), "score_s_sum": round(score, 4),
            "score_share_of_generate": round(score / gen, 5) if gen else None,
            "busy_s_by_worker": {str(k): round(v, 2) for k, v in sorted(by_worker.items())},
            "finished": sum(sum(g.finished) for g in groups),
            "parsed": sum(s["parse_ok"] for g in groups for s in g.scores),
            "mean_reward": round(sum(sum(g.rewards) for g in groups) / completions, 4)}


def ray_run(tasks, group_size: int, workers: int, steps: int, max_new: int, ray_cfg,
            threads: int, engine: str = "hf") -> dict:
    from rollout_workers.pool import LocalRolloutPool, RayRolloutPool

    start = time.perf_counter()
    spec = worker_spec(max_new, threads, engine={"name": engine})
    pool = (RayRolloutPool(spec, workers, ray_cfg=ray_cfg) if ray_cfg is not None
            else LocalRolloutPool(spec))
    start_s = time.perf_counter() - start
    try:
        weights = fresh_weights()
        t = time.perf_counter()
        pool.sync(weights)
        sync_s = time.perf_counter() - t
        assert all(d == (1, weights.digest) for d in pool.digests())
        per_step = []
        for step in range(steps):
            t = time.perf_counter()
            groups = pool.rollout(tasks, group_size, seed=step)
            per_step.append(_step_stats(groups, time.perf_counter() - t))
        restarts = getattr(pool, "restarts", 0)
    finally:
        pool.close()
    best = min(per_step, key=lambda s: s["wall_s"])
    return {"engine": engine, "workers": workers if ray_cfg is not None else 0,
            "threads_per_worker": threads, "cpus_per_worker": getattr(pool, "cpus_per_worker", None),
            "start_s": round(start_s, 2), "sync_s": round(sync_s, 3),
            "adapter_mb": round(sum(v.nbytes for v in weights.tensors.values()) / 2**20, 2),
            "restarts": restarts, "steps": per_step, "best": best, "loadavg": _load()}


def batching_run(tasks, group_size: int, max_new: int, threads: int) -> dict:
    """Per-task decode batches vs one cross-task batch, same worker, same tasks."""
    from rollout_workers.pool import LocalRolloutPool

    out = {"max_new_tokens": max_new, "threads": threads}
    samples = {}
    for name, batch in (("per_task", 0), ("cross_task", group_size * len(tasks))):
        pool = LocalRolloutPool(worker_spec(max_new, threads, batch_size=batch))
        pool.rollout(tasks[:1], 1, seed=99)  # warm-up (first-call overheads)
        t = time.perf_counter()
        groups = pool.rollout(tasks, group_size, seed=0)
        wall = time.perf_counter() - t
        gen = sum(g.timings["generate_s"] for g in groups)
        samples[name] = [g.completion_ids for g in groups]
        out[name] = {"batch_size": batch, "generate_s": round(gen, 2), "wall_s": round(wall, 2),
                     "new_tokens": sum(len(i) for g in groups for i in g.completion_ids)}
        pool.close()
    out["identical_samples"] = samples["per_task"] == samples["cross_task"]
    out["speedup_cross_task"] = round(out["per_task"]["generate_s"] / out["cross_task"]["generate_s"], 3)
    out["loadavg"] = _load()
    return out


def scoring_parsed_run(scenes, builder, group_size: int, generate_s: float | None) -> dict:
    """The scorer on P x G answers that all parse: each scene's opening centres, jittered."""
    import numpy as np

    from geomjax.runtime import resolve_cache_dir, use_compilation_cache
    from lmpolicy.answer_scoring import Scorer

    use_compilation_cache(resolve_cache_dir("auto"))
    rng = np.random.default_rng(0)
    groups = []
    for scene in scenes:
        k = scene.waypoints_per_opening
        texts = []
        for _ in range(group_size):
            rows = []
            for o in scene.openings:
                cx, cy = (o.x[0] + o.x[1]) / 2, (o.y[0] + o.y[1]) / 2
                for j in range(k):
                    rows.append([cx + (j - (k - 1) / 2) * 0.3 + rng.normal(0, 0.05),
                                 cy + rng.normal(0, 0.05), rng.normal(0, 0.2)])
            texts.append(builder.answer(np.array(rows)))
        groups.append((scene, texts))
    scorer = Scorer()
    t = time.perf_counter()
    scorer.score_text_groups(groups)
    cold = time.perf_counter() - t
    times = []
    for _ in range(3):
        t = time.perf_counter()
        answers = scorer.score_text_groups(groups)
        times.append(time.perf_counter() - t)
    warm = min(times)
    return {"answers": sum(len(t) for _, t in groups), "parsed": sum(a.parse_ok for g in answers for a in g),
            "feasible": sum(a.feasible for g in answers for a in g),
            "cold_s": round(cold, 2), "warm_s": round(warm, 4),
            "share_of_ray_1w_generate": round(warm / generate_s, 5) if generate_s else None,
            "loadavg": _load()}


class _StopAfterRollout(Exception):
    """Raised by the timing wrapper to end the TRL run once its rollout is measured."""


def trl_run(scenes, builder, group_size: int, max_new: int, full_step: bool, threads: int) -> dict:
    import torch
    from datasets import Dataset
    from trl import GRPOConfig, GRPOTrainer

    from lmpolicy.loading import load_model
    from lmpolicy.lora import add_lora
    from trainer.rewards import NarrowpassReward
    from trainer.sft_config import SFTConfig

    torch.set_num_threads(threads)
    if MODEL.get("adapter"):  # the same SFT adapter, trainable as GRPO would train it
        from peft import PeftModel

        loaded = load_model({**MODEL, "adapter": None})
        model = PeftModel.from_pretrained(loaded.model, MODEL["adapter"], is_trainable=True)
    else:
        loaded = load_model(MODEL)
        model = add_lora(loaded.model, SFTConfig())
    rows = [{"prompt": builder.messages(s), "scene": json.dumps(s.model_dump(mode="json"))} for s in scenes]
    times: dict[str, list[float]] = {"generate_and_score": [], "generate": [], "rewards": []}
    lengths: list[int] = []
    with tempfile.TemporaryDirectory() as tmp:
        args = GRPOConfig(
            output_dir=tmp, max_steps=1, per_device_train_batch_size=group_size,
            gradient_accumulation_steps=len(scenes), num_generations=group_size,
            max_completion_length=max_new, temperature=TEMPERATURE, top_p=1.0, top_k=0,
            beta=0.0, num_iterations=1, learning_rate=1e-5, bf16=False, use_cpu=True,
            report_to=[], logging_steps=1, save_strategy="no", disable_tqdm=True,
            shuffle_dataset=False, seed=0, dataloader_num_workers=0, gradient_checkpointing=True)
        trainer = GRPOTrainer(model=model, reward_funcs=[NarrowpassReward()], args=args,
                              train_dataset=Dataset.from_list(rows), processing_class=loaded.tokenizer)

        def timed(name, fn, stop=False):
            def wrapper(*a, **kw):
                t = time.perf_counter()
                out = fn(*a, **kw)
                times[name].append(time.perf_counter() - t)
                if name == "generate_and_score" and isinstance(out, dict) and "completion_mask" in out:
                    lengths.extend(int(x) for x in out["completion_mask"].sum(-1).tolist())
                if stop:
                    raise _StopAfterRollout
                return out
            return wrapper

        trainer._generate = timed("generate", trainer._generate)
        trainer._calculate_rewards = timed("rewards", trainer._calculate_rewards)
        trainer._generate_and_score_completions = timed(
            "generate_and_score", trainer._generate_and_score_completions, stop=not full_step)
        start = time.perf_counter()
        try:
            trainer.train()
        except _StopAfterRollout:
            pass
        wall = time.perf_counter() - start
    completions = len(scenes) * group_size
    gs = sum(times["generate_and_score"])
    return {"completions": completions, "generate_and_score_s": round(gs, 2),
            "completions_per_s": round(completions / gs, 3) if gs else None,
            "generate_s": round(sum(times["generate"]), 2), "rewards_s": round(sum(times["rewards"]), 4),
            "generate_calls": len(times["generate"]), "new_tokens": sum(lengths) if lengths else None,
            "tokens_per_s": round(sum(lengths) / gs, 1) if lengths and gs else None,
            "full_step": full_step, "train_wall_s": round(wall, 2), "threads": threads,
            "includes": "GRPOTrainer._generate_and_score_completions: tokenise, HF generate of "
                        "P x G completions in one call, NarrowpassReward, group advantages"
                        + ("; train_wall_s is the whole training step" if full_step else
                           "; the run was stopped before the loss/optimizer part"),
            "loadavg": _load()}


def eval_run(scenes, engine: str, threads: int, max_new: int) -> dict:
    """``narrowpass eval policy=llm`` (greedy) on ``scenes`` with ``engine``, in-process."""
    import torch

    from lmpolicy.answer_scoring import Scorer
    from narrowpass.eval.harness import EvalSettings, evaluate
    from narrowpass.eval.policies import make_policy

    torch.set_num_threads(threads)
    t = time.perf_counter()
    policy = make_policy("llm", {"model": MODEL, "prompt": PROMPT or None, "engine": {"name": engine},
                                 "generation": {"max_new_tokens": "auto", "batch_size": 8}})
    start_s = time.perf_counter() - t
    scorer = Scorer()
    scorer.score_text_groups([(scenes[0], ["x,y,phi\n"])])  # compile outside the timing
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        metrics = evaluate(policy, scenes, Path(tmp), scorer, EvalSettings(figures=0, threads=threads))
        wall = time.perf_counter() - t
        records = [json.loads(line) for line in (Path(tmp) / "scenes.jsonl").open()]
    tokens = sum(a["info"].get("new_tokens", 0) for r in records for a in r["attempts"][:1])
    if getattr(policy, "engine", None) is not None:
        policy.engine.close()
    allm = metrics["by_split"]["all"]
    return {"engine": engine, "threads": threads, "scenes": len(scenes), "start_s": round(start_s, 2),
            "wall_s": round(wall, 2),
            "scenes_per_s": round(len(scenes) / wall, 3), "new_tokens": tokens,
            "tokens_per_s": round(tokens / wall, 1), "parse_pct": allm.get("parse_pct"),
            "success_pct": allm.get("success_pct"), "loadavg": _load()}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2,
                        help="timed rollout steps per Ray pool (the best is reported: the first "
                             "one compiles the workers' scorer)")
    parser.add_argument("--layouts", default="1x1,2x1,1x2",
                        help="comma list of WORKERSxTHREADS Ray layouts (2x1: 2 actors of 1 torch thread)")
    parser.add_argument("--prompts", type=int, default=4)
    parser.add_argument("--group-size", type=int, default=8)
    parser.add_argument("--max-new-tokens", type=int, default=256)
    parser.add_argument("--engines", default=None,
                        help="comma list of engines (default: hf, plus vllm where installed)")
    parser.add_argument("--adapter", default=None, help="the SFT adapter folder served to every engine")
    parser.add_argument("--prompt", default="compact", help="prompt preset (conf/prompt/NAME.yaml)")
    parser.add_argument("--eval-scenes", type=int, default=20, help="scenes of the eval run (0: skip it)")
    parser.add_argument("--eval-threads", type=int, default=0,
                        help="torch threads of the eval run (0: every core, as `narrowpass eval`)")
    parser.add_argument("--device", default="cpu", help="cpu, or cuda for the GPU variant")
    parser.add_argument("--batching-tokens", type=int, default=32,
                        help="max new tokens of the batching comparison (0: skip it)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads per Ray worker, for the batching run and for TRL "
                             "(1: on a shared 2-core box 2 threads made a 900-token prefill 2.5x slower)")
    parser.add_argument("--skip-trl", action="store_true")
    parser.add_argument("--trl-full-step", action="store_true",
                        help="let TRL run its whole training step (slow on a CPU)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "grpo.json")
    args = parser.parse_args(argv)

    from omegaconf import OmegaConf

    from lmpolicy.engines import vllm_installed
    from narrowpass.compose import compose
    from rollout_workers.ray_session import RayConfig, start_ray

    started = time.perf_counter()
    MODEL.update(adapter=str(Path(args.adapter).resolve()) if args.adapter else None, device=args.device)
    PROMPT.update(OmegaConf.to_container(compose("eval_cmd", [f"prompt={args.prompt}"]).prompt, resolve=True))
    engines = ([e.strip() for e in args.engines.split(",") if e.strip()] if args.engines
               else ["hf"] + (["vllm"] if vllm_installed() else []))
    gpu = args.device.startswith("cuda")
    scenes = bench_scenes(max(args.prompts, args.eval_scenes))
    eval_scenes, scenes = scenes[:args.eval_scenes], scenes[:args.prompts]
    tasks, builder = make_tasks(scenes)
    result: dict = {
        "benchmark": "grpo_bench", "model": MODEL, "prompt": args.prompt, "engines": engines,
        "temperature": TEMPERATURE, "cpu": cpu_name(), "device": args.device,
        "prompts": args.prompts, "group_size": args.group_size, "max_new_tokens": args.max_new_tokens,
        "scenes": [s.id for s in scenes], "rows": [builder.expected_rows(s) for s in scenes],
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpu_count": os.cpu_count(), "loadavg_at_start": _load()},
    }
    from lmpolicy.chat import prompt_ids
    from lmpolicy.gguf_cache import smollm2_folder
    from lmpolicy.loading import load_tokenizer

    tok = load_tokenizer(smollm2_folder())
    result["prompt_tokens"] = [len(prompt_ids(tok, t.messages)) for t in tasks]
    if gpu:  # one in-process worker on the GPU (a Ray actor would not be given it)
        result["ray"] = [ray_run(tasks, args.group_size, 1, args.steps, args.max_new_tokens, None,
                                 args.threads, engine) for engine in engines]
    else:
        ray_tmp = tempfile.mkdtemp(prefix="np-ray-", dir="/tmp")  # short: Ray's socket paths
        ray_cfg = RayConfig(temp_dir=ray_tmp, log_to_driver=False)
        session = start_ray(ray_cfg)
        try:
            layouts = [tuple(int(v) for v in item.lower().split("x")) for item in args.layouts.split(",")
                       if item.strip()]
            result["ray"] = [ray_run(tasks, args.group_size, n, args.steps, args.max_new_tokens,
                                     ray_cfg, threads, engine)
                             for engine in engines for n, threads in layouts]
        finally:
            session.close()
            shutil.rmtree(ray_tmp, ignore_errors=True)
    if args.eval_scenes:
        eval_threads = args.eval_threads or len(os.sched_getaffinity(0))
        result["eval"] = [eval_run(eval_scenes, engine, eval_threads, args.max_new_tokens)
                          for engine in engines]
    result["ratios"] = _ratios(result)
    one = next((r for r in result["ray"] if r["workers"] in (0, 1) and r["engine"] == "hf"), None)
    result["scoring_parsed"] = scoring_parsed_run(scenes, builder, args.group_size,
                                                  one["best"]["generate_s_sum"] if one else None)
    if args.batching_tokens:
        result["batching"] = batching_run(tasks, args.group_size, args.batching_tokens, args.threads)
    if not args.skip_trl and not gpu:
        result["trl"] = trl_run(scenes, builder, args.group_size, args.max_new_tokens, args.trl_full_step,
                                args.threads)
    result["machine"]["loadavg_at_end"] = _load()
    result["total_s"] = round(time.perf_counter() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    for r in result["ray"]:
        b = r["best"]
        print(f"{r['engine']} {r['workers']}x{r['threads_per_worker']}: {b['completions_per_s']} completions/s, {b['tokens_per_s']} "
              f"tokens/s ({b['wall_s']} s/step, start {r['start_s']} s), generate {b['generate_s_sum']} s, "
              f"score {b['score_s_sum']} s ({b['score_share_of_generate']} of generate)")
    for r in result.get("eval", []):
        print(f"eval {r['engine']}: {r['scenes']} scenes in {r['wall_s']} s ({r['tokens_per_s']} tokens/s, "
              f"start {r['start_s']} s), parse {r['parse_pct']}%")
    print(f"ratios: {result['ratios']}")
    sp = result["scoring_parsed"]
    print(f"scorer on {sp['answers']} parsed answers: {sp['warm_s']} s warm "
          f"({sp['share_of_ray_1w_generate']} of the 1-worker generate time)")
    if "batching" in result:
        bt = result["batching"]
        print(f"batching: per-task {bt['per_task']['generate_s']} s, cross-task {bt['cross_task']['generate_s']} s, "
              f"identical samples {bt['identical_samples']}")
    if "trl" in result:
        t = result["trl"]
        print(f"trl: {t['completions_per_s']} completions/s (generate+score {t['generate_and_score_s']} s, "
              f"generate {t['generate_s']} s, rewards {t['rewards_s']} s)")
    print(f"wrote {args.out} in {result['total_s']} s")
    return result


if __name__ == "__main__":
    main()
