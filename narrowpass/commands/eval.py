"""``narrowpass eval policy=... scenes=FILE.jsonl out=DIR``: Table-1 evaluation of a policy.

``-m policy=expert,straight,prm_subgoal`` evaluates several policies into the same DIR
(see :func:`narrowpass.cli.main`); the table is rewritten after each, so it always holds
one row per policy folder in DIR.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

from geomjax.errors import UsageError
from narrowpass.compose import compose_command


def set_threads(threads: int) -> int:
    """Set torch's CPU threads explicitly (0: every core) and return the count set.

    Always set, never left to torch's default: two model processes that each take every
    core run 10-20x slower on a small machine (measured on 2 cores).
    """
    import os

    import torch

    count = int(threads) or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                             else os.cpu_count() or 1)
    torch.set_num_threads(count)
    return count


def cmd_eval(overrides: Sequence[str]) -> None:
    """Evaluate a policy: policy=... scenes=FILE.jsonl out=DIR [eval.*, model.*, ...]."""
    from omegaconf import OmegaConf

    from geomjax.scene import load_eval_scenes
    from lmpolicy.answer_scoring import scorer_from_cfg
    from narrowpass.eval.harness import EvalSettings, evaluate, write_table
    from narrowpass.eval.policies import make_policy

    cfg = compose_command("eval_cmd", overrides)
    if cfg.scenes is None:
        raise UsageError("missing required setting: scenes=FILE.jsonl")
    settings = EvalSettings.from_cfg(cfg.eval)
    if str(cfg.policy.name) == "llm":  # engine=vllm without vLLM: say so before any work
        from lmpolicy.engines import resolve_engine
        from lmpolicy.model_config import resolve_device

        resolve_engine(OmegaConf.to_container(cfg.engine, resolve=True),
                       resolve_device(cfg.model.get("device", "auto")))
    set_threads(settings.threads)
    try:
        scorer = scorer_from_cfg(cfg, tolerant_parse=settings.tolerant_parse)
    except ValueError as err:
        raise UsageError(str(err)) from None
    scenes = load_eval_scenes(cfg.scenes, settings.limit)
    plain = OmegaConf.to_container(cfg, resolve=True)
    name = str(cfg.policy.name)
    decoding = plain.get("decoding") or {}
    if name == "llm" and decoding.get("name") == "guided":  # refused before a model loads
        from lmpolicy.guided import GuidedConfig

        guided = GuidedConfig.from_cfg(decoding)
        for scene in scenes:
            guided.check_scene(scene)
    card = None
    if name == "llm":  # an adapter is scored with the prompt and base it was trained with
        from lmpolicy.adapter_card import apply_card, overridden, read_card, scoring_dtype

        adapter = (plain.get("model") or {}).get("adapter")
        card = read_card(adapter) if adapter else None
        plain, warnings = apply_card(plain, overrides, adapter, "model.adapter", card)
        for warning in warnings:
            print(f"narrowpass eval: warning: {warning}", file=sys.stderr)
        model = dict(plain.get("model") or {})
        if card and str(model.get("dtype", "auto")) == "auto" and not overridden(overrides, "model.dtype"):
            from lmpolicy.model_config import resolve_device
            from lmpolicy.precision import bf16_fast

            chosen = scoring_dtype(card, bf16_fast(resolve_device(model.get("device", "auto"))))
            if chosen:  # the card's dtype where it is not slow here: its numbers reproduce
                plain["model"] = {**model, "dtype": chosen}
    dtype = scorer.cfg.verifier.dtype  # one dtype: the verifier's, for the expert too
    policy_cfg = {"expert": {**(plain.get("expert") or {}), "dtype": dtype},
                  "planner": plain["policy"].get("planner"),
                  "prompt": plain.get("prompt"), "model": plain.get("model"),
                  "generation": plain.get("generation"), "engine": plain.get("engine"),
                  "decoding": plain.get("decoding")}
    policy = make_policy(name, policy_cfg, densifier=scorer.plans.densifier,
                         kernel_cfg=scorer.plans.kernel_cfg, scorer=scorer)
    label = settings.label or policy.name
    if "/" in label or label in ("", ".", ".."):
        raise UsageError(f"eval.label={label!r}: must be a plain folder name")
    root = Path(cfg.out)
    run_config = dict(plain)
    loaded = getattr(policy, "loaded", None)
    if loaded is not None:  # a model policy: say which precision it runs in, once
        from lmpolicy.precision import announce, report

        if settings.merge_adapter and loaded.adapter is not None and hasattr(loaded.model, "merge_and_unload"):
            loaded.model = loaded.model.merge_and_unload()  # W + s·BA once, not per token
        run_config["precision"] = report(loaded.device, model_dtype=loaded.dtype)
        announce(f"eval {label}", run_config["precision"])
        from lmpolicy.adapter_card import precision_warning

        mismatch = precision_warning(card, run_config["precision"]["model_dtype"], loaded.adapter,
                                     "model.adapter")
        if mismatch:
            print(f"narrowpass eval: warning: {mismatch}", file=sys.stderr)
    (root / label).mkdir(parents=True, exist_ok=True)
    (root / label / "config.json").write_text(json.dumps(run_config, indent=1, default=str) + "\n")
    metrics = evaluate(policy, scenes, root / label, scorer, settings,
                       progress=sys.stderr.isatty())
    table = write_table(root)
    allm = metrics["by_split"]["all"]
    print(f"{label}: {allm['n']} scenes, success {allm['success_pct']:.1f}%, reward "
          f"{allm['reward_mean']:.3f} ± {allm['reward_std']:.3f} -> {root / label}")
    print(table.read_text(), end="")
