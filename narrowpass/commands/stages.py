"""Multi-stage jobs (``narrowpass demo``, ``narrowpass pipeline``) as lists of real command lines.

A stage is an ordered list of steps: ``narrowpass`` command lines (exactly what a user would
type) and small Python steps (tables, figures). :class:`StageLog` makes a job resumable at
step granularity: a finished command line is recorded in ``out/stages.json`` and skipped
when the job runs again with the same line, so a recipe killed midway continues at the
step it was in (and the step itself continues where it can: ``resume=true`` for training,
scene by scene for ``eval``). Python steps always run again: they are cheap and only read
what the commands wrote.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from geomjax.errors import UsageError

Step = list[str] | Callable[[], None]


@dataclass
class Stage:
    """One stage of a job: ``narrowpass`` command lines and Python steps, in order."""

    name: str
    steps: list[Step] = field(default_factory=list)

    @property
    def commands(self) -> list[list[str]]:
        return [s for s in self.steps if isinstance(s, list)]


def run_in_process(argv: list[str]) -> None:
    """Run ``narrowpass ARGV`` in this process (the demo: one process, no start-up per step)."""
    from narrowpass.cli import main

    print(f"\n$ narrowpass {' '.join(argv)}", flush=True)
    if main(argv) != 0:
        raise UsageError(f"step failed: narrowpass {' '.join(argv)}")


def run_subprocess(argv: list[str]) -> None:
    """Run ``narrowpass ARGV`` (or ``python ...`` when ARGV starts with ``python``: a module such
    as pass@k) as its own process: each step frees its memory and threads (a vLLM engine,
    Ray, a model) when it ends, and a kill stops one step, not the record."""
    program = argv[:1] if argv[:1] == ["python"] else ["narrowpass"]
    rest = argv[1:] if program == ["python"] else argv
    print(f"\n$ {program[0]} {' '.join(rest)}", flush=True)
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the checkout, when not installed
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    command = [sys.executable, *rest] if program == ["python"] else [sys.executable, "-m", "narrowpass", *rest]
    code = subprocess.call(command, env=env)
    if code != 0:
        raise UsageError(f"step failed (exit status {code}): {program[0]} {' '.join(rest)}")


def clock(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes}m{secs:02d}s"


class StageLog:
    """``out/stages.json``: the command lines finished so far and every stage's time.

    The record is rewritten atomically after each step, so a kill loses at most the step
    that was running.
    """

    def __init__(self, path: Path):
        self.path = path
        self.data: dict = {"steps": {}, "stages": {}}
        if path.is_file():
            try:
                loaded = json.loads(path.read_text())
            except json.JSONDecodeError as err:
                raise UsageError(f"{path}: not JSON ({err}); delete it to run every step again") from None
            if not isinstance(loaded, dict) or not isinstance(loaded.get("steps"), dict):
                raise UsageError(f"{path}: not a stage record (no 'steps'); delete it to start over")
            self.data = {"steps": loaded["steps"], "stages": dict(loaded.get("stages") or {})}

    @staticmethod
    def key(stage: str, index: int) -> str:
        return f"{stage}#{index}"

    def done(self, stage: str, index: int, argv: list[str]) -> bool:
        entry = self.data["steps"].get(self.key(stage, index))
        return bool(entry) and entry.get("argv") == argv

    def finish_step(self, stage: str, index: int, argv: list[str], seconds: float) -> None:
        self.data["steps"][self.key(stage, index)] = {"argv": argv, "seconds": round(seconds, 1)}
        self._write()

    def finish_stage(self, stage: str, seconds: float) -> None:
        """A stage's time: the sum over the runs that did its work (resumed runs add up)."""
        entry = self.data["stages"].get(stage) or {"seconds": 0.0}
        self.data["stages"][stage] = {"seconds": round(float(entry["seconds"]) + seconds, 1),
                                      "finished": True}
        self._write()

    def add_time(self, stage: str, seconds: float) -> None:
        """Time of a stage that stopped before its end: unfinished now, whatever an earlier run
        (with other command lines in the same folder) recorded."""
        entry = self.data["stages"].get(stage) or {"seconds": 0.0}
        self.data["stages"][stage] = {"seconds": round(float(entry["seconds"]) + seconds, 1), "finished": False}
        self._write()

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.data, indent=1) + "\n")
        os.replace(tmp, self.path)


def run_stages(stages: list[Stage], log: StageLog, runner: Callable[[list[str]], None], *,
               job: str, after_stage: Callable[[], None] | None = None) -> float:
    """Run every stage in order, skipping command lines ``log`` has as finished; returns the
    seconds spent in this call. ``after_stage`` runs after each stage (a partial report)."""
    started = time.perf_counter()
    for number, stage in enumerate(stages, 1):
        t0 = time.perf_counter()
        print(f"\n=== {job} stage {number}/{len(stages)}: {stage.name} "
              f"(elapsed {clock(t0 - started)}) ===", flush=True)
        try:
            for index, step in enumerate(stage.steps):
                if callable(step):
                    step()
                    continue
                if log.done(stage.name, index, step):
                    print(f"(done before) narrowpass {' '.join(step)}", flush=True)
                    continue
                s0 = time.perf_counter()
                runner(step)
                log.finish_step(stage.name, index, step, time.perf_counter() - s0)
        except BaseException:
            log.add_time(stage.name, time.perf_counter() - t0)
            raise
        log.finish_stage(stage.name, time.perf_counter() - t0)
        print(f"=== {stage.name}: done in {clock(time.perf_counter() - t0)} "
              f"(elapsed {clock(time.perf_counter() - started)}) ===", flush=True)
        if after_stage is not None:
            after_stage()
    return time.perf_counter() - started
