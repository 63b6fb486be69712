"""Config composition: the Hydra config tree, found as package data, composed with overrides.

The tree ships inside the installed package (``narrowpass_conf``, the repository's
``conf/`` folder), so ``pip install .`` into a fresh venv, a run from any working
directory and a Ray worker on another node all compose the same configs.
``NARROWPASS_CONF=/path/to/conf`` points at another tree (a user's own copy).

Every command composes ``<command>_cmd.yaml``; errors are one-line
:class:`~geomjax.errors.UsageError` naming the setting, never a Hydra traceback.

Each config group with a dataclass has its defaults in that dataclass alone
(:data:`CONFIG_NODES`): :func:`register_configs` stores them in Hydra's ConfigStore under
the same group and option name a ``default.yaml`` had (``- sft: default``, ``sft=default``,
``defaults: [default, _self_]`` of a preset keep working), as plain dicts, so types are
checked and errors worded by :func:`geomjax.config.config_from_mapping` alone. The YAML
tree keeps the presets that differ from them and the groups without a dataclass. A
group's dataclass is imported only when a composition reaches that group, so composing
``scenes`` never imports torch.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Sequence

from geomjax.config import conf_dir, conf_path, defaults_node
from geomjax.errors import UsageError

# group -> option -> the dataclass ("module:Class") whose defaults are that option's node.
CONFIG_NODES: dict[str, dict[str, str]] = {
    "verifier": {"default": "geomjax.verifier:VerifierConfig"},
    "reward": {"default": "geomjax.verifier:RewardConfig"},
    "densify": {"search": "geomjax.densify_config:DensifyConfig"},
    "expert": {"default": "geomjax.expert:ExpertConfig"},
    "baselines": {"prm_subgoal": "geomjax.baselines.prm:PRMConfig",
                  "rrtconnect": "geomjax.baselines.rrt:RRTConfig"},
    "prompt": {"default": "lmpolicy.prompts:PromptConfig"},
    "generation": {"default": "lmpolicy.model_config:GenerationConfig"},
    "decoding": {"guided": "lmpolicy.guided:GuidedConfig"},
    "engine": {"auto": "lmpolicy.engines:EngineConfig"},
    "ray": {"default": "rollout_workers.ray_session:RayConfig"},
    "rollout": {"default": "trainer.grpo_config:RolloutConfig"},
    "sft": {"default": "trainer.sft_config:SFTConfig"},
    "grpo": {"default": "trainer.grpo_config:GRPOConfig"},
    "eval": {"default": "narrowpass.settings:EvalSettings"},
    "record": {"default": "narrowpass.settings:RecordConfig"},
}
_registered: set[tuple[str, str]] = set()


def config_class(group: str, option: str):
    """The dataclass whose defaults are ``group=option`` (None for a YAML option)."""
    path = CONFIG_NODES.get(group, {}).get(option)
    if path is None:
        return None
    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def group_options(group: str) -> list[str]:
    """Every option of a group: the ConfigStore's and the YAML files', sorted."""
    yaml = {p.stem for p in conf_path(group).glob("*.yaml")} if conf_path(group).is_dir() else set()
    return sorted(yaml | set(CONFIG_NODES.get(group, {})))


def _defaults_entries(path) -> Iterator[tuple[str | None, str]]:
    """(group or None for the file's own group, option) of each defaults-list entry of a YAML file."""
    from omegaconf import OmegaConf

    for entry in OmegaConf.load(path).get("defaults", None) or []:
        if isinstance(entry, str):
            if entry != "_self_":
                yield None, entry.split("@")[0]
            continue
        for key, option in entry.items():
            key = str(key).removeprefix("override ").strip()
            yield key.lstrip("/").split("@")[0], str(option)


def groups_reached(config_name: str) -> set[str]:
    """The groups a composition of ``<config_name>.yaml`` can reach: its defaults list and,
    for each of those groups, the defaults lists of every YAML option (a policy names a
    baseline, a preset its group's default)."""
    seen: set[str] = set()
    todo = [group for group, _ in _defaults_entries(conf_path(f"{config_name}.yaml")) if group]
    while todo:
        group = todo.pop()
        if group in seen or group.startswith("hydra"):
            continue
        seen.add(group)
        folder = conf_path(group)
        for path in sorted(folder.glob("*.yaml")) if folder.is_dir() else []:
            todo += [other for other, _ in _defaults_entries(path) if other]
    return seen


def register_configs(groups: Sequence[str] | None = None) -> None:
    """Store each dataclass's defaults (:data:`CONFIG_NODES`) in Hydra's ConfigStore, for
    ``groups`` (default: all); idempotent."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for group in CONFIG_NODES if groups is None else groups:
        for option in CONFIG_NODES.get(group, {}):
            if (group, option) not in _registered:
                store.store(group=group, name=option, node=defaults_node(config_class(group, option)))
                _registered.add((group, option))


def config_node(group: str, option: str = "default") -> dict:
    """``group=option`` as a plain dict: a dataclass's defaults as the ConfigStore holds them,
    or a YAML option as its file holds it (benchmarks and tests read presets so)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    if option in CONFIG_NODES.get(group, {}):
        register_configs([group])
        return OmegaConf.to_container(ConfigStore.instance().load(f"{group}/{option}.yaml").node)
    return OmegaConf.to_container(OmegaConf.load(conf_path(group, f"{option}.yaml")))


def compose(config_name: str, overrides: Sequence[str] = (), *, resolve: bool = True,
            allow_missing: bool = False):
    """``<config_name>.yaml`` composed with Hydra overrides (no working-dir change).

    Missing required settings (``???``) are reported together, by their override names,
    unless ``allow_missing`` (``--cfg job`` shows them as ``???``).
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    register_configs(sorted(groups_reached(config_name)))
    try:
        if GlobalHydra.instance().is_initialized():  # inside a run of a sweep: Hydra's own tree
            cfg = hydra_compose(config_name=config_name, overrides=list(overrides))
        else:
            with initialize_config_dir(config_dir=str(conf_dir()), version_base=None):
                cfg = hydra_compose(config_name=config_name, overrides=list(overrides))
        if resolve and not allow_missing:
            OmegaConf.resolve(cfg)
        missing = sorted(OmegaConf.missing_keys(cfg))
    except (HydraException, OmegaConfBaseException) as err:
        raise UsageError("config: " + " ".join(str(err).split())) from None
    if missing and not allow_missing:
        raise UsageError(f"missing required setting(s): {', '.join(f'{k}=...' for k in missing)}")
    return cfg


def scene_ranges(split: str, overrides: Sequence[str] = ()):
    """The generator ranges ``conf/scene_ranges/<split>.yaml`` as a config node.

    The group is not called ``scenes`` (as the paper's design has it) because ``scenes=FILE.jsonl``
    is every other command's scene-file setting, and Hydra would read it as a group choice.
    """
    if not conf_path("scene_ranges", f"{split}.yaml").exists():
        known = sorted(p.stem for p in conf_path("scene_ranges").glob("*.yaml"))
        raise UsageError(f"split={split}: no conf/scene_ranges/{split}.yaml (known: {', '.join(known)})")
    return compose("scenes_cmd", [f"scene_ranges={split}", *overrides]).scene_ranges


def compose_command(config_name: str, overrides: Sequence[str] = ()):
    """:func:`compose`, then the process-wide runtime settings it asks for (x64, JAX cache)."""
    from geomjax.runtime import configure

    cfg = compose(config_name, overrides)
    try:
        configure(cfg)
    except ValueError as err:
        raise UsageError(str(err)) from None
    return cfg
