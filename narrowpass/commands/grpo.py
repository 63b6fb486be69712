"""``narrowpass grpo data=train.jsonl adapter=runs/sft/adapter out=runs/grpo``: GRPO on the
SFT LoRA adapters with the verifier's reward (the paper's Level 2).

``grpo=cpu`` is the reduced-scale preset for a small CPU (2 Ray workers), ``grpo=gpu``
the paper's scale on one GPU; ``resume=true`` continues a killed run from its newest
checkpoint. ``-m`` sweeps through Hydra's sweeper and launcher (:mod:`narrowpass.multirun`):
one folder per run under ``out``, then ``out/summary.csv`` and ``out/summary.md``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from geomjax.errors import UsageError, UserError
from narrowpass.compose import compose_command


def _with_adapter_card(cfg: Any, overrides: Sequence[str]) -> dict:
    """The config with the SFT adapter's recorded prompt and base (where the command line
    does not set them); a warning for each recorded setting the run overrides."""
    from geomjax.config import plain_config
    from lmpolicy.adapter_card import apply_card

    plain = dict(plain_config(cfg))
    plain, warnings = apply_card(plain, overrides, plain.get("adapter"), "adapter")
    for warning in warnings:
        print(f"narrowpass grpo: warning: {warning}", file=sys.stderr)
    return plain


def _train(cfg: Any) -> Any:
    from trainer.grpo import train

    try:
        return train(cfg)
    except UserError:
        raise
    except ValueError as err:
        raise UsageError(str(err)) from None


def cmd_grpo(overrides: Sequence[str]) -> None:
    """One GRPO run: data=FILE.jsonl adapter=DIR out=DIR [grpo=cpu|gpu, grpo.*, rollout.*, ...]."""
    result = _train(_with_adapter_card(compose_command("grpo_cmd", overrides), overrides))
    s = result.summary
    if result.finished:
        print(f"grpo: {result.step} steps (adapter version {result.version}) -> {result.adapter}; "
              f"last {s.get('summary_steps')} steps: reward {_fmt(s.get('reward'))}, success "
              f"{_fmt(s.get('success_rate'))}"
              + (f" (sampled {_fmt(s.get('success_rate_sampled'))})"
                 if s.get("success_rate_sampled") is not None and s.get("success_rate_sampled") != s.get("success_rate")
                 else "")
              + f", kl {_fmt(s.get('kl'))} "
              f"(narrowpass eval policy=llm model.adapter={result.adapter} ...)")
    else:
        print(f"grpo: stopped after step {result.step}; resume=true continues from "
              f"{result.out / 'checkpoints'}")


def _fmt(value: Any) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def grpo_job(cfg: Any) -> float:
    """One run of a sweep (Hydra's task function): trains into the run's own folder.

    Returns the final reward (the objective of ``hydra/sweeper=optuna``; set
    ``hydra.sweeper.direction=maximize``). A user mistake in one run is recorded in the
    run's ``summary.json`` (the summary table shows it) and returns NaN, so the other
    runs still go.
    """
    import json

    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from geomjax.runtime import configure

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        missing = sorted(OmegaConf.missing_keys(cfg))
        if missing:
            raise UsageError(f"missing required setting(s): {', '.join(f'{k}=...' for k in missing)}")
        plain = _with_adapter_card(cfg, [str(o) for o in HydraConfig.get().overrides.task])
        plain["out"] = str(run_dir)
        try:
            configure(plain)
        except ValueError as err:
            raise UsageError(str(err)) from None
        result = _train(plain)
    except UserError as err:
        (run_dir / "summary.json").write_text(json.dumps({"status": "failed", "error": str(err)}) + "\n")
        print(f"narrowpass grpo: run {run_dir.name} failed: {err}", file=sys.stderr)
        return float("nan")
    reward = result.summary.get("reward")
    return float("nan") if reward is None else float(reward)


def cmd_grpo_multirun(overrides: Sequence[str]) -> None:
    """``-m``: the sweep through Hydra's sweeper / launcher; the summary table at the end.

    The config of the first run is checked first (types, files), so a mistake fails
    before any job starts; a run that fails later leaves its error in the table.
    """
    from narrowpass.multirun import collect_runs, first_run_overrides, multirun
    from trainer.grpo_inputs import check_inputs

    check_inputs(compose_command("grpo_cmd", [o for o in first_run_overrides(overrides)
                                              if not o.startswith("hydra")]))
    root, _ = multirun("grpo_cmd", overrides, grpo_job, task_name="grpo")
    rows = collect_runs(root)
    failed = [r for r in rows if r.get("status") == "failed"]
    print(f"grpo sweep: {len(rows)} runs under {root}; table {root / 'summary.md'}")
    if failed:
        raise UsageError(f"{len(failed)} of {len(rows)} runs failed (first: run {failed[0]['run']}: "
                         f"{failed[0]['error']}); see {root / 'summary.md'}")
    if any(r.get("reward") is None or (isinstance(r.get("reward"), float) and math.isnan(r["reward"]))
           for r in rows):
        print("grpo sweep: some runs logged no reward", file=sys.stderr)


# narrowpass.cli hands the overrides of `narrowpass grpo -m ...` to this function (a task
# function of its own: one folder per run and a summary table) when the command carries it.
cmd_grpo.multirun = cmd_grpo_multirun  # type: ignore[attr-defined]
