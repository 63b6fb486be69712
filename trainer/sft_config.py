"""The ``sft`` settings (:class:`SFTConfig`) and how its precision setting resolves."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from geomjax.config import check_fields, config_from_mapping
from geomjax.errors import UserError
from lmpolicy.lora import DEFAULT_TARGETS


class SFTError(UserError):
    """An SFT setting is unusable; the message names the setting."""


@dataclass(frozen=True)
class SFTConfig:
    """The ``sft`` group (conf/sft/default.yaml documents every field)."""

    lora_r: int = 16
    lora_alpha: float = 32
    lora_dropout: float = 0.05
    target_modules: tuple[str, ...] = DEFAULT_TARGETS
    lora_layers: int | None = None
    frozen_cache: bool = True
    init_adapter: str | None = None
    branch_from: str | None = None
    branch_epoch: int | None = None
    lr: float = 2.0e-4
    weight_decay: float = 0.0
    betas: tuple[float, ...] = (0.9, 0.999)
    schedule: str = "cosine"
    warmup_steps: int = 0
    warmup_ratio: float = 0.03
    batch_size: int = 1
    grad_accum: int = 4
    epochs: int = 3
    max_steps: int | None = None
    max_length: int = 2048
    on_truncate: str = "error"
    limit: int | None = None
    max_grad_norm: float = 1.0
    gradient_checkpointing: bool = False
    mixed_precision: str = "auto"
    base_dtype: str | None = "auto"
    seed: int = 0
    threads: int = 2
    structure_weight: float = 1.0
    failure_notes: bool = False
    notes_max_prompts: int | None = None
    notes_batch_size: int = 8
    notes_autocast: bool | str = "auto"
    notes_final: bool = False
    notes_every: int = 1
    notes_dropout: float = 0.0
    save_frozen_cache: bool = False
    checkpoint_every: int = 0
    checkpoint_keep: int = 2
    log_every: int = 1
    progress: bool | str = "auto"

    def __post_init__(self) -> None:
        checks = [
            (self.lora_r >= 1, "lora_r", "must be >= 1"),
            (0 <= self.lora_dropout < 1, "lora_dropout", "must be in [0, 1)"),
            (len(self.target_modules) > 0, "target_modules", "must name at least one module"),
            (self.lora_layers is None or self.lora_layers >= 1, "lora_layers",
             "null (every layer) or >= 1 (the last N decoder layers)"),
            (self.lr > 0, "lr", "must be > 0"),
            (len(self.betas) == 2, "betas", "must be two numbers"),
            (self.schedule in ("cosine", "linear", "constant"), "schedule", "cosine, linear or constant"),
            (self.warmup_steps >= 0 and 0 <= self.warmup_ratio < 1, "warmup_ratio",
             "warmup_steps >= 0 and warmup_ratio in [0, 1)"),
            (self.batch_size >= 1, "batch_size", "must be >= 1"),
            (self.grad_accum >= 1, "grad_accum", "must be >= 1"),
            (self.epochs >= 1, "epochs", "must be >= 1"),
            (self.max_steps is None or self.max_steps >= 1, "max_steps", "null or >= 1"),
            (self.max_length >= 8, "max_length", "must be >= 8"),
            (self.on_truncate in ("error", "drop"), "on_truncate", "error or drop"),
            (self.limit is None or self.limit >= 1, "limit", "null or >= 1"),
            (self.mixed_precision in ("auto", "no", "bf16", "fp16"), "mixed_precision",
             "auto, no, bf16 or fp16"),
            (self.base_dtype in (None, "auto", "float32", "bfloat16", "float16"), "base_dtype",
             "auto (bf16 where it is fast, else float32), null (model.dtype), float32, bfloat16 "
             "or float16"),
            (self.threads >= 0, "threads", "must be >= 0"),
            (self.structure_weight > 0, "structure_weight", "must be > 0 (1: the plain loss)"),
            (self.notes_max_prompts is None or self.notes_max_prompts >= 1, "notes_max_prompts",
             "null or >= 1"),
            (self.notes_batch_size >= 1, "notes_batch_size", "must be >= 1"),
            (self.notes_every >= 1, "notes_every", "must be >= 1 (1: after every epoch)"),
            (0 <= self.notes_dropout < 1, "notes_dropout", "must be in [0, 1) (0: every note shown)"),
            ((self.branch_from is None) == (self.branch_epoch is None), "branch_epoch",
             "sft.branch_from=RUN and sft.branch_epoch=E go together"),
            (self.branch_epoch is None or self.branch_epoch >= 1, "branch_epoch", "must be >= 1"),
            (not (self.branch_from and self.init_adapter), "branch_from",
             "a branch starts from the run's checkpoint: leave sft.init_adapter null"),
            (self.notes_autocast in (True, False, "auto"), "notes_autocast", "true, false or auto"),
            (self.checkpoint_every >= 0 and self.checkpoint_keep >= 1, "checkpoint_every",
             "checkpoint_every >= 0 and checkpoint_keep >= 1"),
            (self.log_every >= 1, "log_every", "must be >= 1"),
            (self.progress in (True, False, "auto"), "progress", "true, false or auto"),
        ]
        check_fields(self, "sft", checks, SFTError)

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> SFTConfig:
        return config_from_mapping(cls, yaml_no_precision(cfg), "sft", SFTError)


def yaml_no_precision(cfg: Any) -> Any:
    """``mixed_precision: no`` as the string: YAML 1.1 reads a bare ``no`` as false."""
    if isinstance(cfg, Mapping) and cfg.get("mixed_precision") is False:
        return {**cfg, "mixed_precision": "no"}
    return cfg


def resolve_mixed_precision(name: str, device: torch.device, setting: str = "sft.mixed_precision") -> str:
    """``auto`` -> bf16 where bf16 is fast on ``device`` (:mod:`lmpolicy.precision`), else no."""
    from lmpolicy.precision import PrecisionError, mixed_precision

    try:
        return mixed_precision(name, device, setting)
    except PrecisionError as exc:
        raise SFTError(str(exc)) from None
