"""A GRPO run's inputs, checked before anything heavy loads: every group typed, the SFT adapter
folder and the training scenes read (a sweep checks its first run so, before any job starts)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from trainer.engine import plain
from trainer.grpo_config import GRPOConfig, GRPOError, RolloutConfig


def check_adapter_folder(path: str | Path, key: str = "adapter") -> Path:
    path = Path(str(path)).expanduser()
    if not path.is_dir():
        raise GRPOError(f"{key}={path}: no such folder (the SFT adapter: narrowpass sft ... out=DIR -> DIR/adapter)")
    for name in ("adapter_config.json", "adapter_model.safetensors"):
        if not (path / name).is_file():
            raise GRPOError(f"{key}={path}: not a peft adapter folder (no {name})")
    return path


def load_training_scenes(path: str | Path) -> list[Any]:
    """Training scenes: scene lines or demos records ``{"scene": ...}`` (ids unique)."""
    from geomjax.scene import load_eval_scenes

    path = Path(str(path)).expanduser()
    if not path.is_file():
        raise GRPOError(f"data={path}: no such file (training scenes JSONL: scenes or demos records)")
    return load_eval_scenes(path, None, key="data", error=GRPOError)


def scoring_config(cfg: Mapping[str, Any], gc: GRPOConfig) -> Any:
    """The shared scorer's config (verifier, reward, densify) with ``grpo.alpha`` applied."""
    from geomjax.scoring import ScoringConfig

    scoring = ScoringConfig.from_cfg(cfg)
    if gc.alpha is not None:
        scoring = replace(scoring, reward=replace(scoring.reward, alpha=float(gc.alpha)))
    return scoring


@dataclass(frozen=True)
class Inputs:
    """A run's typed settings and inputs, checked before anything heavy loads."""

    grpo: GRPOConfig
    rollout: RolloutConfig
    model: Any
    adapter: Path | None
    scenes: list


def check_inputs(cfg: Mapping[str, Any]) -> Inputs:
    """Every group typed and every input file read (sweeps call it before any job starts);
    a GRPOError / UserError names the setting or file."""
    from lmpolicy.model_config import ModelConfig
    from lmpolicy.prompts import PromptBuilder
    from rollout_workers.ray_session import RayConfig

    cfg = plain(cfg)
    gc = GRPOConfig.from_cfg(cfg.get("grpo"))
    rc = RolloutConfig.from_cfg(cfg.get("rollout"))
    RayConfig.from_cfg(cfg.get("ray"))
    model_cfg = ModelConfig.from_cfg(cfg.get("model"))
    PromptBuilder(cfg.get("prompt"))
    scoring_config(cfg, gc)
    if model_cfg.adapter:
        raise GRPOError("model.adapter: leave it null; the SFT adapter to refine is adapter=DIR")
    if not cfg.get("data"):
        raise GRPOError("data=FILE.jsonl: required (training scenes: scenes or demos records)")
    adapter = None
    if gc.init == "sft":
        if not cfg.get("adapter"):
            raise GRPOError("adapter=DIR: required (the SFT adapter folder; grpo.init=fresh "
                            "starts from a new LoRA with grpo.reference=base)")
        adapter = check_adapter_folder(cfg["adapter"])
    elif cfg.get("adapter"):
        raise GRPOError("adapter=...: grpo.init=fresh starts from a new LoRA; leave adapter null")
    return Inputs(grpo=gc, rollout=rc, model=model_cfg, adapter=adapter,
                  scenes=load_training_scenes(cfg["data"]))
