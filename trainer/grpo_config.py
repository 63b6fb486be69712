"""The ``grpo`` and ``rollout`` settings of a GRPO run (:class:`GRPOConfig`, :class:`RolloutConfig`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from geomjax.config import check_fields, config_from_mapping
from geomjax.errors import UserError
from lmpolicy.lora import DEFAULT_TARGETS
from trainer.sft_config import yaml_no_precision


class GRPOError(UserError):
    """A GRPO setting, input or rollout is unusable; the message names it."""


@dataclass(frozen=True)
class GRPOConfig:
    """The ``grpo`` group (conf/grpo/default.yaml documents every field and its source)."""

    alpha: float | None = None
    beta_kl: float = 0.04
    group_size: int = 8
    prompts_per_step: int = 8
    steps: int = 200
    lr: float = 1.0e-5
    weight_decay: float = 0.0
    betas: tuple[float, ...] = (0.9, 0.999)
    schedule: str = "constant"
    warmup_steps: int = 0
    warmup_ratio: float = 0.0
    temperature: float = 1.0
    top_p: float = 1.0
    top_k: int = 0
    max_new_tokens: int | str = "auto"
    epsilon: float = 0.2
    epsilon_high: float | None = None
    scale_rewards: str = "group"
    adv_eps: float = 1.0e-4
    loss_type: str = "sequence_sum"
    num_iterations: int = 1
    zero_std_groups: str = "keep"
    mask_truncated_completions: bool = False
    max_version_lag: int = 0
    reference: str = "sft"
    init: str = "sft"
    lora_r: int = 16
    lora_alpha: float = 32
    target_modules: tuple[str, ...] = DEFAULT_TARGETS
    micro_batch: int = 4
    max_grad_norm: float = 1.0
    gradient_checkpointing: bool = False
    mixed_precision: str = "auto"
    seed: int = 0
    threads: int = 2
    checkpoint_every: int = 50
    checkpoint_keep: int = 2
    log_every: int = 1
    log_completions: int = 1
    summary_steps: int = 10
    progress: bool | str = "auto"

    def __post_init__(self) -> None:
        from trainer.grpo_algos import ADVANTAGE_SCALINGS, LOSS_AGGREGATIONS

        checks = [
            (self.alpha is None or self.alpha > 0, "alpha", "null or > 0"),
            (self.beta_kl >= 0, "beta_kl", "must be >= 0"),
            (self.group_size >= 2, "group_size", "must be >= 2 (advantages are relative to the group)"),
            (self.prompts_per_step >= 1, "prompts_per_step", "must be >= 1"),
            (self.steps >= 1, "steps", "must be >= 1"),
            (self.lr > 0, "lr", "must be > 0"),
            (len(self.betas) == 2, "betas", "must be two numbers"),
            (self.schedule in ("constant", "cosine", "linear"), "schedule", "constant, cosine or linear"),
            (self.warmup_steps >= 0 and 0 <= self.warmup_ratio < 1, "warmup_ratio",
             "warmup_steps >= 0 and warmup_ratio in [0, 1)"),
            (self.temperature > 0, "temperature", "must be > 0 (GRPO samples)"),
            (0 < self.top_p <= 1, "top_p", "must be in (0, 1]"),
            (self.top_k >= 0, "top_k", "must be >= 0"),
            (self.max_new_tokens == "auto" or (isinstance(self.max_new_tokens, int)
                                              and self.max_new_tokens >= 1),
             "max_new_tokens", "auto or an integer >= 1"),
            (0 < self.epsilon < 1, "epsilon", "must be in (0, 1)"),
            (self.epsilon_high is None or self.epsilon_high > 0, "epsilon_high", "null or > 0"),
            (self.scale_rewards in ADVANTAGE_SCALINGS, "scale_rewards", ", ".join(ADVANTAGE_SCALINGS)),
            (self.adv_eps > 0, "adv_eps", "must be > 0"),
            (self.loss_type in LOSS_AGGREGATIONS, "loss_type", ", ".join(LOSS_AGGREGATIONS)),
            (self.num_iterations >= 1, "num_iterations", "must be >= 1"),
            (self.zero_std_groups in ("keep", "drop"), "zero_std_groups", "keep or drop"),
            (self.max_version_lag >= 0, "max_version_lag", "must be >= 0"),
            (self.reference in ("sft", "base"), "reference", "sft or base"),
            (self.init in ("sft", "fresh"), "init", "sft or fresh"),
            (not (self.init == "fresh" and self.reference == "sft"), "reference",
             "sft needs an SFT adapter; with grpo.init=fresh use grpo.reference=base"),
            (self.lora_r >= 1, "lora_r", "must be >= 1"),
            (len(self.target_modules) > 0, "target_modules", "must name at least one module"),
            (self.micro_batch >= 1, "micro_batch", "must be >= 1"),
            (self.max_grad_norm >= 0, "max_grad_norm", "must be >= 0"),
            (self.mixed_precision in ("auto", "no", "bf16", "fp16"), "mixed_precision",
             "auto, no, bf16 or fp16"),
            (self.threads >= 0, "threads", "must be >= 0"),
            (self.checkpoint_every >= 0, "checkpoint_every", "must be >= 0"),
            (self.checkpoint_keep >= 1, "checkpoint_keep", "must be >= 1"),
            (self.log_every >= 1, "log_every", "must be >= 1"),
            (self.log_completions >= 0, "log_completions", "must be >= 0"),
            (self.summary_steps >= 1, "summary_steps", "must be >= 1"),
            (self.progress in (True, False, "auto"), "progress", "true, false or auto"),
        ]
        check_fields(self, "grpo", checks, GRPOError)

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> GRPOConfig:
        return config_from_mapping(cls, yaml_no_precision(cfg), "grpo", GRPOError)

    @property
    def optimizer_steps(self) -> int:
        return self.steps * self.num_iterations


@dataclass(frozen=True)
class RolloutConfig:
    """The ``rollout`` group (conf/rollout/default.yaml documents every field)."""

    num_workers: int = 2
    cpus_per_worker: float | None = None
    threads: int = 1
    batch_size: int = 0
    max_restarts: int = 3
    prefill: str | None = None
    reward_fn: str | None = None

    def __post_init__(self) -> None:
        checks = [
            (self.num_workers >= 0, "num_workers", "must be >= 0 (0: in-process)"),
            (self.cpus_per_worker is None or self.cpus_per_worker > 0, "cpus_per_worker",
             "null or > 0 (fractions allowed)"),
            (self.threads >= 1, "threads", "must be >= 1"),
            (self.batch_size >= 0, "batch_size", "must be >= 0 (0: one task per batch)"),
            (self.max_restarts >= 0, "max_restarts", "must be >= 0"),
            (self.reward_fn is None or ":" in self.reward_fn, "reward_fn",
             "null or module:function"),
        ]
        check_fields(self, "rollout", checks, GRPOError)

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> RolloutConfig:
        return config_from_mapping(cls, cfg, "rollout", GRPOError)
