"""Config composition: the Hydra config tree, found as package data, composed with overrides.

The tree ships inside the installed package (``narrowpass_conf``, the repository's
``conf/`` folder), so ``pip install .`` into a fresh venv, a run from any working
directory and a Ray worker on another node all compose the same configs.
``NARROWPASS_CONF=/path/to/conf`` points at another tree (a user's own copy).

Every command composes ``<command>_cmd.yaml``; errors are one-line
:class:`~geomjax.errors.UsageError` naming the setting, never a Hydra traceback.
"""

from __future__ import annotations

from collections.abc import Sequence

from geomjax.config import conf_dir, conf_path
from geomjax.errors import UsageError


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
