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


class UserError(Exception):
    """Base of every error that is the user's mistake: printed as one line, exit 2.

    Modules raise a subclass (or :class:`UsageError`) for bad files, fields and
    overrides; anything else is a bug and keeps its traceback.
    """


class UsageError(UserError):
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
        raise UsageError("config: " + " ".join(str(err).split())) from None
    if missing:
        raise UsageError(f"missing required setting(s): {', '.join(f'{k}=...' for k in missing)}")
    return cfg


def scene_ranges(split: str, overrides: Sequence[str] = ()):
    """The generator ranges of ``split`` (conf/scene_ranges/<split>.yaml) as a config.

    The group is not called ``scenes`` because ``scenes=FILE.jsonl`` is every other
    command's scene-file setting, and Hydra would read it as a group choice.
    """
    if not (CONF_DIR / "scene_ranges" / f"{split}.yaml").exists():
        raise UsageError(f"split={split}: no conf/scene_ranges/{split}.yaml (use id or ood)")
    return compose("scenes_cmd", [f"scene_ranges={split}", *overrides]).scene_ranges


def cmd_scenes(overrides: Sequence[str]) -> None:
    """Generate a scene set: split=id|ood n=... seed=... out=FILE.jsonl."""
    from geomjax.generator import generate_scenes, load_ranges
    from geomjax.scene import save_scenes

    overrides = list(overrides)
    split = next((o.split("=", 1)[1] for o in overrides if o.startswith("split=")), None)
    if split is not None and not any(o.startswith("scene_ranges=") for o in overrides):
        if not (CONF_DIR / "scene_ranges" / f"{split}.yaml").exists():
            raise UsageError(f"split={split}: no conf/scene_ranges/{split}.yaml (use id or ood)")
        overrides.append(f"scene_ranges={split}")
    cfg = compose("scenes_cmd", overrides)
    ranges = load_ranges(cfg.scene_ranges)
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


def cmd_demo(overrides: Sequence[str]) -> None:
    """Run the reduced-scale demo: data sets, Table-1 evaluation, figures."""
    from geomjax.demo import run_demo

    run_demo(compose("demo_cmd", overrides))


# name -> (where the function lives, one-line summary). Commands load lazily so that
# `narrowpass --help` and the light commands never import torch or Ray. A module named
# here that does not exist yet makes its command report "not available", nothing else.
COMMANDS: dict[str, tuple[str, str]] = {
    "scenes": ("geomjax.cli:cmd_scenes", "generate a scene set: split=id|ood n= seed= out="),
    "verify": ("geomjax.cli:cmd_verify", "verify trajectories: input=cases.jsonl output=verdicts.jsonl"),
    "densify": ("geomjax.densify_cmd:cmd_densify", "densify waypoints: input=cases.jsonl output=dense.jsonl"),
    "demos": ("geomjax.demos:cmd_demos", "expert demonstrations and evaluation sets: out=DIR"),
    "plot": ("geomjax.plot_cmd:cmd_plot", "draw scenes and plans: scenes=FILE.jsonl out=FIG.png"),
    "record": ("geomjax.record:cmd_record", "record waypoints with the keyboard GUI: scenes=FILE.jsonl"),
    "eval": ("trainer.evaluate_cmd:cmd_eval", "evaluate a policy: policy=... scenes=FILE.jsonl out=DIR"),
    "sft": ("trainer.sft_cmd:cmd_sft", "failure-driven LoRA SFT"),
    "grpo": ("trainer.grpo_cmd:cmd_grpo", "GRPO on the SFT LoRA adapters"),
    "demo": ("geomjax.cli:cmd_demo", "the main job at reduced scale on the CPU"),
}


def expand_sweeps(overrides: Sequence[str]) -> list[list[str]]:
    """Hydra multirun sweeps (``key=a,b``, ``key=range(1,4)``, ...) expanded into runs.

    The cartesian product of every sweep, in the order given, with Hydra's own override
    grammar (so quoting and ``choice(...)`` behave as with ``@hydra.main``); runs go one
    after another in this process, which keeps JAX compiles and model loads warm.
    """
    import itertools

    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except HydraException as err:
        raise UsageError(f"override: {err}") from None
    axes = []
    for item in parsed:
        if item.is_sweep_override():
            line = item.input_line or ""
            prefix = line[: len(line) - len(line.lstrip("+~"))]
            key = item.get_key_element()
            axes.append([f"{prefix}{key}={value}" for value in item.sweep_string_iterator()])
        else:
            axes.append([item.input_line])
    return [list(run) for run in itertools.product(*axes)]


def resolve(name: str) -> Callable[[Sequence[str]], None]:
    """Import a command's function; UsageError if its module is not part of this build."""
    import importlib

    module_name, func_name = COMMANDS[name][0].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name == module_name:
            raise UsageError(f"command {name!r} is not available in this version") from None
        raise
    return getattr(module, func_name)


def usage() -> str:
    lines = ["usage: narrowpass <command> [key=value ...]", "", "commands:"]
    for name, (_, summary) in COMMANDS.items():
        lines.append(f"  {name:8s} {summary}")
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
    multirun = any(o in ("-m", "--multirun") for o in overrides)
    overrides = [o for o in overrides if o not in ("-m", "--multirun")]
    try:
        command = resolve(name)
        runs = expand_sweeps(overrides) if multirun else [overrides]
        for k, run in enumerate(runs):
            if multirun:
                print(f"[{k + 1}/{len(runs)}] narrowpass {name} {' '.join(run)}", flush=True)
            command(run)
    except (UserError, SceneError, GeneratorConfigError) as err:
        print(f"narrowpass {name}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"narrowpass {name}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
