"""The shipped planner (models/narrowpass-smollm2-135m): within the size limit, bf16, its card
records the prompt it was trained with, and ``narrowpass eval policy=llm model.adapter=models/...``
answers a scene on a fresh clone (the real SmolLM2: skipped under NARROWPASS_SKIP_SLOW=1)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from narrowpass.compose import compose

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "models" / "narrowpass-smollm2-135m"


def test_the_shipped_adapter_is_small_bf16_and_carries_its_card():
    from safetensors import safe_open

    files = {p.name: p for p in SHIPPED.iterdir()}
    assert {"adapter_model.safetensors", "adapter_config.json", "narrowpass.json", "README.md",
            "shipped.json"} <= set(files)
    assert sum(p.stat().st_size for p in files.values()) <= 10 * 1024 * 1024
    with safe_open(str(files["adapter_model.safetensors"]), "pt") as f:
        dtypes = {str(f.get_tensor(k).dtype) for k in f.keys()}
    assert dtypes == {"torch.bfloat16"}
    card = json.loads(files["narrowpass.json"].read_text())
    assert card["prompt"]["template"] and card["model"]["source"] == "smollm2"
    record = json.loads(files["shipped.json"].read_text())
    assert record["validation_scenes"] == {"n_val": 100, "seed_val": 4000}  # what a replacement must beat
    # a default pipeline run validates on the same scenes, so ship() compares it instead of overwriting
    recipe = compose("pipeline_cmd")
    assert record["validation_scenes"] == {"n_val": recipe.n_val, "seed_val": recipe.seed_val}


@pytest.mark.skipif(os.environ.get("NARROWPASS_SKIP_SLOW") == "1", reason="NARROWPASS_SKIP_SLOW=1: real SmolLM2")
def test_eval_runs_the_shipped_adapter_without_training(tmp_path):
    from narrowpass.commands.eval import cmd_eval

    scenes = ROOT / "conf" / "demo_data" / "demo_eval_id.jsonl"
    cmd_eval(["policy=llm", f"model.adapter={SHIPPED}", f"scenes={scenes}", "eval.limit=1", "engine=hf",
              f"out={tmp_path}", "eval.label=shipped", "eval.figures=0"])
    record = json.loads((tmp_path / "shipped" / "scenes.jsonl").read_text().splitlines()[0])
    assert record["attempts"][0]["parse_ok"]  # a well-formed answer (plain decoding: 0% held-out ID, README)
