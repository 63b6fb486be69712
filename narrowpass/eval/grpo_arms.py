"""Side-by-side GRPO arms: runs that differ in one setting, from the same adapter, at equal steps.

Why a script and not a pipeline stage: an arm comparison (the paper's scalar reward against
``grpo.block_credit`` or ``rollout.guided_budget``) is a lever screen, chosen on validation
scenes, and the report must put each arm's training signal (reward, the policy's own success,
how often a guided search found an answer, seconds per step) beside what its adapter does
under plain decoding, so a gain in training reward that does not carry over shows as such.

    python bench/grpo_arms.py --arm scalar=RUN[:EVAL] --arm block=RUN[:EVAL] --out FILE.json

RUN is a ``narrowpass grpo`` out folder (its ``log.csv``); EVAL an ``eval`` label folder of the
arm's final adapter (its ``metrics.json``).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from geomjax.errors import UsageError

VAL_KEYS = ("n", "parse_pct", "success_pct", "success_ci95", "opening_pass_pct", "reward_mean")


def _mean(rows: Sequence[Mapping[str, str]], key: str) -> float | None:
    vals = [float(r[key]) for r in rows if r.get(key) not in (None, "")]
    return sum(vals) / len(vals) if vals else None


def arm_summary(run: Path, evaluation: Path | None = None) -> dict:
    """One arm: its per-step training signal (means over the steps, and over the last quarter)
    and, when given, the plain-decoding metrics of its final adapter."""
    log = run / "log.csv"
    if not log.is_file():
        raise UsageError(f"{run}: no log.csv (a `narrowpass grpo` out folder)")
    with log.open() as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        raise UsageError(f"{log}: no steps logged")
    tail = rows[-max(1, len(rows) // 4):]
    config = json.loads((run / "config.json").read_text()) if (run / "config.json").is_file() else {}
    guided_on = bool(((config.get("rollout") or {}).get("guided_budget")) or not config)
    sampled = "success_rate/sampled" if rows[0].get("success_rate/sampled") not in (None, "") else "success_rate"
    out = {"run": str(run), "steps": len(rows),
           "reward_first": _mean(rows[:1], "reward"), "reward_mean": _mean(rows, "reward"),
           "reward_last_quarter": _mean(tail, "reward"), "reward_std_mean": _mean(rows, "reward_std"),
           "success_rate_sampled": _mean(rows, sampled), "parse_rate": _mean(rows, "parse_rate"),
           # a run without guided rollouts has no found share (early logs wrote 0 there)
           "guided_found": _mean(rows, "guided/found") if guided_on else None,
           "kl_last_quarter": _mean(tail, "kl"),
           "seconds_per_step": _mean(rows, "time/step"),
           "completion_length": _mean(rows, "completions/mean_length")}
    if evaluation is not None:
        metrics = evaluation / "metrics.json"
        if not metrics.is_file():
            raise UsageError(f"{evaluation}: no metrics.json (an `narrowpass eval` label folder)")
        entry = json.loads(metrics.read_text())["by_split"]["all"]
        out["val"] = {k: entry.get(k) for k in VAL_KEYS}
    return out


def _cell(value, fmt: str = "{:.3f}") -> str:
    return "—" if value is None else fmt.format(value)


def table(arms: Mapping[str, dict]) -> str:
    """Markdown: one row per arm, training signal then plain decoding on validation."""
    lines = ["| arm | steps | reward (first → last quarter) | sampled success | guided found | s / step "
             "| val success % | val openings % | val reward |", "|---|---|---|---|---|---|---|---|---|"]
    for name, a in arms.items():
        val = a.get("val") or {}
        ci = val.get("success_ci95")
        success = "—" if val.get("success_pct") is None else (
            f"{val['success_pct']:.1f}" + (f" [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else ""))
        lines.append(f"| {name} | {a['steps']} | {_cell(a['reward_first'])} → {_cell(a['reward_last_quarter'])} "
                     f"| {_cell(a['success_rate_sampled'])} | {_cell(a['guided_found'], '{:.2f}')} "
                     f"| {_cell(a['seconds_per_step'], '{:.0f}')} | {success} "
                     f"| {_cell(val.get('opening_pass_pct'), '{:.1f}')} | {_cell(val.get('reward_mean'))} |")
    return "\n".join(lines) + "\n"


def parse_arm(text: str) -> tuple[str, Path, Path | None]:
    name, sep, rest = text.partition("=")
    if not sep or not name or not rest:
        raise UsageError(f"--arm {text!r}: NAME=RUN_DIR[:EVAL_DIR]")
    run, _, evaluation = rest.partition(":")
    return name, Path(run), Path(evaluation) if evaluation else None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arm", action="append", required=True, help="NAME=RUN_DIR[:EVAL_DIR], repeated")
    parser.add_argument("--out", type=Path, required=True, help="the report (JSON); a .md table beside it")
    parser.add_argument("--note", default="", help="what the arms share (written into the report)")
    args = parser.parse_args(argv)
    try:
        arms = {}
        for text in args.arm:
            name, run, evaluation = parse_arm(text)
            if name in arms:
                raise UsageError(f"--arm {name}: given twice")
            arms[name] = arm_summary(run, evaluation)
    except UsageError as err:
        print(f"grpo_arms: error: {err}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"note": args.note, "arms": arms}, indent=1) + "\n")
    md = table(arms)
    args.out.with_suffix(".md").write_text(md)
    print(md, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
