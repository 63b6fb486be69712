"""One typed reader for every config group: each group's defaults live once, in its
dataclass (ConfigStore node == dataclass defaults, a help text on every field, presets
compose over them), and a string never becomes a bool or a number."""

from __future__ import annotations

from dataclasses import asdict, fields

import pytest
from support import config_node

from geomjax.config import conf_path, config_from_mapping, defaults_node, load_yaml
from geomjax.errors import UsageError
from geomjax.verifier import RewardConfig, VerifierConfig
from narrowpass.compose import CONFIG_NODES, compose, config_class, group_options
from narrowpass.eval.harness import EvalSettings
from narrowpass.gui.record import RecordConfig

REGISTERED = sorted((g, o) for g, options in CONFIG_NODES.items() for o in options)


@pytest.mark.parametrize("group, option", REGISTERED)
def test_every_field_of_every_registered_dataclass_has_help(group, option):
    cls = config_class(group, option)
    missing = [f.name for f in fields(cls) if not str(f.metadata.get("help", "")).strip()]
    assert not missing, f"{cls.__name__}: no help text for {missing}"
    assert (cls.__doc__ or "").strip()


@pytest.mark.parametrize("group, option", REGISTERED)
def test_the_configstore_node_is_the_dataclass_defaults(group, option):
    cls = config_class(group, option)
    node = config_node(group, option)
    assert node == defaults_node(cls) and list(node) == [f.name for f in fields(cls)]
    assert set(node) == set(asdict(cls()))
    assert config_from_mapping(cls, node, group) == cls()
    assert not conf_path(group, f"{option}.yaml").exists()  # one source: no YAML copy
    assert option in group_options(group)


@pytest.mark.parametrize("group", sorted(set(CONFIG_NODES) - {"baselines"}))
def test_every_preset_composes_over_the_defaults(group):
    command = next(c for c in ("eval_cmd", "sft_cmd", "grpo_cmd", "record_cmd")
                   if group in [g for g, _ in _defaults(c)])
    (base,) = CONFIG_NODES[group]
    cls = config_class(group, base)
    extra = ["data=x"] if command in ("sft_cmd", "grpo_cmd") else []
    for option in group_options(group):
        cfg = compose(command, [*extra, f"{group}={option}"], allow_missing=True)
        assert config_from_mapping(cls, cfg[group], group) is not None
        assert set(cfg[group]) == set(defaults_node(cls)), option  # a preset inherits every field
        if option == base:
            assert cfg[group] == defaults_node(cls)


@pytest.mark.parametrize("option", sorted(CONFIG_NODES["baselines"]))
def test_a_policy_reaches_its_baselines_node(option):
    planner = compose("eval_cmd", [f"policy={option}"], allow_missing=True).policy.planner
    assert dict(planner) == defaults_node(config_class("baselines", option))


def _defaults(command):
    from narrowpass.compose import _defaults_entries

    return list(_defaults_entries(conf_path(f"{command}.yaml")))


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
    big = 2**53 + 1  # a float cannot hold it: an integer setting keeps it exactly
    assert EvalSettings.from_cfg({"limit": big}).limit == big
    assert EvalSettings.from_cfg({"limit": 3.0}).limit == 3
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
    assert GenerationConfig.from_cfg(config_node("generation")) == GenerationConfig()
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
