"""``narrowpass sft data=train.jsonl out=runs/sft``: LoRA SFT, plain or failure-driven.

``sft=cpu`` is the reduced-scale preset for a small CPU, ``sft=gpu`` the paper's scale on
one GPU; ``sft.failure_notes=true`` turns on failure-driven SFT; ``resume=true``
continues a killed run from its newest checkpoint. Several GPUs, data parallel:
``accelerate launch --num_processes N -m narrowpass sft data=... out=...``.
"""

from __future__ import annotations

from collections.abc import Sequence

from geomjax.errors import UsageError, UserError
from narrowpass.compose import compose_command


def cmd_sft(overrides: Sequence[str]) -> None:
    """Train LoRA adapters: data=FILE.jsonl out=DIR [sft=cpu|gpu, sft.*, model.*, ...]."""
    from trainer.sft import train

    cfg = compose_command("sft_cmd", overrides)
    try:
        result = train(cfg)
    except UserError:
        raise
    except ValueError as err:
        raise UsageError(str(err)) from None
    if result.finished:
        print(f"sft: {result.step} steps -> adapter {result.adapter} "
              f"(narrowpass eval policy=llm model.adapter={result.adapter} ...)")
    else:
        print(f"sft: stopped after step {result.step}; resume=true continues from "
              f"{result.out / 'checkpoints'}")
