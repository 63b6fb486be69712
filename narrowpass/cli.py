"""The ``narrowpass`` console script: ``narrowpass <command> [key=value ...]``.

Only dispatch lives here: each command is a function ``cmd_<name>(overrides)`` in its
own module of :mod:`narrowpass.commands`, loaded lazily so that ``narrowpass --help`` and
the light commands never import torch or Ray. The libraries never import this module.
``-m`` (a sweep) goes through Hydra's sweeper and launcher for every command
(:mod:`narrowpass.multirun`).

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
    "scenes": ("narrowpass.commands.scenes:cmd_scenes", "scenes_cmd",
               "generate a scene set: split=id|ood n= seed= out="),
    "verify": ("narrowpass.commands.verify:cmd_verify", "verify_cmd",
               "verify trajectories: input=cases.jsonl output=verdicts.jsonl"),
    "densify": ("narrowpass.commands.densify:cmd_densify", "densify_cmd",
                "densify waypoints: input=cases.jsonl output=dense.jsonl"),
    "demos": ("narrowpass.commands.demos:cmd_demos", "demos_cmd",
              "expert demonstrations and evaluation sets: out=DIR"),
    "augment": ("narrowpass.commands.augment:cmd_augment", "augment_cmd",
                "mirror certified demonstrations, each re-verified: data=train.jsonl out=DIR"),
    "plot": ("narrowpass.commands.plot:cmd_plot", "plot_cmd",
             "draw scenes and plans: scenes=FILE.jsonl out=FIG.png"),
    "record": ("narrowpass.commands.record:cmd_record", "record_cmd",
               "record waypoints with the keyboard GUI: scenes=FILE.jsonl"),
    "eval": ("narrowpass.commands.eval:cmd_eval", "eval_cmd",
             "evaluate a policy: policy=... scenes=FILE.jsonl out=DIR"),
    "sft": ("narrowpass.commands.sft:cmd_sft", "sft_cmd", "failure-driven LoRA SFT"),
    "grpo": ("narrowpass.commands.grpo:cmd_grpo", "grpo_cmd", "GRPO on the SFT LoRA adapters"),
    "demo": ("narrowpass.commands.demo:cmd_demo", "demo_cmd",
             "the main job at reduced scale on the CPU"),
    "selftrain": ("narrowpass.commands.selftrain:cmd_selftrain", "selftrain_cmd",
                  "self-training on what guided decoding finds: data= adapter= out= rounds="),
    "pipeline": ("narrowpass.commands.pipeline:cmd_pipeline", "pipeline_cmd",
                 "the learning recipe, resumable: data, SFT, failure-driven SFT, GRPO, report: out=DIR"),
}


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

    The command's file is printed as written (its comments document each key); a group's
    default option lists its dataclass's settings (name, default, help), a preset its own
    YAML text (what it overrides) and then the defaults it inherits.
    """
    import re

    from geomjax.config import conf_path
    from narrowpass.compose import CONFIG_NODES, config_class, group_options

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
        body: list[str] = []
        if group_file.exists():
            body = ["  " + line for line in group_file.read_text().rstrip().splitlines()]
            bases = CONFIG_NODES.get(group, {})
            if len(bases) == 1:  # a preset of a dataclass group: the defaults it inherits
                (base,) = bases
                body += ["", f"  # inherited from {group}={base}:"]
                body += _settings_lines(config_class(group, base), docstring=False)
        elif option in CONFIG_NODES.get(group, {}):
            body = _settings_lines(config_class(group, option))
        if body:
            out += ["", f"{group}: {option}  (choices: {', '.join(group_options(group))}; keys as "
                    f"{group}.KEY=...)", *body]
    return "\n".join(out)


def _settings_lines(cls, docstring: bool = True) -> list[str]:
    """A config dataclass as YAML-like lines: ``name: default  # help``, indented by two."""
    import inspect
    import re

    from geomjax.config import settings_help

    lines = []
    if docstring:  # the docstring without its reST markup
        doc = re.sub(r":\w+:`~?([^`]+)`", r"\1", " ".join(inspect.getdoc(cls).split()))
        lines += [f"  # {part}" for part in _wrap(doc.replace("``", ""), 88)]
    rows = []
    for key, value, help_text in settings_help(cls):
        if isinstance(value, dict) and value:  # a mapping: one line per key below its own
            rows.append((f"{key}:", help_text))
            rows += [(f"  {k}: {_yaml_value(v)}", "") for k, v in value.items()]
        else:
            rows.append((f"{key}: {_yaml_value(value)}", help_text))
    width = min(max(len(left) for left, _ in rows), 30)
    for left, help_text in rows:
        lines.append(f"  {left.ljust(width)}  # {help_text}" if help_text else f"  {left}")
    return lines


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width, break_on_hyphens=False) or [""]


def _yaml_value(value) -> str:
    """One default as YAML writes it on one line (null, true, [a, b], quoted where needed)."""
    import yaml

    text = yaml.safe_dump(value, default_flow_style=True, width=10**6, allow_unicode=True)
    return text.removesuffix("\n").removesuffix("\n...").strip()


def print_config(name: str, overrides: Sequence[str]) -> None:
    """``--cfg job``: the composed, resolved config as YAML."""
    from omegaconf import OmegaConf

    from narrowpass.compose import compose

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
        if show_cfg:  # with -m: the first run's config
            from narrowpass.multirun import first_run_overrides

            print_config(name, first_run_overrides(overrides) if multirun else overrides)
            return 0
        command = resolve(name)
        if multirun:
            # Every sweep goes through Hydra's sweeper and launcher; a command with its own
            # task function (grpo: one folder per run, a summary table) brings it.
            native = getattr(command, "multirun", None)
            if native is not None:
                native(overrides)
            else:
                from narrowpass.multirun import sweep_command

                sweep_command(COMMANDS[name][1], overrides, COMMANDS[name][0], name)
            return 0
        command(overrides)
    except UserError as err:
        print(f"narrowpass {name}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"narrowpass {name}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
