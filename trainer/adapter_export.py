"""Adapter folders from training checkpoints, and adapters stored in another precision.

A GRPO (or SFT) checkpoint holds the LoRA weights under peft's in-memory names
(``...lora_A.default.weight``); an adapter folder holds them under the saved names
(``...lora_A.weight``) beside ``adapter_config.json`` and the card (``narrowpass.json``).
:func:`checkpoint_adapter` turns checkpoint N of a run into an adapter that ``narrowpass
eval model.adapter=DIR`` loads, so the learning recipe measures held-out success every N
GRPO steps from the checkpoints the run keeps anyway, without evaluating inside the learner.
:func:`convert_adapter` stores an adapter in bf16 (half the bytes: the shipped planner under
``models/``); peft casts the weights to the model's dtype when it loads them.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch

from geomjax.errors import UsageError

ADAPTER_WEIGHTS = "adapter_model.safetensors"
ADAPTER_CONFIG = "adapter_config.json"
CARD = "narrowpass.json"
DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def _dtype(name: str | None) -> torch.dtype | None:
    if name is None:
        return None
    if name not in DTYPES:
        raise UsageError(f"dtype={name!r}: one of {', '.join(DTYPES)}")
    return DTYPES[name]


def _write(dest: Path, weights: dict[str, torch.Tensor], template: Path, card_extra: dict) -> Path:
    from safetensors.torch import save_file

    for name in (ADAPTER_CONFIG,):
        if not (template / name).is_file():
            raise UsageError(f"{template}: no {name} (not a LoRA adapter folder)")
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file({k: v.contiguous() for k, v in weights.items()}, str(tmp / ADAPTER_WEIGHTS))
    shutil.copy2(template / ADAPTER_CONFIG, tmp / ADAPTER_CONFIG)
    card = {}
    if (template / CARD).is_file():
        card = json.loads((template / CARD).read_text())
    card.update(card_extra)
    (tmp / CARD).write_text(json.dumps(card, indent=1, sort_keys=True, default=str) + "\n")
    if dest.exists():
        shutil.rmtree(dest)
    tmp.rename(dest)
    return dest


def checkpoint_adapter(checkpoint: Path, template: Path, dest: Path, *, dtype: str | None = None,
                       trained_by: str = "grpo") -> Path:
    """Checkpoint folder (``step-NNNNNNNN``) -> adapter folder ``dest``, with ``template``'s
    adapter_config.json and card (the run's starting adapter: same rank, targets, prompt)."""
    from safetensors.torch import load_file

    checkpoint, template, dest = Path(checkpoint), Path(template), Path(dest)
    weights_file = checkpoint / "trainable.safetensors"
    if not weights_file.is_file():
        raise UsageError(f"{checkpoint}: no trainable.safetensors (not a training checkpoint)")
    cast = _dtype(dtype)
    weights = {}
    for key, value in load_file(str(weights_file)).items():
        if "lora_" not in key:
            raise UsageError(f"{weights_file}: {key} is not a LoRA weight (only LoRA runs export)")
        name = key.replace(".default.", ".")
        weights[name] = value.to(cast) if cast is not None else value
    state = json.loads((checkpoint / "state.json").read_text()) if (checkpoint / "state.json").is_file() else {}
    return _write(dest, weights, template, {"trained_by": trained_by,
                                            "exported_from": {"checkpoint": str(checkpoint),
                                                              "step": state.get("step")}})


def convert_adapter(source: Path, dest: Path, dtype: str = "bfloat16") -> Path:
    """A copy of adapter ``source`` with its weights stored in ``dtype``."""
    from safetensors.torch import load_file

    source, dest = Path(source), Path(dest)
    if not (source / ADAPTER_WEIGHTS).is_file():
        raise UsageError(f"{source}: no {ADAPTER_WEIGHTS} (not a LoRA adapter folder)")
    cast = _dtype(dtype)
    weights = {k: v.to(cast) for k, v in load_file(str(source / ADAPTER_WEIGHTS)).items()}
    return _write(dest, weights, source, {"weights_dtype": dtype, "converted_from": str(source)})


__all__ = ["checkpoint_adapter", "convert_adapter"]
