"""What an adapter was trained with, kept beside its weights, so that it is never scored
with the wrong prompt.

``narrowpass sft`` and ``narrowpass grpo`` write ``<adapter>/narrowpass.json``: the prompt
settings, the base model (source, folder or GGUF file, the tiny model's shape) and the
precision the run resolved. ``narrowpass eval model.adapter=DIR`` and ``narrowpass grpo
adapter=DIR`` take the recorded ``prompt`` and ``model`` groups unless the command line
sets them (``prompt=...``, ``prompt.template=...``, ``model=...``, ``model.dtype=...``), and
print a warning for every recorded setting the run does not use. The precision follows the
card only where that costs little (:func:`scoring_dtype`): an adapter trained on an fp32 base
is scored in fp32 on every machine (fp32 is never the slow path; on an AVX512-BF16 EPYC the
shipped adapter scored 12 of 100 validation scenes in fp32 and 11 in bf16), one trained on a
bf16 base in bf16 where bf16 is fast. Elsewhere the machine decides (bf16 on a CPU without
bf16 instructions is tens of times slower) and a different dtype is a warning, not an error.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

CARD_FILE = "narrowpass.json"
CARD_VERSION = 1
# Model settings that say which base the adapter sits on; device and adapter are the run's.
MODEL_KEYS_NOT_RECORDED = ("adapter", "device")
# Model settings a run sets without choosing another base: setting them keeps the card's base.
MODEL_KEYS_OF_THE_RUN = (*MODEL_KEYS_NOT_RECORDED, "dtype")


def write_card(folder: str | Path, cfg: Mapping[str, Any], *, trained_by: str,
               precision: Mapping[str, Any]) -> Path:
    """Record the run's ``prompt`` and ``model`` groups and its resolved precision."""
    model = {k: v for k, v in dict(cfg.get("model") or {}).items() if k not in MODEL_KEYS_NOT_RECORDED}
    record = {"version": CARD_VERSION, "trained_by": trained_by, "prompt": dict(cfg.get("prompt") or {}),
              "model": model, "precision": dict(precision)}
    path = Path(folder) / CARD_FILE
    path.write_text(json.dumps(record, indent=1, sort_keys=True, default=str) + "\n")
    return path


def read_card(folder: str | Path) -> dict | None:
    """The adapter's record, or None for an adapter without one (made elsewhere, or older)."""
    path = Path(str(folder)).expanduser() / CARD_FILE
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except ValueError:
        return None
    return record if isinstance(record, dict) else None


def overridden(overrides: Sequence[str], group: str, ignore: Sequence[str] = ()) -> bool:
    """Whether the command line sets ``group`` or one of its keys (``group=...``, ``group.k=...``),
    the keys in ``ignore`` aside."""
    for item in overrides:
        key = item.split("=", 1)[0].lstrip("+~")
        if key == group or (key.startswith(group + ".") and key[len(group) + 1:] not in ignore):
            return True
    return False


def _differences(recorded: Mapping[str, Any], used: Mapping[str, Any]) -> list[str]:
    return [f"{key}={recorded[key]!r} (this run: {used.get(key)!r})" for key in sorted(recorded)
            if used.get(key) != recorded[key]]


def apply_card(cfg: Mapping[str, Any], overrides: Sequence[str], adapter: str | Path | None,
               setting: str, record: Mapping[str, Any] | None = None) -> tuple[dict, list[str]]:
    """``cfg`` (plain) with the adapter's recorded prompt and model where the command line
    does not set them, and one warning per recorded setting the run does not use.

    ``setting`` names the adapter setting in the warnings (``model.adapter``, ``adapter``);
    ``record``: the card when the caller has read it already (else it is read here).
    """
    out = {**cfg}
    if record is None and adapter:
        record = read_card(adapter)
    if record is None:
        return out, []
    warnings: list[str] = []
    for group in ("prompt", "model"):
        recorded = record.get(group)
        if not isinstance(recorded, dict):
            continue
        current = dict(out.get(group) or {})
        if overridden(overrides, group, MODEL_KEYS_OF_THE_RUN if group == "model" else ()):
            diff = _differences({k: v for k, v in recorded.items()
                                 if group != "model" or k not in MODEL_KEYS_OF_THE_RUN}, current)
            if diff:
                warnings.append(f"{setting}={adapter} was trained with {group} settings this run "
                                f"overrides: {'; '.join(f'{group}.{d}' for d in diff)}")
        else:
            # the run keeps its adapter, device and dtype (the machine decides: module docstring)
            kept = {k: current[k] for k in MODEL_KEYS_OF_THE_RUN if group == "model" and k in current}
            out[group] = {**recorded, **kept}
    return out, warnings


def trained_dtype(record: Mapping[str, Any] | None) -> str | None:
    """The dtype of the frozen base the adapter was trained on (SFT: ``base_dtype``, GRPO:
    ``model_dtype`` of the run's precision report), or None when unknown."""
    precision = (record or {}).get("precision") or {}
    return precision.get("base_dtype") or precision.get("model_dtype")


def scoring_dtype(record: Mapping[str, Any] | None, bf16_fast: bool) -> str | None:
    """The dtype ``model.dtype=auto`` takes for this adapter: the one it was trained on where
    that is not slow here (fp32 always; bf16 where ``bf16_fast``), else None (the machine's
    own choice, with :func:`precision_warning`). Scoring in the training dtype keeps a card's
    numbers reproducible; fp32 costs ~1.2x in vLLM on a bf16 CPU, bf16 on AVX2 ~60x."""
    trained = trained_dtype(record)
    if trained == "float32" or (trained == "bfloat16" and bf16_fast):
        return trained
    return None


def precision_warning(record: Mapping[str, Any] | None, used_dtype: str, adapter: str | Path,
                      setting: str) -> str | None:
    """A warning when the base is loaded in another dtype than it was trained in (the answers
    can differ); None when they agree or the record says nothing."""
    trained = trained_dtype(record)
    if trained is None or trained == used_dtype:
        return None
    return (f"{setting}={adapter} was trained on a {trained} base; this run loads it in {used_dtype} "
            "(chosen for this machine; set model.dtype to match)")


__all__ = ["CARD_FILE", "apply_card", "overridden", "precision_warning", "read_card", "scoring_dtype",
           "trained_dtype", "write_card"]
