"""Multirun sweeps through Hydra's own sweeper and launcher, and the sweep's summary table.

Every command's ``-m`` comes here. ``narrowpass eval -m policy=expert,straight ...`` runs
:func:`sweep_command`: each run of the sweep is the command itself, called with that run's
overrides, so a sweep does exactly what the runs typed one by one would (and
``hydra/launcher=joblib`` runs them in parallel processes). ``grpo`` has its own task
function (:func:`narrowpass.commands.grpo.grpo_job`: one folder per run, a summary table).

``narrowpass grpo -m grpo.alpha=0.5,1 grpo.beta_kl=0.01,0.04`` runs :func:`multirun`:
Hydra composes the command's config (the tree of :func:`narrowpass.compose.conf_dir`), its
sweeper expands the sweep (``basic``: the cartesian product; ``hydra/sweeper=optuna``: a
study, the task's return value as objective) and its launcher runs the jobs (``basic``:
one after another in this process; ``hydra/launcher=joblib``: processes in parallel;
``hydra/launcher=ray``: Ray tasks), each in ``hydra.sweep.dir/hydra.sweep.subdir``.
This is what ``@hydra.main`` does with ``--multirun``, minus the argv parsing and the
traceback printing, so a user mistake stays a one-line :class:`~geomjax.errors.UserError`.

Each run leaves ``summary.json`` in its folder; :class:`SweepSummary`, a Hydra callback
(``hydra.callbacks`` of the command's YAML), reads them all when the sweep ends and
writes ``summary.csv`` and ``summary.md`` in the sweep's root, one row per run with its
overrides. It reads folders, not in-memory returns, so it works for every launcher
whose runs write where the driver can read (one machine, or a shared filesystem).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from geomjax.errors import UsageError

SUMMARY_KEYS = ("status", "reward", "success_rate", "parse_rate", "kl", "reward_first", "step",
                "seconds")


def first_run_overrides(overrides: Sequence[str]) -> list[str]:
    """The overrides of the sweep's first run: each ``key=a,b`` / ``range`` sweep at its
    first value; sweeps the parser cannot enumerate (``interval(...)`` for optuna) dropped.
    Used to check the config before any job starts."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except HydraException as err:
        raise UsageError(f"override: {' '.join(str(err).split())}") from None
    out = []
    for item in parsed:
        if not item.is_sweep_override():
            out.append(item.input_line)
            continue
        try:
            value = next(iter(item.sweep_string_iterator()))
        except Exception:  # noqa: BLE001 - interval(...) and friends: not enumerable
            continue
        out.append(f"{item.get_key_element()}={value}")  # the key keeps its + / ++ / ~
    return out


def multirun(config_name: str, overrides: Sequence[str], task_function: Callable[[Any], Any],
             task_name: str) -> tuple[Path, Any]:
    """Run ``task_function`` over Hydra's sweep of ``overrides``; (sweep root, returns)."""
    from hydra import version
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from hydra.types import RunMode
    from omegaconf.errors import OmegaConfBaseException

    from geomjax.config import conf_dir
    from narrowpass.compose import groups_reached, register_configs

    version.setbase(None)
    GlobalHydra.instance().clear()
    register_configs(sorted(groups_reached(config_name)))  # the dataclass defaults (ConfigStore)
    try:
        hydra = Hydra.create_main_hydra2(task_name=task_name,
                                         config_search_path=create_config_search_path(str(conf_dir())))
        probe = hydra.compose_config(config_name=config_name, overrides=first_run_overrides(overrides),
                                     run_mode=RunMode.MULTIRUN, with_log_configuration=False)
        root = Path(str(probe.hydra.sweep.dir))
        returns = hydra.multirun(config_name=config_name, task_function=task_function,
                                 overrides=list(overrides))
    except (HydraException, OmegaConfBaseException) as err:
        text = " ".join(str(err).split())
        if "Could not find 'hydra/launcher/" in text or "Could not find 'hydra/sweeper/" in text:
            text += " (the sweep plugins: pip install 'narrowpass[sweeps]', or [sweeps-ray] for hydra/launcher=ray)"
        raise UsageError("config: " + text) from None
    finally:
        GlobalHydra.instance().clear()
    return root, returns


# A sweep of a command keeps the command's own output: Hydra configures no logging.
COMMAND_SWEEP_OVERRIDES = ("hydra/job_logging=none", "hydra/hydra_logging=none", "hydra.job.chdir=false")


def command_job(target: str, name: str, cfg: Any) -> None:
    """Hydra's task function for one run of a command's sweep: the command, called with the
    run's own overrides (it composes its config as a single run does). ``target`` is the
    command's ``module:function``, imported here so the launcher can ship this to another
    process."""
    import importlib

    from hydra.core.hydra_config import HydraConfig

    hc = HydraConfig.get()
    overrides = [str(o) for o in hc.overrides.task]
    print(f"[{hc.job.num + 1}] narrowpass {name} {' '.join(overrides)}", flush=True)
    module_name, func_name = target.split(":")
    getattr(importlib.import_module(module_name), func_name)(overrides)


def sweep_command(config_name: str, overrides: Sequence[str], target: str, name: str) -> Path:
    """``narrowpass NAME -m ...``: the command's runs through Hydra's sweeper and launcher."""
    from functools import partial

    root, _ = multirun(config_name, [*COMMAND_SWEEP_OVERRIDES, *overrides],
                       partial(command_job, target, name), task_name=name)
    return root


def run_overrides(run_dir: Path) -> list[str]:
    """The task overrides Hydra recorded for a run (``.hydra/overrides.yaml``)."""
    path = run_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return []
    from omegaconf import OmegaConf

    return [str(o) for o in OmegaConf.load(path)]


def collect_runs(root: Path) -> list[dict]:
    """One row per run folder under ``root`` that holds a ``summary.json`` (by job number).

    ``overrides`` lists what tells the runs apart: the overrides whose value is not the
    same in every run (all of them for a single run); ``all_overrides`` keeps the rest.
    """
    found = []
    for path in Path(root).glob("*/summary.json"):
        run = path.parent
        found.append((run.name, run_overrides(run), json.loads(path.read_text())))
    found.sort(key=lambda r: (not r[0].isdigit(), int(r[0]) if r[0].isdigit() else 0, r[0]))
    common = set.intersection(*(set(o) for _, o, _ in found)) if len(found) > 1 else set()
    return [{"run": name, "overrides": " ".join(o for o in overrides if o not in common),
             "all_overrides": " ".join(overrides),
             **{k: data.get(k) for k in SUMMARY_KEYS}, "error": data.get("error")}
            for name, overrides, data in found]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def write_summary(root: Path) -> tuple[Path, Path]:
    """``summary.csv`` and ``summary.md`` of every run under ``root``."""
    root = Path(root)
    rows = collect_runs(root)
    columns = ["run", "overrides", *SUMMARY_KEYS, "error", "all_overrides"]
    root.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = root / "summary.csv", root / "summary.md"
    with csv_path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, columns)
        writer.writeheader()
        writer.writerows({k: _cell(r.get(k)) for k in columns} for r in rows)
    shown = [c for c in columns if c != "all_overrides" and (c != "error" or any(r.get("error") for r in rows))]
    lines = ["| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(c)).replace("|", "\\|") for c in shown) + " |")
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


try:
    from hydra.experimental.callback import Callback as _Callback
except ImportError:  # pragma: no cover - hydra-core is a dependency
    _Callback = object  # type: ignore[assignment,misc]


class SweepSummary(_Callback):  # type: ignore[misc,valid-type]
    """Hydra callback: the summary table of the sweep's runs when the multirun ends."""

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        csv_path, md_path = write_summary(Path(str(config.hydra.sweep.dir)))
        print(f"sweep summary: {md_path} ({csv_path.name})")


__all__ = ["SweepSummary", "collect_runs", "command_job", "first_run_overrides", "multirun",
           "run_overrides", "sweep_command", "write_summary"]
