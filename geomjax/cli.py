"""The ``narrowpass`` console script: ``narrowpass <command> [key=value ...]``.

Each command composes its Hydra config (conf/<command>_cmd.yaml) with the overrides on
the command line. User mistakes (a bad file, a bad field, a bad override) end in one
line on stderr naming the problem and exit status 2, never a stack trace.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

CONF_DIR = Path(os.environ.get("NARROWPASS_CONF", Path(__file__).resolve().parents[1] / "conf"))


class UsageError(Exception):
    """A mistake in how the command was called."""


def compose(config_name: str, overrides: Sequence[str]):
    """Compose conf/<config_name>.yaml with Hydra overrides (no working-dir change)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
            cfg = hydra_compose(config_name=config_name, overrides=list(overrides))
        OmegaConf.resolve(cfg)
        missing = sorted(OmegaConf.missing_keys(cfg))
    except (HydraException, OmegaConfBaseException) as err:
        raise UsageError(f"config: {err}") from None
    if missing:
        raise UsageError(f"missing required setting(s): {', '.join(f'{k}=...' for k in missing)}")
    return cfg


def cmd_scenes(overrides: Sequence[str]) -> None:
    """Generate a scene set: split=id|ood n=... seed=... out=FILE.jsonl."""
    from geomjax.generator import generate_scenes, load_ranges
    from geomjax.scene import save_scenes

    overrides = list(overrides)
    split = next((o.split("=", 1)[1] for o in overrides if o.startswith("split=")), None)
    if split is not None and not any(o.startswith("scenes=") for o in overrides):
        if not (CONF_DIR / "scenes" / f"{split}.yaml").exists():
            raise UsageError(f"split={split}: no conf/scenes/{split}.yaml (use id or ood)")
        overrides.append(f"scenes={split}")
    cfg = compose("scenes_cmd", overrides)
    ranges = load_ranges(cfg.scenes)
    n = int(cfg.n)
    if n < 0:
        raise UsageError(f"n={n}: must be >= 0")
    from tqdm import tqdm

    scenes = tqdm(generate_scenes(ranges, cfg.objects, n, int(cfg.seed)), total=n,
                  desc=f"scenes {ranges.split}", unit="scene", disable=n < 50)
    count = save_scenes(scenes, cfg.out)
    print(f"wrote {count} {ranges.split} scenes to {cfg.out}")


def cmd_verify(overrides: Sequence[str]) -> None:
    """Verify trajectories: input=cases.jsonl output=verdicts.jsonl [verifier.*, reward.*]."""
    from geomjax.verifier import Verifier, kernel_config, verify_file

    cfg = compose("verify_cmd", overrides)
    try:
        kcfg = kernel_config(cfg.verifier, cfg.reward)
        verifier = Verifier(kcfg, dtype=str(cfg.verifier.dtype))
    except ValueError as err:
        raise UsageError(str(err)) from None
    batch = int(cfg.verifier.batch_size)
    if batch < 1:
        raise UsageError(f"verifier.batch_size={batch}: must be >= 1")
    count = verify_file(cfg.input, cfg.output, verifier, batch_size=batch,
                        progress=sys.stderr.isatty())
    print(f"wrote {count} verdicts to {cfg.output}")


def cmd_plot(overrides: Sequence[str]) -> None:
    """Draw scenes: scenes=FILE.jsonl out=FIG.png [n=6 columns=3]."""
    from geomjax.plot import save_scene_grid
    from geomjax.scene import iter_scenes

    cfg = compose("plot_cmd", overrides)
    scenes = []
    for scene in iter_scenes(cfg.scenes):
        if len(scenes) >= int(cfg.n):
            break
        scenes.append(scene)
    if not scenes:
        raise UsageError(f"scenes={cfg.scenes}: the file holds no scenes")
    path = save_scene_grid(scenes, cfg.out, columns=int(cfg.columns))
    print(f"wrote {path}")


def cmd_demo(overrides: Sequence[str]) -> None:
    """Run the reduced-scale demo: scenes, straight-line verification, a figure."""
    from geomjax.demo import run_demo

    cfg = compose("demo_cmd", overrides)
    ranges = {split: compose("scenes_cmd", [f"scenes={split}"]).scenes for split in ("id", "ood")}
    run_demo(cfg, ranges)


COMMANDS: dict[str, Callable[[Sequence[str]], None]] = {
    "scenes": cmd_scenes,
    "verify": cmd_verify,
    "plot": cmd_plot,
    "demo": cmd_demo,
}


def usage() -> str:
    lines = ["usage: narrowpass <command> [key=value ...]", "", "commands:"]
    for name, fn in COMMANDS.items():
        lines.append(f"  {name:8s} {(fn.__doc__ or '').splitlines()[0]}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    from geomjax.generator import GeneratorConfigError
    from geomjax.scene import SceneError

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, overrides = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"narrowpass: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        COMMANDS[name](overrides)
    except (UsageError, SceneError, GeneratorConfigError) as err:
        print(f"narrowpass {name}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"narrowpass {name}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
