"""Model and generation settings (``model.*``, ``generation.*``) and where a model runs.

The model and its sampling are settings of the policy, shared by evaluation, SFT, GRPO and
the rollout workers; each is a frozen dataclass read by :func:`geomjax.config.config_from_mapping`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from geomjax.config import config_from_mapping, setting
from geomjax.errors import UserError


class ModelError(UserError):
    """A model setting or folder is unusable; the message names the setting."""


@dataclass(frozen=True)
class ModelConfig:
    """The ``model`` group (conf/model/*.yaml document every field; defaults: smollm2.yaml,
    the tiny model's shape: tiny.yaml)."""

    source: str = "smollm2"
    path: str | None = None
    tokenizer: str | None = None
    gguf_file: str | None = None
    cache_dir: str | None = None
    dtype: str = "auto"
    device: str = "auto"
    adapter: str | None = None
    hidden_size: int = 64
    intermediate_size: int = 128
    num_layers: int = 2
    num_heads: int = 4
    num_kv_heads: int = 2
    max_positions: int = 4096
    init_std: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.source not in ("hf", "smollm2", "tiny"):
            raise ModelError(f"model.source={self.source}: expected hf, smollm2 or tiny")

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> ModelConfig:
        return config_from_mapping(cls, cfg, "model", ModelError)


@dataclass(frozen=True)
class GenerationConfig:
    """How answers are generated (lmpolicy/generation.py: generate), the ``generation`` group.
    Greedy by default (evaluation); GRPO and pass@k use do_sample=true. Its sampling defaults
    are also those of ``grpo`` and of a rollout worker (:class:`rollout_workers.worker.WorkerSpec`)."""

    do_sample: bool = setting(False, "false: greedy; true: sample with temperature / top_p / top_k")
    temperature: float = setting(1.0, "sampling temperature (> 0), used when do_sample=true")
    top_p: float = setting(1.0, "nucleus sampling mass in (0, 1]; 1: off")
    top_k: int = setting(0, "keep the k most likely tokens; 0: off")
    repetition_penalty: float = setting(1.0, "1: off")
    seed: int = setting(0, "sampling seed (with the batch index): same call, same samples")
    max_new_tokens: int | str = setting("auto",
                                        "auto: header + rows x tokens_per_row + margin_tokens; or "
                                        "an integer")
    tokens_per_row: int | None = setting(None,
                                         "null: measured on the tokenizer with a row like "
                                         "-12.345,-12.345,-3.142")
    margin_tokens: int = setting(16, "slack on top of the auto budget (end of turn, a stray digit)")
    batch_size: int = setting(8,
                              "sequences per generate call (prompts x samples); lower it if memory"
                              " is short")
    prefill: str | None = setting(None,
                                  "text put at the start of the answer (e.g. \"x,y,phi\\n\"); part of"
                                  " the returned text")
    exact_rows: bool = setting(False,
                               "true: structured decoding of the row count (header + exactly K x "
                               "openings rows, then end of turn); off: Parse measures the model")

    def __post_init__(self) -> None:
        if isinstance(self.max_new_tokens, str) and self.max_new_tokens != "auto":
            raise ModelError(f"generation.max_new_tokens={self.max_new_tokens!r}: auto or an integer")
        if self.batch_size < 1:
            raise ModelError(f"generation.batch_size={self.batch_size}: must be >= 1")

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> GenerationConfig:
        return config_from_mapping(cls, cfg, "generation", ModelError)


# ------------------------------------------------------------------------------------
# config helpers


def _get(cfg: Mapping[str, Any] | None, key: str, default: Any = None) -> Any:
    if cfg is None:
        return default
    value = cfg.get(key, default) if hasattr(cfg, "get") else getattr(cfg, key, default)
    return default if value is None else value


def resolve_device(name: str | None) -> torch.device:
    """``auto`` -> cuda when available, else cpu; otherwise the named device."""
    name = str(name or "auto")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise ModelError(f"model.device={name}: not a torch device (auto, cpu, cuda, cuda:1)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ModelError(f"model.device={name}: CUDA is not available on this machine")
    return device


def resolve_dtype(name: str | None, device: torch.device) -> torch.dtype:
    """``model.dtype``: ``auto`` -> bf16 where it is fast on ``device`` (a GPU with bf16, a
    CPU with AMX / AVX512_BF16), else fp32 (fp16 on an older GPU): :mod:`lmpolicy.precision`."""
    from lmpolicy.precision import PrecisionError, storage_dtype

    try:
        return storage_dtype(name, device, "model.dtype")
    except PrecisionError as exc:
        raise ModelError(str(exc)) from None


