"""Training checkpoints, generic for SFT and the GRPO learner.

A checkpoint is a folder ``<root>/step-NNNNNNNN`` with the trainable weights
(``trainable.safetensors``), ``optimizer.pt``, ``scheduler.pt``, ``rng.pt`` (python,
numpy, torch CPU and CUDA generator states) and ``state.json`` (step, epoch, position in
the epoch, and whatever else the trainer keeps: notes, statistics). It is written into a
temporary sibling and renamed into place, so a kill leaves either no checkpoint or a
complete one; :func:`latest` returns the newest complete one. The trainers reach it
through :class:`trainer.engine.TrainingEngine`, which supplies their optimizer and schedule.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

MARKER = "state.json"  # written last


def rng_state() -> dict[str, Any]:
    """Every RNG a training step can draw from."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(),
             "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def save(root: Path, step: int, *, weights: Mapping[str, torch.Tensor], optimizer: Any = None,
         scheduler: Any = None, state: Mapping[str, Any] | None = None, keep: int = 2) -> Path:
    """Write checkpoint ``step`` under ``root`` atomically; keep the newest ``keep``."""
    from safetensors.torch import save_file

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    dest = root / f"step-{step:08d}"
    tmp = root / f".{dest.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    tmp.mkdir()
    try:
        save_file({k: v.detach().cpu().contiguous() for k, v in weights.items()},
                  str(tmp / "trainable.safetensors"))
        if optimizer is not None:
            torch.save(optimizer.state_dict(), tmp / "optimizer.pt")
        if scheduler is not None:
            torch.save(scheduler.state_dict(), tmp / "scheduler.pt")
        torch.save(rng_state(), tmp / "rng.pt")
        (tmp / MARKER).write_text(json.dumps({"step": step, **dict(state or {})}, indent=1) + "\n")
        if dest.exists():
            shutil.rmtree(dest)
        tmp.rename(dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for old in sorted(p for p in root.glob("step-*") if (p / MARKER).is_file())[:-max(1, keep)]:
        shutil.rmtree(old, ignore_errors=True)
    return dest


def latest(root: Path) -> Path | None:
    """The newest complete checkpoint under ``root``, or None."""
    done = sorted(p for p in Path(root).glob("step-*") if (p / MARKER).is_file())
    return done[-1] if done else None


def load(path: Path, *, optimizer: Any = None, scheduler: Any = None,
         restore_rng: bool = True) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(weights, state) of checkpoint ``path``; loads optimizer/scheduler state in place."""
    from safetensors.torch import load_file

    path = Path(path)
    weights = load_file(str(path / "trainable.safetensors"))
    if optimizer is not None:
        optimizer.load_state_dict(torch.load(path / "optimizer.pt", weights_only=False))
    if scheduler is not None:
        scheduler.load_state_dict(torch.load(path / "scheduler.pt", weights_only=False))
    if restore_rng:
        set_rng_state(torch.load(path / "rng.pt", weights_only=False))
    state = json.loads((path / MARKER).read_text())
    return weights, state


__all__ = ["latest", "load", "rng_state", "save", "seed_everything", "set_rng_state"]
