"""The plumbing SFT and the GRPO learner share, so that the two trainers differ only in what they train.

Both trainers train LoRA weights of a frozen base under Accelerate, with AdamW on a
warm-up + decay schedule, clip by global norm, checkpoint so that a resumed run ends
bitwise where an uninterrupted one does, and write the same run files (``config.json``,
``log.csv`` + TensorBoard, ``summary.json``, ``checkpoints/``). Kept in one place:

- :class:`TrainingEngine`: the Accelerator (built after a state reset), the optimizer and
  its schedule, :meth:`~TrainingEngine.clip_and_step`, checkpoint save / resume (on
  :mod:`trainer.checkpoint`) and the run files (on :mod:`trainer.train_log`);
- :class:`LRSchedule`, :func:`warmup_steps`: the one learning-rate shape both configs name;
- :func:`freeze_base`: the frozen base with gradient checkpointing as configured;
- :func:`epoch_order`: the seeded data order (SFT's epochs, GRPO's scene stream);
- :func:`trainable_state` / :func:`load_trainable`: what a checkpoint holds of the model;
- :func:`plain`: a composed (OmegaConf) config as plain containers.

What differs stays with the trainers: the loss and its micro-batching, the data or the
rollouts, how the mixed precision is resolved and which errors name which settings.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from geomjax.config import plain_config
from trainer import checkpoint as ckpt
from trainer.train_log import TrainLog


def plain(cfg: Any) -> dict:
    """A composed config as plain dicts and lists, resolved: the trainers read it with ``get``
    and write it to ``config.json``, neither of which an OmegaConf node does the same way."""
    return dict(plain_config(cfg))


def epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    """The data order of an epoch: a permutation drawn from (seed, epoch) alone, so a
    resumed run needs no sampler state to continue the same order."""
    return np.random.default_rng([int(seed), int(epoch)]).permutation(n)


class LRSchedule:
    """Linear warm-up then cosine / linear decay to 0 / constant, as a LambdaLR factor.

    Warm-up step s (0-based) gets (s + 1) / (warmup + 1) so the first step already moves;
    past the last step the factor stays at its final value. A plain picklable object (not
    a lambda) so that the scheduler's state can be checkpointed.
    """

    def __init__(self, kind: str, warmup: int, total: int) -> None:
        self.kind, self.warmup, self.total = kind, int(warmup), max(1, int(total))

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return (step + 1) / (self.warmup + 1)
        if self.kind == "constant":
            return 1.0
        progress = min(1.0, (step - self.warmup) / max(1, self.total - self.warmup))
        if self.kind == "linear":
            return max(0.0, 1.0 - progress)
        return 0.5 * (1.0 + math.cos(math.pi * progress))


class OptimizerSettings(Protocol):
    """The optimizer fields :class:`~trainer.sft_config.SFTConfig` and
    :class:`~trainer.grpo_config.GRPOConfig` both carry, under the same names."""

    lr: float
    betas: Any
    weight_decay: float
    schedule: str
    warmup_steps: int
    warmup_ratio: float


def warmup_steps(settings: OptimizerSettings, total: int) -> int:
    """``warmup_ratio`` of the run's optimizer steps when set, else ``warmup_steps``."""
    return round(settings.warmup_ratio * total) if settings.warmup_ratio > 0 else settings.warmup_steps


def freeze_base(base: Any, gradient_checkpointing: bool) -> None:
    """Freeze every base weight (only the adapters added afterwards train) and, when asked,
    recompute activations in backward instead of keeping them (non-reentrant: the frozen
    inputs carry no grad, which the reentrant variant would refuse)."""
    base.requires_grad_(False)
    if gradient_checkpointing:
        if hasattr(base, "activation_checkpointing_enable"):  # transformers >= 5.x
            base.activation_checkpointing_enable(activation_checkpointing_kwargs={"use_reentrant": False})
        else:
            base.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
        base.config.use_cache = False


def trainable_state(model: Any) -> dict[str, torch.Tensor]:
    """The trainable (LoRA) parameters by name: all a checkpoint needs of the model, the
    frozen base being rebuilt from its own files."""
    return {n: p.detach().clone() for n, p in model.named_parameters() if p.requires_grad}


def load_trainable(model: Any, weights: Mapping[str, torch.Tensor], error: Exception | None = None) -> None:
    """Copy checkpointed trainable weights into ``model`` in place (the optimizer holds these
    very tensors). ``error`` is raised when the names differ from the model's trainable
    ones: each trainer names the settings that would explain it."""
    params = dict(model.named_parameters())
    names = {n for n, p in params.items() if p.requires_grad}
    if set(weights) != names:
        raise error if error is not None else ValueError(
            "the checkpoint's trainable parameters do not match this model's")
    with torch.no_grad():
        for name, value in weights.items():
            params[name].copy_(value.to(params[name].device, params[name].dtype))


class TrainingEngine:
    """A trainer's Accelerator, optimizer, schedule, checkpoints and run files under ``out``.

    Built in two steps because the trainers need the device (from the Accelerator) to
    load the model, and the model to build the optimizer: construct, load the model, then
    :meth:`prepare`. Only the main process writes files; with one process (GRPO, or SFT
    without ``accelerate launch``) that is every call.
    """

    def __init__(self, out: Path, *, cpu: bool, mixed_precision: str, seed: int) -> None:
        from accelerate import Accelerator
        from accelerate.state import AcceleratorState

        # A trainer may be built several times in one process (tests, benchmarks, sweeps)
        # with another mixed precision: keep the process-level state (device, process
        # group), drop the rest.
        AcceleratorState._reset_state(reset_partial_state=False)
        self.accelerator = Accelerator(cpu=cpu, mixed_precision=mixed_precision,
                                       gradient_accumulation_steps=1)  # the trainers accumulate, weighted
        self.device: torch.device = self.accelerator.device
        self.out = Path(out)
        self.checkpoint_root = self.out / "checkpoints"
        self.params: list[torch.nn.Parameter] = []
        self.optimizer: Any = None
        self.scheduler: Any = None
        # seeded before the model loads: a fresh LoRA's initialisation draws from torch's RNG
        ckpt.seed_everything(seed)

    @property
    def main(self) -> bool:
        return self.accelerator.is_main_process

    @property
    def lr(self) -> float:
        """The learning rate the next optimizer step uses (what the logs show for it)."""
        return self.optimizer.param_groups[0]["lr"]

    # -- optimizer ---------------------------------------------------------------------

    def prepare(self, model: Any, params: Iterable[torch.nn.Parameter], settings: OptimizerSettings,
                total_steps: int) -> Any:
        """AdamW over ``params`` on the :class:`LRSchedule` of ``total_steps`` optimizer
        steps, then the model and optimizer through ``accelerator.prepare``; the prepared
        model. The scheduler steps the raw optimizer, as it did before prepare."""
        self.params = list(params)
        self.optimizer = torch.optim.AdamW(self.params, lr=settings.lr, betas=tuple(settings.betas),
                                           weight_decay=settings.weight_decay)
        schedule = LRSchedule(settings.schedule, warmup_steps(settings, total_steps), total_steps)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, schedule)
        model, self.optimizer = self.accelerator.prepare(model, self.optimizer)
        return model

    def grad_norm(self) -> float:
        """The global gradient norm over the trainable parameters (logged when not clipping)."""
        return float(torch.norm(torch.stack([p.grad.detach().norm() for p in self.params
                                             if p.grad is not None])))

    def clip_and_step(self, max_grad_norm: float) -> float:
        """Clip by global norm (``max_grad_norm`` <= 0: no clipping), step the optimizer and
        the schedule, drop the gradients; the norm before clipping, for the log."""
        if max_grad_norm > 0:
            norm = float(self.accelerator.clip_grad_norm_(self.params, max_grad_norm))
        else:
            norm = self.grad_norm()
        self.optimizer.step()
        self.scheduler.step()
        self.optimizer.zero_grad(set_to_none=True)
        return norm

    # -- checkpoints ---------------------------------------------------------------------

    def latest_checkpoint(self) -> Path | None:
        return ckpt.latest(self.checkpoint_root)

    def save_checkpoint(self, step: int, model: Any, state: Mapping[str, Any], keep: int) -> Path | None:
        """Checkpoint ``step``: ``model``'s trainable weights, optimizer, schedule, RNGs and the
        trainer's ``state`` (written by the main process; every process waits for it, so none
        runs ahead of a checkpoint another may resume from). Its folder on the main process."""
        path = None
        if self.main:
            path = ckpt.save(self.checkpoint_root, step, weights=trainable_state(model),
                             optimizer=self.optimizer, scheduler=self.scheduler, state=state, keep=keep)
        self.accelerator.wait_for_everyone()
        return path

    def load_checkpoint(self, path: Path, model: Any, mismatch: Exception) -> dict[str, Any]:
        """Restore checkpoint ``path`` into ``model``, the optimizer, the schedule and the RNGs;
        the trainer's state (with ``step``). ``mismatch``: raised when its weights are not
        this model's trainable ones."""
        weights, state = ckpt.load(path, optimizer=self.optimizer, scheduler=self.scheduler)
        load_trainable(model, weights, mismatch)
        return state

    # -- run files -----------------------------------------------------------------------

    def write_config(self, cfg: Mapping[str, Any], precision: Mapping[str, Any]) -> None:
        """``config.json``: the composed config as run, with the precision it resolved to."""
        if self.main:
            (self.out / "config.json").write_text(json.dumps({**cfg, "precision": precision}, indent=1,
                                                             default=str) + "\n")

    def open_log(self, columns: Iterable[str], resume_step: int | None) -> TrainLog | None:
        """``log.csv`` + TensorBoard, keeping the rows up to ``resume_step`` (None: a fresh
        file); None on the other processes."""
        return TrainLog(self.out, list(columns), resume_step=resume_step) if self.main else None

    def progress(self, setting: bool | str, *, total: int, initial: int, desc: str) -> Any:
        """A step bar on the main process; ``setting`` ``auto``: only when stderr is a terminal."""
        from tqdm import tqdm

        show = setting if setting != "auto" else sys.stderr.isatty()
        return tqdm(total=total, initial=initial, desc=desc, unit="step", disable=not (show and self.main))

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        if self.main:
            (self.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")


__all__ = ["LRSchedule", "OptimizerSettings", "TrainingEngine", "epoch_order", "freeze_base",
           "load_trainable", "plain", "trainable_state", "warmup_steps"]
