"""The ``sft`` settings (:class:`SFTConfig`) and how its precision setting resolves."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from geomjax.config import check_fields, config_from_mapping, setting
from geomjax.errors import UserError
from lmpolicy.lora import LoRAFields


class SFTError(UserError):
    """An SFT setting is unusable; the message names the setting."""


@dataclass(frozen=True)
class SFTConfig(LoRAFields):
    """LoRA SFT recipe (trainer/sft.py), the ``sft`` group: the LoRA fields
    (:class:`lmpolicy.lora.LoRAFields`), then the training settings. Presets in conf/sft/
    inherit these defaults: sft=cpu (reduced scale, <= 10 min on 2 cores), sft=gpu."""

    frozen_cache: bool = setting(True,
                                 "with lora_layers: cache the hidden states entering the first "
                                 "adapted layer once per sequence (exact: the layers below are "
                                 "frozen); one process only")
    save_frozen_cache: bool = setting(False,
                                      "write those states to out/frozen_cache.safetensors when the"
                                      " run ends (a branch of it, sft.branch_from, reuses them: "
                                      "~40 s for 60 demonstrations on 2 cores)")
    init_adapter: str | None = setting(None,
                                       "start from this LoRA adapter folder (same r / targets / "
                                       "layers), e.g. failure-driven SFT continuing a plain SFT "
                                       "run; with failure_notes its first notes come before "
                                       "training")
    branch_from: str | None = setting(None,
                                      "another sft run folder: start from its checkpoint at the "
                                      "start of epoch branch_epoch (weights, Adam state, schedule,"
                                      " data order), e.g. failure-driven SFT sharing a plain run's"
                                      " first epochs; shapes and schedule must match")
    branch_epoch: int | None = setting(None,
                                       "the epoch of branch_from to start at (its run needs "
                                       "sft.checkpoint_keep large enough to keep it)")
    lr: float = setting(2.0e-4, "peak learning rate (AdamW)")
    weight_decay: float = setting(0.0, "AdamW weight decay on the LoRA weights")
    betas: tuple[float, ...] = setting((0.9, 0.999), "AdamW betas")
    schedule: str = setting("cosine",
                            "learning-rate schedule after warm-up: cosine | linear | constant")
    warmup_steps: int = setting(0,
                                "optimizer steps of linear warm-up (used when warmup_ratio is 0)")
    warmup_ratio: float = setting(0.03,
                                  "warm-up as a fraction of all optimizer steps (wins over "
                                  "warmup_steps when > 0)")
    batch_size: int = setting(1, "sequences per micro-batch per device")
    grad_accum: int = setting(4,
                              "micro-batches per optimizer step (effective batch = batch_size x "
                              "grad_accum x devices)")
    epochs: int = setting(3, "passes over the training set")
    max_steps: int | None = setting(None,
                                    "stop after this many optimizer steps (null: run all epochs; a"
                                    " checkpoint is written there)")
    max_length: int = setting(2048,
                              "longest training sequence in tokens (prompt + note + completion)")
    on_truncate: str = setting("error",
                               "a sequence longer than max_length: error (fail loudly) | drop "
                               "(skip it and count it)")
    limit: int | None = setting(None, "use only the first N demonstrations (null: all)")
    max_grad_norm: float = setting(1.0, "gradient clipping by global norm (0: off)")
    gradient_checkpointing: bool = setting(False,
                                           "recompute activations in backward (less memory, ~30% "
                                           "slower)")
    base_dtype: str | None = setting("auto",
                                     "storage dtype of the frozen base weights: auto (model.dtype,"
                                     " whose auto is bf16 where bf16 is fast, else float32) | "
                                     "float32 | bfloat16 | float16; LoRA weights stay float32")
    mixed_precision: str = setting("auto",
                                   "auto (bf16 where bf16 is fast: a GPU with bf16, a CPU with AMX"
                                   " / AVX512_BF16; else no; lmpolicy/precision.py) | no | bf16 | "
                                   "fp16 (GPU only)")
    seed: int = setting(0, "seed of LoRA init, data order (a permutation per epoch), dropout")
    threads: int = setting(2, "torch CPU threads (torch.set_num_threads); 0: leave torch's default")
    structure_weight: float = setting(1.0,
                                      "loss weight of the token after each line break (another row"
                                      " or the end of turn: the row-count decision); 1: the plain "
                                      "loss")
    failure_notes: bool = setting(False,
                                  "true: failure-driven SFT (notes from the current model after "
                                  "each epoch); false: plain LoRA SFT")
    notes_max_prompts: int | None = setting(None,
                                            "re-answer at most this many training prompts per "
                                            "refresh (a seeded subset; null: all)")
    notes_batch_size: int = setting(8, "sequences per generate call in the refresh")
    notes_autocast: bool | str = setting("auto",
                                         "refresh generation under the training autocast: auto "
                                         "(GPU yes, CPU no) | true | false. CPU, LoRA model, 2 "
                                         "threads, 4 answers: 22 s with autocast, 12 s without")
    notes_final: bool = setting(False,
                                "also refresh after the last epoch (statistics of the final model;"
                                " its notes train nothing)")
    notes_every: int = setting(1,
                               "refresh the notes after every N-th epoch (1: each epoch, as the "
                               "paper; 2 halves the refresh time of a many-epoch CPU run)")
    notes_feasible: bool = setting(True,
                                   "a feasible refresh answer's prompt gets the 'feasible' note (the "
                                   "paper); false: notes only on failure, a solved example trains "
                                   "with the evaluation prompt")
    notes_dropout: float = setting(0.0,
                                   "each epoch, train each noted example without its note with "
                                   "this probability (0: the paper; the notes select the failed, "
                                   "mostly long answers, and evaluation shows no note)")
    notes_pair: bool = setting(False,
                               "true: each noted example trains in the same micro-batch as its "
                               "note-free copy (the prompt evaluation shows), so the optimizer "
                               "steps and the schedule stay those of plain SFT; false: a noted "
                               "example replaces its note-free copy (the paper)")
    checkpoint_every: int = setting(0,
                                    "also checkpoint every N optimizer steps (0: at the end of "
                                    "each epoch only)")
    checkpoint_keep: int = setting(2, "checkpoints kept (the newest)")
    log_every: int = setting(1, "optimizer steps per CSV / TensorBoard row")
    progress: bool | str = setting("auto",
                                   "tqdm progress bar: true | false | auto (when stderr is a "
                                   "terminal)")

    def __post_init__(self) -> None:
        checks = [
            *self.lora_checks(),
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
            (not (self.notes_pair and self.notes_dropout > 0), "notes_pair",
             "pairs keep every note and its note-free copy: leave sft.notes_dropout at 0"),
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
