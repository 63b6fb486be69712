"""The ``grpo`` and ``rollout`` settings of a GRPO run (:class:`GRPOConfig`, :class:`RolloutConfig`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from geomjax.config import check_fields, config_from_mapping, setting
from geomjax.errors import UserError
from lmpolicy.lora import LoRAFields
from lmpolicy.model_config import GenerationConfig
from trainer.sft_config import yaml_no_precision


class GRPOError(UserError):
    """A GRPO setting, input or rollout is unusable; the message names it."""


@dataclass(frozen=True)
class GRPOConfig:
    """GRPO on the SFT LoRA adapters (the paper's Level 2; trainer/grpo.py), the ``grpo`` group.
    Names follow TRL's GRPOConfig where the meaning is the same; the paper's sweep axes are
    alpha, beta_kl and group_size. The logged loss carries no signal at num_iterations=1 while
    the gradient does (ratio 1: its value is the mean advantage, 0, or with sequence_sum the
    length-weighted one): see trainer/grpo_algos.py and trainer/grpo.py. Watch reward and kl
    instead. Presets: grpo=cpu (2 Ray workers, a few minutes on 2 cores), grpo=gpu (the
    paper's scale)."""

    alpha: float | None = setting(None,
                                  "paper: reward R = 1 / (1 + alpha * C) for the GRPO scorer; "
                                  "null: reward.alpha")
    beta_kl: float = setting(0.04,
                             "paper beta_KL (TRL: beta): weight of the k3 KL to the reference; 0: "
                             "no KL term")
    group_size: int = setting(8, "paper G (TRL: num_generations): completions sampled per prompt")
    prompts_per_step: int = setting(8,
                                    "prompts per GRPO step (batch = prompts_per_step x group_size "
                                    "completions)")
    steps: int = setting(200,
                         "GRPO steps (rollout + update); a step is num_iterations optimizer steps")
    lr: float = setting(1.0e-5, "peak learning rate (AdamW) of the LoRA weights")
    weight_decay: float = setting(0.0, "AdamW weight decay")
    betas: tuple[float, ...] = setting((0.9, 0.999), "AdamW betas")
    schedule: str = setting("constant",
                            "learning rate after warm-up: constant | cosine | linear (decay to 0)")
    warmup_steps: int = setting(0,
                                "optimizer steps of linear warm-up (used when warmup_ratio is 0)")
    warmup_ratio: float = setting(0.0,
                                  "warm-up as a fraction of all optimizer steps (wins over "
                                  "warmup_steps when > 0)")
    temperature: float = setting(GenerationConfig.temperature,
                                 "sampling temperature; the learner divides logits by it too "
                                 "(ratio 1 at lag 0)")
    top_p: float = setting(GenerationConfig.top_p,
                           "nucleus sampling mass in (0, 1]; not reflected in log-probs (as TRL)")
    top_k: int = setting(GenerationConfig.top_k, "keep the k most likely tokens when sampling; 0: off")
    max_new_tokens: int | str = setting(GenerationConfig.max_new_tokens,
                                        "TRL max_completion_length: auto (header + rows x tokens "
                                        "per row + 16) or an integer")
    epsilon: float = setting(0.2,
                             "PPO / TRL epsilon: lower clip of the importance ratio (1 - epsilon)")
    epsilon_high: float | None = setting(None,
                                         "TRL / DAPO clip-higher: upper clip 1 + epsilon_high "
                                         "(DAPO 0.28); null: epsilon")
    scale_rewards: str = setting("group",
                                 "TRL: group (paper: A = (R - mean) / (std + eps)) | batch | none "
                                 "(Dr. GRPO)")
    adv_eps: float = setting(1.0e-4, "paper epsilon: stabiliser of the advantage's std division")
    loss_type: str = setting("sequence_sum",
                             "sequence_sum (paper: sum of log p over tokens) | grpo | token_mean "
                             "(DAPO) | dr_grpo")
    num_iterations: int = setting(1,
                                  "TRL num_iterations (PPO epochs): updates per rollout batch (> "
                                  "1: ratio and clipping act)")
    block_credit: float = setting(0.0,
                                  "per-opening credit w (issue 20): each token's advantage is (1 - w) "
                                  "A + w A_block, A_block the group-relative advantage of 'this "
                                  "answer got through opening b' for the block (K rows) the token "
                                  "is in; 0: the paper's one advantage per answer")
    zero_std_groups: str = setting("keep",
                                   "groups whose G rewards are equal: keep (advantage 0, KL still "
                                   "acts) | drop (DAPO filter)")
    mask_truncated_completions: bool = setting(False,
                                               "TRL / DAPO: completions cut at max_new_tokens "
                                               "leave the loss")
    max_version_lag: int = setting(0,
                                   "0: refuse a group sampled with an older adapter version; N: "
                                   "accept lag <= N (ratio + clipping correct it)")
    reference: str = setting("sft",
                             "KL reference: sft (the frozen SFT adapter, the paper) | base (the "
                             "bare base model)")
    init: str = setting("sft",
                        "start from: sft (the adapter= folder, the paper) | fresh (new LoRA on the"
                        " base; needs reference=base)")
    lora_r: int = setting(LoRAFields.lora_r, "LoRA rank (init=fresh only; an SFT adapter keeps its own)")
    lora_alpha: float = setting(LoRAFields.lora_alpha, "LoRA alpha (init=fresh only)")
    target_modules: tuple[str, ...] = setting(LoRAFields.target_modules, "LoRA targets (init=fresh only)")
    micro_batch: int = setting(4,
                               "sequences per forward/backward (gradient accumulated over the "
                               "whole step)")
    max_grad_norm: float = setting(1.0, "gradient clipping by global norm (0: off)")
    gradient_checkpointing: bool = setting(False,
                                           "recompute activations in backward (less memory, ~30% "
                                           "slower)")
    mixed_precision: str = setting("auto",
                                   "auto (bf16 where bf16 is fast: a GPU with bf16, a CPU with AMX"
                                   " / AVX512_BF16; else no; lmpolicy/precision.py) | no | bf16 | "
                                   "fp16 (GPU only)")
    seed: int = setting(0,
                        "seed of the scene order (a permutation per epoch), rollout streams, fresh"
                        " LoRA init")
    threads: int = setting(2,
                           "torch CPU threads of the learner (torch.set_num_threads); 0: leave "
                           "torch's default")
    checkpoint_every: int = setting(50,
                                    "checkpoint every N steps (and at the end); 0: at the end only")
    checkpoint_keep: int = setting(2, "checkpoints kept (the newest)")
    log_every: int = setting(1, "steps per CSV / TensorBoard row")
    log_completions: int = setting(1,
                                   "groups per step whose answers (text, reward, verdict) go to "
                                   "completions.jsonl; 0: off")
    summary_steps: int = setting(10,
                                 "the run summary's final reward / success / kl: mean over the "
                                 "last N steps")
    progress: bool | str = setting("auto",
                                   "tqdm progress bar: true | false | auto (when stderr is a "
                                   "terminal)")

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
            (0.0 <= self.block_credit <= 1.0, "block_credit", "must be in [0, 1] (0: off)"),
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
    """GRPO rollout workers (rollout_workers/: sample G completions per prompt, score them with
    the shared verifier), the ``rollout`` group."""

    num_workers: int = setting(2,
                               "Ray actors that sample and score; 0: one worker inside the "
                               "learner's process (no Ray)")
    cpus_per_worker: float | None = setting(None,
                                            "Ray logical CPUs per actor (fractions allowed); null:"
                                            " cluster CPUs / (workers + 2), at most 1")
    threads: int = setting(1,
                           "torch threads per Ray worker (the in-process worker uses the learner's"
                           " grpo.threads)")
    batch_size: int = setting(0,
                              "sequences per decode batch; 0: one task (its G samples) per batch "
                              "(bit-reproducible)")
    max_restarts: int = setting(3,
                                "dead or hung workers replaced per rollout call before the step "
                                "fails")
    prefill: str | None = setting(None,
                                  "text put after the assistant header (e.g. \"x,y,phi\\n\"); trained"
                                  " and scored as part of the answer")
    reward_fn: str | None = setting(None,
                                    "module:function (text, scene) -> float that replaces the "
                                    "verifier's reward (tests, experiments)")
    progress_weight: float = setting(0.0,
                                     "reward shaping: (1 - w) R + w * (openings passed before the first "
                                     "failing waypoint) / openings; 0: the paper's R = 1 / (1 + alpha C)")
    guided_budget: int = setting(0,
                                 "guided rollouts: per task and step one verifier-guided search "
                                 "(lmpolicy/guided.py) of at most this many sampled blocks; a feasible "
                                 "answer it finds replaces the group's last completion; 0: off")
    guided_n: int = setting(8, "guided rollouts: candidate blocks sampled for each kept prefix")
    guided_beam: int = setting(2, "guided rollouts: prefixes kept after each level (<= guided_n)")

    def __post_init__(self) -> None:
        checks = [
            (self.guided_budget >= 0, "guided_budget", "must be >= 0 (0: off)"),
            (self.guided_n >= 1, "guided_n", "must be >= 1"),
            (1 <= self.guided_beam <= self.guided_n, "guided_beam", "must be in [1, rollout.guided_n]"),
            (self.num_workers >= 0, "num_workers", "must be >= 0 (0: in-process)"),
            (self.cpus_per_worker is None or self.cpus_per_worker > 0, "cpus_per_worker",
             "null or > 0 (fractions allowed)"),
            (self.threads >= 1, "threads", "must be >= 1"),
            (self.batch_size >= 0, "batch_size", "must be >= 0 (0: one task per batch)"),
            (self.max_restarts >= 0, "max_restarts", "must be >= 0"),
            (self.reward_fn is None or ":" in self.reward_fn, "reward_fn",
             "null or module:function"),
            (0.0 <= self.progress_weight <= 1.0, "progress_weight", "must be in [0, 1]"),
        ]
        check_fields(self, "rollout", checks, GRPOError)

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> RolloutConfig:
        return config_from_mapping(cls, cfg, "rollout", GRPOError)
