"""LoRA adapters on the policy's base model: one target list and one constructor, shared by
SFT, GRPO and the rollout workers (a worker builds the learner's adapter shape from the
``lora`` settings it is sent)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from geomjax.config import check_fields, config_from_mapping, setting
from geomjax.errors import UserError

DEFAULT_TARGETS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")


class LoRAError(UserError):
    """A LoRA setting does not fit the model; the message names the setting."""


@dataclass(frozen=True)
class LoRAFields:
    """An adapter's shape, written once: the ``sft`` group (:class:`trainer.sft_config.SFTConfig`)
    and :class:`LoRAConfig` inherit these fields; ``grpo`` takes its ``lora_r``,
    ``lora_alpha`` and ``target_modules`` defaults from here."""

    lora_r: int = setting(16, "LoRA rank")
    lora_alpha: float = setting(32, "LoRA alpha (scale = alpha / r)")
    lora_dropout: float = setting(0.05, "dropout on the LoRA input (0: off; deterministic by seed)")
    target_modules: tuple[str, ...] = setting(DEFAULT_TARGETS, "attention and MLP projections")
    lora_layers: int | None = setting(None,
                                      "LoRA on the last N decoder layers only (null: every layer);"
                                      " backward stops at the first adapted layer")

    def lora_checks(self) -> list[tuple[bool, str, str]]:
        """The range checks of the LoRA fields, for :func:`geomjax.config.check_fields`."""
        return [
            (self.lora_r >= 1, "lora_r", "must be >= 1"),
            (0 <= self.lora_dropout < 1, "lora_dropout", "must be in [0, 1)"),
            (len(self.target_modules) > 0, "target_modules", "must name at least one module"),
            (self.lora_layers is None or self.lora_layers >= 1, "lora_layers",
             "null (every layer) or >= 1 (the last N decoder layers)"),
        ]


@dataclass(frozen=True)
class LoRAConfig(LoRAFields):
    """An adapter's shape and the seed of its initialisation: what a rollout worker needs to
    build the learner's adapter before the first weights arrive."""

    seed: int = setting(0, "seed of the LoRA initialisation")

    def __post_init__(self) -> None:
        check_fields(self, "lora", self.lora_checks(), LoRAError)

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None, group: str = "lora") -> LoRAConfig:
        return config_from_mapping(cls, cfg, group, LoRAError)


def lora_target_names(model: Any, targets: Sequence[str]) -> list[str]:
    """Full names of the Linear modules whose last name part is in ``targets``."""
    names = [n for n, m in model.named_modules()
             if isinstance(m, torch.nn.Linear) and n.split(".")[-1] in set(targets)]
    missing = sorted(set(targets) - {n.split(".")[-1] for n in names})
    if missing:
        raise LoRAError(f"sft.target_modules: no Linear module named {', '.join(missing)} in this "
                       "model")
    return names


def add_lora(model: Any, sc: Any) -> Any:
    """Wrap ``model`` (frozen) with fresh LoRA adapters, initialised from ``sc.seed``.

    ``sc``: a :class:`LoRAConfig`, or any settings with its fields (``SFTConfig``).
    """
    from peft import LoraConfig, get_peft_model

    from lmpolicy.frozen_prefix import supports, top_layer_indices

    lora_target_names(model, sc.target_modules)
    layers = None
    if sc.lora_layers is not None:
        if not supports(model):
            raise LoRAError("sft.lora_layers: this model has no Llama-style decoder layers "
                           "(model.model.layers); leave it null")
        layers = top_layer_indices(model, sc.lora_layers)
    config = LoraConfig(r=sc.lora_r, lora_alpha=sc.lora_alpha, lora_dropout=sc.lora_dropout,
                        target_modules=list(sc.target_modules), bias="none", task_type="CAUSAL_LM",
                        layers_to_transform=layers, layers_pattern="layers" if layers else None)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(sc.seed)
        return get_peft_model(model, config)
