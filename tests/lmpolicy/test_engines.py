"""The engine layer without vLLM: settings, the engine choice, bad input, the exact-rows
regular expression against the parser, and the merged weights against peft's own merge.

(tests/lmpolicy/test_vllm_engine.py runs the vLLM engine itself.)
"""

from __future__ import annotations

import re

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf
from support import config_node

import lmpolicy.engines as engines
from geomjax.config import conf_dir
from lmpolicy.engines import (
    EngineConfig,
    EngineError,
    VLLMEngine,
    exact_rows_regex,
    merged_state,
    resolve_engine,
)
from lmpolicy.loading import load_model
from lmpolicy.parsing import parse_waypoints
from narrowpass.compose import compose

TINY = OmegaConf.to_container(OmegaConf.load(conf_dir() / "model" / "tiny.yaml"))


def test_yaml_presets_equal_the_dataclass():
    assert EngineConfig.from_cfg(config_node("engine", "auto")) == EngineConfig()
    for name in ("hf", "vllm"):
        cfg = OmegaConf.to_container(compose("eval_cmd", [f"engine={name}"]), resolve=True)["engine"]
        assert EngineConfig.from_cfg(cfg) == EngineConfig(name=name)
    assert compose("eval_cmd", [])["engine"]["name"] == "auto"
    for command in ("sft_cmd", "grpo_cmd"):
        assert compose(command, ["data=x"])["engine"]["name"] == "auto"


@pytest.mark.parametrize(("key", "value", "match"), [
    ("name", "tgi", "engine.name='tgi': one of auto, hf, vllm"),
    ("weight_sync", "disk", "engine.weight_sync='disk'"),
    ("max_num_batched_tokens", 512, "engine.max_num_batched_tokens=512: must be >= engine.max_model_len=2048"),
    ("max_lora_rank", 0, "engine.max_lora_rank=0"),
    ("kv_cache_gb", 0, "engine.kv_cache_gb=0"),
])
def test_bad_settings_name_the_field(key, value, match):
    with pytest.raises(EngineError, match=re.escape(match)):
        EngineConfig.from_cfg({key: value})


def test_engine_choice(monkeypatch):
    monkeypatch.setattr(engines, "vllm_installed", lambda: False)
    assert resolve_engine({"name": "auto"}, "cpu") == "hf"
    assert resolve_engine({"name": "auto"}, "cuda") == "hf"
    assert resolve_engine("hf", "cpu") == "hf"
    with pytest.raises(EngineError, match=r"engine=vllm: vLLM is not installed here; pip install -e '\.\[vllm\]'"):
        resolve_engine({"name": "vllm"}, "cpu")
    monkeypatch.setattr(engines, "vllm_installed", lambda: True)
    assert resolve_engine({"name": "auto"}, "cpu") == "hf"  # a CPU: the HF sampler unless asked
    assert resolve_engine({"name": "auto"}, "cuda") == "vllm"
    assert resolve_engine({"name": "vllm"}, "cpu") == "vllm"


def test_engine_vllm_without_vllm_is_a_one_line_error(monkeypatch, tmp_path, capsys):
    """`narrowpass eval policy=llm engine=vllm` on a machine without the extra: exit 2,
    one line naming the extra, nothing written."""
    from narrowpass.cli import main

    monkeypatch.setattr(engines, "vllm_installed", lambda: False)
    scenes = tmp_path / "s.jsonl"
    scenes.write_text("")
    out = tmp_path / "out"
    code = main(["eval", "policy=llm", "engine=vllm", "model=tiny", f"scenes={scenes}", f"out={out}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err[-1].startswith("narrowpass eval: error: engine=vllm") and "[vllm]" in err[-1] and "Traceback" not in "\n".join(err)


def _peft(rank: int, seed: int = 0):
    from lmpolicy.lora import add_lora
    from trainer.sft_config import SFTConfig

    model = add_lora(load_model(TINY).model, SFTConfig(lora_r=rank, lora_alpha=2 * rank, lora_dropout=0.0))
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "lora_B" in name:
                p.copy_(torch.randn(p.shape, generator=gen) * 0.1)
    return model


def test_an_adapter_above_max_lora_rank_is_refused_with_both_numbers():
    engine = VLLMEngine.__new__(VLLMEngine)  # the check comes before any vLLM call
    engine.cfg = EngineConfig(name="vllm", weight_sync="lora", max_lora_rank=8)
    with pytest.raises(EngineError, match=r"engine.max_lora_rank=8: the adapter's rank is 16; raise "
                                          r"engine.max_lora_rank to at least 16"):
        engine.set_lora(_peft(16), 1)


def test_merged_weights_equal_peft_merge_and_the_model_is_left_alone():
    model = _peft(4, seed=2)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    ours = dict(merged_state(model))
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())  # untouched
    reference = _peft(4, seed=2).merge_and_unload()
    expected = {k: v for k, v in reference.named_parameters()}
    assert ours.keys() == expected.keys()
    for name, value in expected.items():
        torch.testing.assert_close(ours[name], value, rtol=0, atol=1e-6)
    assert any(not torch.equal(ours[n], p) for n, p in load_model(TINY).model.named_parameters())
    base = dict(merged_state(model, merge=False))
    for name, value in load_model(TINY).model.named_parameters():
        assert torch.equal(base[name], value)


_NUMBER = st.floats(min_value=-9999, max_value=9999, allow_nan=False).map(lambda v: f"{v:.3f}")
_ROWS = st.lists(st.tuples(_NUMBER, _NUMBER, _NUMBER), min_size=1, max_size=12)


@settings(max_examples=60, deadline=None)
@given(rows=_ROWS, extra=st.integers(min_value=-1, max_value=1))
def test_exact_rows_regex_admits_only_answers_the_parser_takes(rows, extra):
    text = "x,y,phi\n" + "".join(",".join(r) + "\n" for r in rows)
    assert re.fullmatch(exact_rows_regex(len(rows)), text)
    assert parse_waypoints(text, len(rows)).ok
    if len(rows) + extra >= 1 and extra:
        assert not re.fullmatch(exact_rows_regex(len(rows) + extra), text)
    # after a prefill of the header the rest is matched
    assert re.fullmatch(exact_rows_regex(len(rows), "x,y,phi\n"), text[len("x,y,phi\n"):])
    # after the header and m whole rows (guided decoding's prefix), exactly the other rows
    lines = text.splitlines(keepends=True)
    for m in range(1, len(rows)):
        prefix = "".join(lines[: m + 1])
        assert re.fullmatch(exact_rows_regex(len(rows), prefix), text[len(prefix):])
        if len(rows) - m > 1:
            assert not re.fullmatch(exact_rows_regex(len(rows), prefix), "".join(lines[m + 2:]))


@settings(max_examples=60, deadline=None)
@given(text=st.text(alphabet="0123456789.,-xyphi\n e", max_size=60), rows=st.integers(1, 4))
def test_whatever_the_regex_admits_parses(text, rows):
    if re.fullmatch(exact_rows_regex(rows), text):
        assert parse_waypoints(text, rows).ok


def test_a_prefill_that_is_not_the_header_start_is_refused():
    with pytest.raises(EngineError, match="prefill"):
        exact_rows_regex(3, "Sure:\n")
    with pytest.raises(EngineError, match="already holds 2 of 2"):
        exact_rows_regex(2, "x,y,phi\n1,2,3\n4,5,6\n")
