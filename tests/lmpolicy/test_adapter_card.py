"""The adapter's card: what it was trained with is reused by eval / grpo unless the command
line says otherwise, and every recorded setting a run does not use is warned about."""

from __future__ import annotations

import json

from lmpolicy.adapter_card import (
    CARD_FILE,
    apply_card,
    overridden,
    precision_warning,
    read_card,
    scoring_dtype,
    write_card,
)

TRAINED = {"prompt": {"template": "compact", "system": None},
           "model": {"source": "smollm2", "dtype": "auto", "adapter": None, "device": "cuda"}}


def _adapter(tmp_path, precision=None):
    folder = tmp_path / "adapter"
    folder.mkdir(parents=True)
    write_card(folder, TRAINED, trained_by="sft", precision=precision or {"base_dtype": "float32"})
    return folder


def test_card_records_prompt_model_precision_but_not_the_run_paths(tmp_path):
    folder = _adapter(tmp_path)
    card = json.loads((folder / CARD_FILE).read_text())
    assert card["trained_by"] == "sft" and card["prompt"] == TRAINED["prompt"]
    assert card["model"] == {"source": "smollm2", "dtype": "auto"}  # no adapter, no device
    assert read_card(folder) == card and read_card(tmp_path) is None
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / CARD_FILE).write_text("{not json")
    assert read_card(tmp_path / "bad") is None  # an unreadable card is no card, never a crash


def test_recorded_groups_apply_unless_the_command_line_sets_them(tmp_path):
    folder = _adapter(tmp_path)
    run = {"prompt": {"template": "default", "system": "x"},
           "model": {"source": "hf", "path": "/m", "dtype": "float32", "adapter": str(folder), "device": "cpu"},
           "scenes": "s.jsonl"}
    out, warnings = apply_card(run, [f"model.adapter={folder}"], folder, "model.adapter")
    assert out["prompt"] == TRAINED["prompt"] and warnings == []
    # the base comes from the card; the run keeps its adapter, device and dtype
    assert out["model"] == {"source": "smollm2", "dtype": "float32", "adapter": str(folder), "device": "cpu"}
    assert out["scenes"] == "s.jsonl" and run["prompt"]["template"] == "default"  # input untouched
    out, warnings = apply_card(run, ["prompt=default", "model=hf"], folder, "model.adapter")
    assert out["prompt"] == run["prompt"] and out["model"] == run["model"]
    assert len(warnings) == 2
    assert "prompt.template='compact' (this run: 'default')" in warnings[0]
    assert warnings[1].startswith(f"model.adapter={folder} was trained with model settings")
    assert apply_card(run, [], None, "adapter") == (run, [])  # no adapter: nothing changes


def test_override_detection_and_precision_warning(tmp_path):
    assert overridden(["prompt=compact"], "prompt") and overridden(["+prompt.x=1"], "prompt")
    assert not overridden(["prompts=1", "model.adapter=x"], "prompt")
    card = read_card(_adapter(tmp_path, {"base_dtype": "bfloat16"}))
    assert "trained on a bfloat16 base; this run loads it in float32" in precision_warning(
        card, "float32", "A", "model.adapter")
    assert precision_warning(card, "bfloat16", "A", "model.adapter") is None
    assert precision_warning(None, "float32", "A", "model.adapter") is None


def test_scoring_dtype_follows_the_card_only_where_that_is_not_slow(tmp_path):
    fp32 = read_card(_adapter(tmp_path / "a", {"base_dtype": "float32"}))
    bf16 = read_card(_adapter(tmp_path / "b", {"base_dtype": "bfloat16"}))
    grpo = read_card(_adapter(tmp_path / "c", {"model_dtype": "bfloat16"}))
    assert scoring_dtype(fp32, bf16_fast=True) == scoring_dtype(fp32, bf16_fast=False) == "float32"
    assert scoring_dtype(bf16, bf16_fast=True) == "bfloat16" == scoring_dtype(grpo, bf16_fast=True)
    assert scoring_dtype(bf16, bf16_fast=False) is None  # bf16 crawls here: the machine decides
    assert scoring_dtype(None, bf16_fast=True) is None
