"""The ``narrowpass`` console script: ``narrowpass <command> [key=value ...]``.

Only dispatch lives here: each command is a function ``cmd_<name>(overrides)`` in its
own ``*_cmd.py`` module, loaded lazily so that ``narrowpass --help`` and the light
commands never import torch or Ray. The library never imports this module.

Every command also answers, as Hydra apps do:

* ``narrowpass CMD --help``: what it does, then its config keys with their comments;
* ``narrowpass CMD [overrides] --cfg job``: the composed config, resolved, as YAML.

User mistakes (a bad file, field or override) end in one line on stderr naming the
problem and exit status 2, never a stack trace.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence

from geomjax.errors import UsageError, UserError

# name -> (where the function lives, its config file, one-line summary). A module named
# here that does not exist yet makes its command report "not available", nothing else.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "scenes": ("geomjax.scenes_cmd:cmd_scenes", "scenes_cmd",
               "generate a scene set: split=id|ood n= seed= out="),
    "verify": ("geomjax.verify_cmd:cmd_verify", "verify_cmd",
               "verify trajectories: input=cases.jsonl output=verdicts.jsonl"),
    "densify": ("geomjax.densify_cmd:cmd_densify", "densify_cmd",
                "densify waypoints: input=cases.jsonl output=dense.jsonl"),
    "demos": ("geomjax.demos_cmd:cmd_demos", "demos_cmd",
              "expert demonstrations and evaluation sets: out=DIR"),
    "plot": ("geomjax.plot_cmd:cmd_plot", "plot_cmd",
             "draw scenes and plans: scenes=FILE.jsonl out=FIG.png"),
    "record": ("geomjax.record_cmd:cmd_record", "record_cmd",
               "record waypoints with the keyboard GUI: scenes=FILE.jsonl"),
    "eval": ("trainer.eval_cmd:cmd_eval", "eval_cmd",
             "evaluate a policy: policy=... scenes=FILE.jsonl out=DIR"),
    "sft": ("trainer.sft_cmd:cmd_sft", "sft_cmd", "failure-driven LoRA SFT"),
    "grpo": ("trainer.grpo_cmd:cmd_grpo", "grpo_cmd", "GRPO on the SFT LoRA adapters"),
    "demo": ("trainer.pipeline_cmd:cmd_demo", "demo_cmd",
             "the main job at reduced scale on the CPU"),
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
        raise UsageError(f"override: {' '.join(str(err).split())}") from None
    axes = []
    for item in parsed:
        if item.is_sweep_override():
            key = item.get_key_element()  # already carries a +, ++ or ~ prefix
            axes.append([f"{key}={value}" for value in item.sweep_string_iterator()])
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
    lines = ["usage: narrowpass <command> [key=value ...] [-m] [--help] [--cfg job]", "",
             "commands:"]
    for name, (_, _, summary) in COMMANDS.items():
        lines.append(f"  {name:8s} {summary}")
    lines += ["", "narrowpass <command> --help lists the command's settings and their comments."]
    return "\n".join(lines)


def command_help(name: str) -> str:
    """The command's summary, then its config file and every group it selects, with comments.

    Read from the YAML text itself, so the comments (the documentation of each key) show.
    """
    import re

    from geomjax.compose import conf_path

    _, config_name, summary = COMMANDS[name]
    path = conf_path(f"{config_name}.yaml")
    if not path.exists():
        return f"narrowpass {name}: {summary}\n(no config)"
    text = path.read_text()
    out = [f"narrowpass {name}: {summary}", "",
           f"Settings (key=value overrides; -m key=a,b sweeps). conf/{config_name}.yaml:", "",
           text.rstrip()]
    for group, option in re.findall(r"^\s*-\s*([\w/]+)\s*:\s*([\w.-]+)", text, flags=re.M):
        group_file = conf_path(group, f"{option}.yaml")
        if group_file.exists():
            others = sorted(p.stem for p in conf_path(group).glob("*.yaml"))
            body = "\n".join("  " + line for line in group_file.read_text().rstrip().splitlines())
            out += ["", f"{group}: {option}  (choices: {', '.join(others)}; keys as {group}.KEY=...)",
                    body]
    return "\n".join(out)


def print_config(name: str, overrides: Sequence[str]) -> None:
    """``--cfg job``: the composed, resolved config as YAML."""
    from omegaconf import OmegaConf

    from geomjax.compose import compose

    print(OmegaConf.to_yaml(compose(COMMANDS[name][1], overrides, allow_missing=True)), end="")


def _split_cfg_flag(overrides: list[str]) -> tuple[list[str], bool]:
    """Remove ``--cfg job`` (or ``--cfg=job`` / ``-c job``) from the overrides."""
    out, show = [], False
    i = 0
    while i < len(overrides):
        item = overrides[i]
        if item in ("--cfg", "-c"):
            if i + 1 >= len(overrides) or overrides[i + 1] not in ("job", "all"):
                raise UsageError("--cfg takes 'job' (the composed config)")
            show, i = True, i + 2
            continue
        if item in ("--cfg=job", "--cfg=all"):
            show = True
        else:
            out.append(item)
        i += 1
    return out, show


def main(argv: Sequence[str] | None = None) -> int:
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
        if any(o in ("-h", "--help") for o in overrides):
            print(command_help(name))
            return 0
        overrides, show_cfg = _split_cfg_flag(overrides)
        multirun = any(o in ("-m", "--multirun") for o in overrides)
        overrides = [o for o in overrides if o not in ("-m", "--multirun")]
        if multirun and not show_cfg:
            # A command that sweeps through Hydra's own sweeper and launcher (one folder
            # per run, a summary at the end) takes the sweep as it is.
            native = getattr(resolve(name), "multirun", None)
            if native is not None:
                native(overrides)
                return 0
        runs = expand_sweeps(overrides) if multirun else [overrides]
        if show_cfg:
            for run in runs:
                print_config(name, run)
            return 0
        command = resolve(name)
        for k, run in enumerate(runs):
            if multirun:
                print(f"[{k + 1}/{len(runs)}] narrowpass {name} {' '.join(run)}", flush=True)
            command(run)
    except UserError as err:
        print(f"narrowpass {name}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"narrowpass {name}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
