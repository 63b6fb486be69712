"""``narrowpass eval policy=... scenes=FILE.jsonl out=DIR``: Table-1 evaluation of a policy.

``-m policy=expert,straight,prm_subgoal`` evaluates several policies into the same DIR
(see :func:`geomjax.cli.main`); the table is rewritten after each, so it always holds
one row per policy folder in DIR.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from geomjax.compose import compose
from geomjax.errors import UsageError


def cmd_eval(overrides: Sequence[str]) -> None:
    """Evaluate a policy: policy=... scenes=FILE.jsonl out=DIR [eval.*, model.*, ...]."""
    from omegaconf import OmegaConf

    from geomjax.densify import Densifier, DensifyConfig
    from geomjax.verifier import kernel_config
    from trainer.evaluate import EvalSettings, Scorer, evaluate, load_eval_scenes, write_table
    from trainer.policies import make_policy

    cfg = compose("eval_cmd", overrides)
    if cfg.scenes is None:
        raise UsageError("missing required setting: scenes=FILE.jsonl")
    settings = EvalSettings.from_cfg(cfg.eval)
    try:
        kcfg = kernel_config(cfg.verifier, cfg.reward)
    except ValueError as err:
        raise UsageError(str(err)) from None
    scenes = load_eval_scenes(cfg.scenes, settings.limit)
    plain = OmegaConf.to_container(cfg, resolve=True)
    name = str(cfg.policy.name)
    densifier = Densifier(DensifyConfig.from_cfg(plain.get("densify")), kcfg)
    policy_cfg = {"expert": plain.get("expert"), "planner": plain["policy"].get("planner"),
                  "prompt": plain.get("prompt"), "model": plain.get("model"),
                  "generation": plain.get("generation")}
    policy = make_policy(name, policy_cfg, densifier=densifier, kernel_cfg=kcfg)
    label = settings.label or policy.name
    if "/" in label or label in ("", ".", ".."):
        raise UsageError(f"eval.label={label!r}: must be a plain folder name")
    root = Path(cfg.out)
    from trainer.prompts import PromptBuilder

    scorer = Scorer(kcfg, densifier, PromptBuilder(plain.get("prompt")),
                    tolerant=settings.tolerant_parse)
    metrics = evaluate(policy, scenes, root / label, scorer, settings,
                       progress=sys.stderr.isatty())
    table = write_table(root)
    allm = metrics["by_split"]["all"]
    print(f"{label}: {allm['n']} scenes, success {allm['success_pct']:.1f}%, reward "
          f"{allm['reward_mean']:.3f} ± {allm['reward_std']:.3f} -> {root / label}")
    print(table.read_text(), end="")
