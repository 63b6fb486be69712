"""``narrowpass scenes split=id n=500 seed=0 out=FILE.jsonl``: generate a scene set."""

from __future__ import annotations

from collections.abc import Sequence

from geomjax.config import conf_path
from geomjax.errors import UsageError
from narrowpass.compose import compose_command


def cmd_scenes(overrides: Sequence[str]) -> None:
    """Generate a scene set: split=<range file> n=... seed=... out=FILE.jsonl.

    ``split=NAME`` picks ``conf/scene_ranges/NAME.yaml`` unless ``scene_ranges=`` is given.
    """
    from tqdm import tqdm

    from geomjax.generator import generate_scenes, load_ranges
    from geomjax.scene import save_scenes

    overrides = list(overrides)
    split = next((o.split("=", 1)[1] for o in overrides if o.startswith("split=")), None)
    if split is not None and not any(o.startswith("scene_ranges=") for o in overrides):
        if not conf_path("scene_ranges", f"{split}.yaml").exists():
            known = sorted(p.stem for p in conf_path("scene_ranges").glob("*.yaml"))
            raise UsageError(f"split={split}: no conf/scene_ranges/{split}.yaml "
                             f"(known: {', '.join(known)})")
        overrides.append(f"scene_ranges={split}")
    cfg = compose_command("scenes_cmd", overrides)
    ranges = load_ranges(cfg.scene_ranges)
    n = int(cfg.n)
    if n < 0:
        raise UsageError(f"n={n}: must be >= 0")
    certify = None
    if bool(cfg.get("certify", True)):
        from geomjax.certify import Certifier
        from geomjax.verifier import kernel_config

        try:
            certify = Certifier.from_cfg(
                {**cfg.densify, "dtype": str(cfg.verifier.dtype)},
                {**cfg.expert, "dtype": str(cfg.verifier.dtype)},
                kernel_config(cfg.verifier, cfg.reward),
                densify_name=_densify_name(cfg.densify))
        except ValueError as err:
            raise UsageError(str(err)) from None
    scenes = tqdm(generate_scenes(ranges, cfg.objects, n, int(cfg.seed), certify), total=n,
                  desc=f"scenes {ranges.split}", unit="scene", disable=n < 50)
    count = save_scenes(scenes, cfg.out)
    print(f"wrote {count} {ranges.split} scenes to {cfg.out}")
    if certify is not None and certify.seconds:
        import numpy as np

        tried = len(certify.seconds)
        print(f"certified: {count} kept of {tried} layouts the expert tried "
              f"(rejection rate {1 - count / tried:.1%}); expert median "
              f"{np.median(certify.kept_seconds):.2f} s per kept scene")
        for reason, count in sorted(certify.rejected.items()):
            print(f"  rejected {count / tried:.1%} ({count}): {reason}")


def _densify_name(densify) -> str:
    """Which ``densify`` option the composed densify group equals ("custom" if none)."""
    from omegaconf import OmegaConf

    from narrowpass.compose import compose, group_options

    mine = OmegaConf.to_container(densify, resolve=True)
    for option in group_options("densify"):
        preset = compose("densify_cmd", [f"densify={option}"], allow_missing=True).densify
        if OmegaConf.to_container(preset, resolve=True) == mine:
            return option
    return "custom"
