"""One bf16 decision (lmpolicy/precision.py), forced both ways, and what every command
then resolves to: model.dtype, sft.base_dtype / mixed_precision, grpo.mixed_precision, the
rollout workers' model, eval's model, and the resolved values in each run's config.json."""

from __future__ import annotations

import json

import pytest
import torch
from omegaconf import OmegaConf
from support import (
    GRPO_TEMPLATE,
    SFT_DEMO,
    SFT_TEMPLATE,
    FixedSource,
    grpo_cfg,
    grpo_scene,
    sft_cfg,
    sft_scene,
    tiny_model_cfg,
)

from lmpolicy import precision
from lmpolicy.loading import load_model
from lmpolicy.model_config import resolve_dtype
from narrowpass.compose import compose
from trainer.sft_config import SFTError, resolve_mixed_precision

CPU = torch.device("cpu")


def _force(monkeypatch, flags):
    """Pretend /proc/cpuinfo lists ``flags`` (None: a machine without that file)."""
    monkeypatch.delenv(precision.ENV_OVERRIDE, raising=False)
    monkeypatch.setattr(precision, "_cpu_flags", lambda: flags)
    precision.cpu_bf16.cache_clear()


@pytest.fixture(autouse=True)
def _fresh_cache():
    precision.cpu_bf16.cache_clear()
    yield
    precision.cpu_bf16.cache_clear()


@pytest.fixture(params=[True, False], ids=["bf16-fast", "bf16-slow"])
def fast(request, monkeypatch):
    _force(monkeypatch, {"avx2", "amx_bf16"} if request.param else {"avx2", "fma"})
    return request.param


@pytest.mark.parametrize("flags, expected", [
    ({"avx2", "amx_bf16", "amx_tile"}, True),
    ({"avx2", "avx512f", "avx512_bf16"}, True),   # Zen 4, Cooper Lake
    ({"avx2", "avx512f", "avx512bw"}, False),      # AVX-512 without bf16 instructions
    ({"avx2", "fma"}, False),                      # the AVX2-only EPYC of the issue
    (set(), False),
])
def test_cpu_flags_decide(monkeypatch, flags, expected):
    _force(monkeypatch, flags)
    info = precision.cpu_bf16()
    assert info.fast is expected
    assert info.reason.startswith("cpu flag ") is expected


def test_without_cpuinfo_torch_capability_decides(monkeypatch):
    _force(monkeypatch, None)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX512_AMX")
    assert precision.cpu_bf16().fast
    precision.cpu_bf16.cache_clear()
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    assert not precision.cpu_bf16().fast


def test_environment_forces_the_answer_and_rejects_nonsense(monkeypatch):
    _force(monkeypatch, {"amx_bf16"})
    monkeypatch.setenv(precision.ENV_OVERRIDE, "0")
    precision.cpu_bf16.cache_clear()
    assert not precision.bf16_fast() and "NARROWPASS_CPU_BF16=0" in precision.cpu_bf16().reason
    monkeypatch.setenv(precision.ENV_OVERRIDE, "1")
    monkeypatch.setattr(precision, "_cpu_flags", lambda: {"avx2"})
    precision.cpu_bf16.cache_clear()
    assert precision.bf16_fast()
    monkeypatch.setenv(precision.ENV_OVERRIDE, "fast")
    precision.cpu_bf16.cache_clear()
    with pytest.raises(precision.PrecisionError, match="NARROWPASS_CPU_BF16='fast'"):
        precision.cpu_bf16()


def test_every_setting_resolves_from_the_one_answer(fast):
    want = torch.bfloat16 if fast else torch.float32
    assert resolve_dtype("auto", CPU) == want                      # model.dtype (eval, workers)
    assert resolve_dtype(None, CPU) == want
    assert resolve_mixed_precision("auto", CPU) == ("bf16" if fast else "no")   # sft
    assert precision.mixed_precision("auto", CPU, "grpo.mixed_precision") == ("bf16" if fast else "no")
    assert load_model({**_tiny(), "dtype": "auto"}).dtype == want  # what a rollout worker loads


def test_explicit_settings_win(fast):
    assert resolve_dtype("bfloat16", CPU) == torch.bfloat16
    assert resolve_dtype("float32", CPU) == torch.float32
    assert resolve_mixed_precision("bf16", CPU) == "bf16"
    assert resolve_mixed_precision("no", CPU) == "no"
    assert precision.mixed_precision(False, CPU, "grpo.mixed_precision") == "no"  # YAML's bare no
    with pytest.raises(SFTError, match="sft.mixed_precision=fp16"):
        resolve_mixed_precision("fp16", CPU)
    with pytest.raises(precision.PrecisionError, match="model.dtype=float16"):
        precision.storage_dtype("float16", CPU)


def test_presets_leave_precision_to_the_hardware():
    """`auto` is the default of every precision setting in every preset (the tiny test
    model excepted: it is a fixture whose tests compare exact numbers)."""
    for group, names in {"sft": ("default", "cpu", "gpu"), "model": ("smollm2", "hf")}.items():
        for name in names:
            cfg = compose("sft_cmd", [f"{group}={name}", "data=x", "model.path=x"])
            if group == "sft":
                assert cfg.sft.base_dtype == "auto" and cfg.sft.mixed_precision == "auto", name
            else:
                assert cfg.model.dtype == "auto", name
    for name in ("default", "cpu", "gpu"):
        cfg = compose("grpo_cmd", [f"grpo={name}", "data=x"])
        assert cfg.grpo.mixed_precision == "auto", name


def _tiny() -> dict:
    from geomjax.config import conf_dir

    return OmegaConf.to_container(OmegaConf.load(conf_dir() / "model" / "tiny.yaml"))


def test_sft_run_writes_and_prints_its_precision(fast, tmp_path, capsys):
    from trainer.sft import train

    root = tmp_path / "in"
    root.mkdir()
    made = _files(root)
    result = train(sft_cfg(made, tmp_path / "run", "model.dtype=auto", "sft.mixed_precision=auto",
                        "sft.max_steps=1"))
    written = json.loads((result.out / "config.json").read_text())["precision"]
    want = "bfloat16" if fast else "float32"
    assert written["bf16_fast"] is fast
    assert written["base_dtype"] == want and written["lora_dtype"] == "float32"
    assert written["mixed_precision"] == ("bf16" if fast else "no")
    assert written["notes_dtype"] == want
    assert "sft: precision on cpu: base_dtype=" + want in capsys.readouterr().err


def test_grpo_learner_and_eval_resolve_the_same(fast, tmp_path, capsys):
    from trainer.grpo import GRPOLearner

    made = _grpo_files(tmp_path)
    learner = GRPOLearner(grpo_cfg(made, tmp_path / "g", "grpo.mixed_precision=auto", "model.dtype=auto"),
                          source=FixedSource())
    want = "bfloat16" if fast else "float32"
    assert learner.precision["mixed_precision"] == ("bf16" if fast else "no")
    assert learner.precision["model_dtype"] == want
    assert "grpo: precision on cpu" in capsys.readouterr().err

    from narrowpass.cli import main

    scenes = tmp_path / "scenes.jsonl"
    scenes.write_text(json.dumps(sft_scene(0)) + "\n")
    assert main(["eval", "policy=llm", "model=tiny", "model.dtype=auto", f"scenes={scenes}",
                 f"out={tmp_path / 'ev'}", "generation.max_new_tokens=4", "eval.figures=0",
                 f"prompt.template={made['template']}", "prompt.system=null"]) == 0
    written = json.loads((tmp_path / "ev" / "llm" / "config.json").read_text())["precision"]
    assert written["model_dtype"] == want and written["bf16_fast"] is fast


def _files(root) -> dict:
    (root / "t.jinja").write_text(SFT_TEMPLATE)
    data = root / "train.jsonl"
    with data.open("w") as handle:
        for i in range(2):
            handle.write(json.dumps({"scene": sft_scene(i), "waypoints": SFT_DEMO}) + "\n")
    return {"root": root, "template": str(root / "t.jinja"), "data": str(data)}


def _grpo_files(root) -> dict:
    from lmpolicy.lora import add_lora
    from trainer.sft_config import SFTConfig

    (root / "t.jinja").write_text(GRPO_TEMPLATE)
    data = root / "train.jsonl"
    data.write_text("".join(json.dumps(grpo_scene(i)) + "\n" for i in range(2)))
    peft = add_lora(load_model(tiny_model_cfg()).model, SFTConfig(lora_r=4, lora_alpha=8))
    peft.save_pretrained(str(root / "sft"), safe_serialization=True)
    return {"root": root, "data": str(data), "adapter": str(root / "sft"), "template": str(root / "t.jinja")}
