"""One typed reader for every config group: YAML defaults equal the dataclass defaults,
and a string never becomes a bool or a number."""

from __future__ import annotations

from dataclasses import asdict

import pytest

from geomjax.config import config_from_mapping, load_yaml
from geomjax.errors import UsageError
from geomjax.verifier import RewardConfig, VerifierConfig
from narrowpass.eval.harness import EvalSettings
from narrowpass.gui.record import RecordConfig


@pytest.mark.parametrize("cls, path", [(VerifierConfig, ("verifier", "default.yaml")),
                                       (RewardConfig, ("reward", "default.yaml")),
                                       (EvalSettings, ("eval", "default.yaml")),
                                       (RecordConfig, ("record", "default.yaml"))])
def test_yaml_defaults_are_the_dataclass_defaults(cls, path):
    yaml = load_yaml(*path)
    assert set(yaml) == set(asdict(cls()))
    assert cls.from_cfg(yaml) == cls()


@pytest.mark.parametrize("cls, group, key, value", [
    (RecordConfig, "record", "exact_count", "false"),
    (RecordConfig, "record", "every", "2"),
    (VerifierConfig, "verifier", "cost_substeps", "no"),
    (VerifierConfig, "verifier", "substeps", 2.5),
    (RewardConfig, "reward", "alpha", True),
    (EvalSettings, "eval", "save_states", 1),
    (EvalSettings, "eval", "label", 3),
])
def test_ill_typed_values_are_rejected_naming_the_field(cls, group, key, value):
    with pytest.raises((ValueError, UsageError), match=rf"{group}\.{key}: bad value"):
        cls.from_cfg({key: value})


def test_optional_and_unknown_fields():
    assert EvalSettings.from_cfg({"limit": None, "label": "sft"}).label == "sft"
    assert EvalSettings.from_cfg({"limit": 3}).limit == 3
    with pytest.raises(UsageError, match="eval.bogus: unknown setting"):
        EvalSettings.from_cfg({"bogus": 1})
    with pytest.raises(ValueError, match="verifier.dtype must be float32 or float64"):
        config_from_mapping(VerifierConfig, {"dtype": "float16"}, "verifier")


def test_model_generation_and_prompt_groups_are_typed():
    from lmpolicy.model_config import GenerationConfig, ModelConfig, ModelError
    from lmpolicy.prompts import PromptConfig, PromptError

    for name in ("smollm2", "tiny", "hf"):
        yaml = load_yaml("model", f"{name}.yaml")
        assert set(yaml) <= set(asdict(ModelConfig()))
    assert ModelConfig.from_cfg(load_yaml("model", "smollm2.yaml")) == ModelConfig()
    assert GenerationConfig.from_cfg(load_yaml("generation", "default.yaml")) == GenerationConfig()
    assert GenerationConfig.from_cfg({"max_new_tokens": 64}).max_new_tokens == 64
    with pytest.raises(ModelError, match="generation.do_sample: bad value"):
        GenerationConfig.from_cfg({"do_sample": "false"})
    with pytest.raises(ModelError, match="generation.max_new_tokens"):
        GenerationConfig.from_cfg({"max_new_tokens": "lots"})
    with pytest.raises(PromptError, match="prompt.strip_zeros: bad value"):
        PromptConfig.from_cfg({"strip_zeros": "no"})


def test_densify_presets_equal_their_dataclass_constructors():
    from geomjax.densify import DensifyConfig
    from geomjax.scoring import ScoringConfig
    from narrowpass.compose import compose

    def preset(name):
        return DensifyConfig.from_cfg(compose("densify_cmd", [f"densify={name}"], allow_missing=True).densify)

    assert preset("search") == DensifyConfig()
    assert preset("local") == DensifyConfig.local() == ScoringConfig().densify
