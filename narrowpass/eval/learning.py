"""The learning recipe's report: ``learning.json``, ``table.md`` and ``learning.png`` from what
``narrowpass pipeline`` wrote to disk.

Everything is read back from the runs' own files (``eval*/<label>/metrics.json`` and
``scenes.jsonl``, the GRPO run's ``log.csv``, ``passk/<label>.json``, ``stages.json``), so the
report can be rebuilt at any point, for a finished or a half-finished recipe, and says
which stages are still missing. The targets of the learning curve are checked here, from the
Wilson intervals: a stage's gain counts only when its interval lies above the previous one.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from narrowpass.eval.harness import read_records
from narrowpass.eval.metrics import group_metrics, markdown_table

MODEL_ROWS = ("base", "sft", "fd-sft", "grpo")
BASELINE_ORDER = ("straight", "opening_centres", "opening_best_heading", "prm_subgoal", "certificate",
                  "expert")
GRPO_COLUMNS = ("step", "reward", "reward_std", "parse_rate", "success_rate", "kl", "frac_reward_zero_std",
                "time/step")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def read_rows(folder: Path) -> dict[str, dict]:
    """label -> metrics.json of every finished row under ``folder`` (models first, in the
    recipe's order, then the baselines)."""
    found = {}
    if folder.is_dir():
        for sub in sorted(folder.iterdir()):
            metrics = _read_json(sub / "metrics.json")
            if isinstance(metrics, dict) and "by_split" in metrics:
                found[sub.name] = metrics
    order = [*MODEL_ROWS, *BASELINE_ORDER]
    return dict(sorted(found.items(), key=lambda kv: (order.index(kv[0]) if kv[0] in order else len(order),
                                                      kv[0])))


def _summary(metrics: Mapping, split: str) -> dict | None:
    entry = (metrics.get("by_split") or {}).get(split)
    if entry is None:
        return None
    keys = ("n", "parse_pct", "success_pct", "success_ci95", "c1_pct", "c2_pct", "c3_pct", "c4_pct",
            "opening_pass_pct", "reward_mean", "reward_std", "seconds_per_scene", "tokens_per_scene",
            "blocks_per_scene", "level_pass_pct", "found_within_blocks")
    return {k: entry.get(k) for k in keys}


def grpo_steps(log_csv: Path) -> list[dict]:
    """The GRPO run's per-step training numbers (its sampled batches, not held-out)."""
    if not log_csv.is_file():
        return []
    with log_csv.open() as handle:
        rows = list(csv.DictReader(handle))
    out = []
    for row in rows:
        entry = {}
        for key in GRPO_COLUMNS:
            value = row.get(key)
            if value not in (None, ""):
                entry[key] = int(float(value)) if key == "step" else float(value)
        out.append(entry)
    return out


def curve_points(lay_eval: Path, lay_curve: Path, steps: Sequence[int], n_scenes: int,
                 final_step: int) -> list[dict]:
    """Held-out ID success along GRPO: step 0 (its starting adapter), each evaluated checkpoint,
    and the final adapter, all on the same first ``n_scenes`` ID scenes."""
    start = "fd-sft" if (lay_eval / "fd-sft").is_dir() else "sft"
    sources = [(0, lay_eval / start / "scenes.jsonl")]
    sources += [(s, lay_curve / f"grpo@{s}" / "scenes.jsonl") for s in steps]
    sources.append((final_step, lay_eval / "grpo" / "scenes.jsonl"))
    ids: list[str] | None = None
    points = []
    for step, path in sources:
        if not path.is_file():
            continue
        records = [r for r in read_records(path) if r.get("split") == "id"]
        if ids is None:
            ids = [r["scene_id"] for r in records][:n_scenes]
        wanted = set(ids)
        chosen = [r for r in records if r["scene_id"] in wanted]
        if len(chosen) < len(wanted):  # an evaluation still running: not a point yet
            continue
        m = group_metrics(chosen)
        points.append({"step": step, "source": str(path.parent.name), "n": m["n"],
                       "success_pct": m["success_pct"], "success_ci95": m["success_ci95"],
                       "parse_pct": m["parse_pct"], "opening_pass_pct": m["opening_pass_pct"],
                       "reward_mean": m["reward_mean"]})
    return points


def _above(a: Mapping | None, b: Mapping | None) -> bool | None:
    """Whether a's success interval lies wholly above b's (None when one is missing)."""
    if not a or not b or a.get("success_ci95") is None or b.get("success_ci95") is None:
        return None
    return a["success_ci95"][0] > b["success_ci95"][1]


def targets(held_out: Mapping[str, Mapping]) -> dict:
    """The issue's targets on the ID split: a rise at each stage outside the intervals, the final
    policy 10 points over opening_best_heading, and the 30% moonshot."""
    ident = {label: _summary(m, "id") for label, m in held_out.items()}
    stages = [label for label in MODEL_ROWS if ident.get(label)]
    rises = {f"{a} -> {b}": _above(ident[b], ident[a]) for a, b in zip(stages, stages[1:], strict=False)}
    final = ident.get(stages[-1]) if stages else None
    heuristic = ident.get("opening_best_heading")
    margin = (None if not final or not heuristic else final["success_pct"] - heuristic["success_pct"])
    return {"stages_present": stages, "rise_outside_intervals": rises,
            "every_stage_rises": bool(rises) and all(v is True for v in rises.values()),
            "final": stages[-1] if stages else None,
            "final_minus_opening_best_heading_points": margin,
            "beats_opening_best_heading_by_10": None if margin is None else margin >= 10.0,
            "moonshot_30pct_id": None if not final else final["success_pct"] >= 30.0}


def build_report(out: Path, cfg: Mapping, stage_names: Sequence[str], curve: Sequence[int], *,
                 held_out: Mapping[str, dict] | None = None, val: Mapping[str, dict] | None = None,
                 writing: Sequence[str] = ()) -> dict:
    """The report as a dict; ``held_out`` / ``val``: the rows when the caller has read them;
    ``writing``: stages counted as finished (the one writing this report, e.g. ``ship``)."""
    held_out = read_rows(out / "eval") if held_out is None else held_out
    val = read_rows(out / "eval-val") if val is None else val
    stages = (_read_json(out / "stages.json") or {}).get("stages") or {}
    passk = {}
    for label in MODEL_ROWS:
        data = _read_json(out / "passk" / f"{label}.json")
        if isinstance(data, dict):
            passk[label] = {k: data.get(k) for k in ("n_scenes", "n", "temperature", "pass_at_k",
                                                     "scenes_with_a_success", "scenes_with_a_success_ci95",
                                                     "parse_rate", "outcome_mix", "groups_with_zero_reward_spread",
                                                     "seconds_generate", "engine", "tokens_per_sample")}
            passk[label]["per_scene"] = [{"successes": r.get("successes")} for r in data.get("per_scene") or []]
    summaries = {label: {"id": _summary(m, "id"), "ood": _summary(m, "ood")} for label, m in held_out.items()}
    return {
        "recipe": "narrowpass pipeline", "config": dict(cfg),
        "stages": {name: stages.get(name) for name in stage_names},
        "complete": all(n in writing or (stages.get(n) or {}).get("finished") for n in stage_names),
        "seconds_total": round(sum(float((s or {}).get("seconds") or 0) for s in stages.values()), 1),
        "held_out": summaries,
        "validation": {label: _summary(m, "id") for label, m in val.items()},
        "grpo_steps": grpo_steps(out / "runs" / "grpo" / "log.csv"),
        "grpo_held_out_curve": curve_points(out / "eval", out / "eval-curve", curve,
                                            int(cfg.get("curve_scenes") or 100), int(cfg.get("grpo_steps") or 0)),
        "pass_at_k": passk,
        "guided": guided_comparison(summaries, passk),
        "targets": targets(held_out),
    }


def pass_at_tokens(passk: Mapping, tokens: float) -> dict | None:
    """pass@k of plain sampling at ``tokens`` sampled tokens per scene (a guided row's cost):
    k = tokens / tokens per sample, the unbiased pass@k interpolated between floor(k) and
    ceil(k) over the pass@k run's scenes; None when k exceeds its samples per scene."""
    from narrowpass.eval.metrics import pass_at_k

    per_sample, n = passk.get("tokens_per_sample"), int(passk.get("n") or 0)
    scenes = passk.get("per_scene") or []
    if not per_sample or not scenes or not tokens:
        return None
    k = float(tokens) / float(per_sample)
    if k > n:
        return {"k": round(k, 2), "pass_pct": None, "note": f"k above the {n} samples per scene"}
    lo, hi = max(1, int(np.floor(k))), max(1, int(np.ceil(k)))

    def at(kk: int) -> float:
        return float(np.mean([pass_at_k(n, int(r["successes"]), kk) for r in scenes]))

    frac = 0.0 if hi == lo else (max(k, 1.0) - lo) / (hi - lo)
    return {"k": round(k, 2), "pass_pct": round(100 * ((1 - frac) * at(lo) + frac * at(hi)), 2),
            "scenes": len(scenes)}


def guided_comparison(held_out: Mapping[str, dict], passk: Mapping[str, Mapping]) -> dict:
    """Each ``<row>+guided`` beside its plain row and plain sampling at the same sampled tokens."""
    out = {}
    for label, entry in held_out.items():
        if not label.endswith("+guided"):
            continue
        base = label[: -len("+guided")]
        ident = (entry or {}).get("id") or {}
        tokens = ident.get("tokens_per_scene")
        out[label] = {"success_pct": ident.get("success_pct"), "success_ci95": ident.get("success_ci95"),
                      "n": ident.get("n"), "tokens_per_scene": tokens, "blocks_per_scene": ident.get("blocks_per_scene"),
                      "seconds_per_scene": ident.get("seconds_per_scene"),
                      "level_pass_pct": ident.get("level_pass_pct"),
                      "found_within_blocks": ident.get("found_within_blocks"),
                      "plain_success_pct": (((held_out.get(base) or {}).get("id")) or {}).get("success_pct"),
                      "sampling_at_equal_tokens": pass_at_tokens(passk[base], tokens) if base in passk else None}
    return out


def _passk_table(passk: Mapping[str, Mapping]) -> str:
    if not passk:
        return ""
    ks = sorted({k for p in passk.values() for k in (p.get("pass_at_k") or {})}, key=int)
    lines = ["| Row | scenes x samples | T | " + " | ".join(f"pass@{k} %" for k in ks)
             + " | scenes with a success | parse % |", "|" + "---|" * (len(ks) + 5)]
    for label, p in passk.items():
        cells = [f"{100 * (p['pass_at_k'] or {}).get(k, float('nan')):.1f}" for k in ks]
        lines.append(f"| {label} | {p['n_scenes']} x {p['n']} | {p['temperature']:g} | " + " | ".join(cells)
                     + f" | {p['scenes_with_a_success']} | {100 * float(p['parse_rate'] or 0):.1f} |")
    return "\n".join(lines) + "\n"


def _curve_table(points: Sequence[Mapping]) -> str:
    if not points:
        return ""
    lines = ["| GRPO step | row | ID scenes | success % [95% CI] | parse % | openings passed % | reward |",
             "|---|---|---|---|---|---|---|"]
    for p in points:
        ci = p.get("success_ci95") or [float("nan")] * 2
        lines.append(f"| {p['step']} | {p['source']} | {p['n']} | {p['success_pct']:.1f} [{ci[0]:.1f}, {ci[1]:.1f}] "
                     f"| {p['parse_pct']:.1f} | {p['opening_pass_pct'] if p['opening_pass_pct'] is not None else float('nan'):.1f} "
                     f"| {p['reward_mean']:.3f} |")
    return "\n".join(lines) + "\n"


def write_report(out: Path, cfg: Mapping, stage_names: Sequence[str], curve: Sequence[int], *,
                 writing: Sequence[str] = ()) -> Path:
    """Rewrite ``learning.json``, ``table.md`` and ``learning.png`` under ``out``; ``writing``:
    stages counted as finished (the ship stage writes the card's table as the recipe's last step)."""
    held_out, val = read_rows(out / "eval"), read_rows(out / "eval-val")
    report = build_report(out, cfg, stage_names, curve, held_out=held_out, val=val, writing=writing)
    path = out / "learning.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=1) + "\n")
    os.replace(tmp, path)
    screen = cfg.get("held_out") is False
    to_go = ", ".join(n for n in stage_names
                      if n not in writing and not (report["stages"].get(n) or {}).get("finished"))
    scenes = (f"Validation scenes: {cfg.get('n_val')} ID (seed {cfg.get('seed_val')})" if screen else
              f"Held-out scenes: {cfg.get('n_eval_id')} ID + {cfg.get('n_eval_ood')} OOD "
              f"(seeds {cfg.get('seed_eval_id')} / {cfg.get('seed_eval_ood')})")
    data = (f"{cfg.get('n_train')} training demonstrations"
            + (f" + verified mirrors ({', '.join(cfg['augment'])})" if cfg.get("augment") else "")
            + (", canonical rows" if cfg.get("canonical") else ""))
    parts = [f"# Learning recipe ({'complete' if report['complete'] else 'partial: ' + to_go + ' to go'})",
             "", f"{scenes}; {data}; model rows greedy, prompt={cfg.get('llm_prompt')}.", ""]
    if screen:
        parts += ["Lever screen (`held_out=false`): every row, pass@k and guided row is on the validation "
                  "scenes; no held-out number comes from this run.", ""]
    if held_out:
        parts += ["## Held-out", "", markdown_table(held_out)]
    if val:
        parts += [f"## Validation ({cfg.get('n_val')} ID scenes, seed {cfg.get('seed_val')}: levers are chosen here)",
                  "", markdown_table(val)]
    if report["grpo_held_out_curve"]:
        parts += ["## GRPO: held-out ID success along the run", "", _curve_table(report["grpo_held_out_curve"])]
    if report["pass_at_k"]:
        parts += [f"## pass@k ({'validation' if screen else 'held-out'} ID scenes)", "",
                  _passk_table(report["pass_at_k"])]
    if report["guided"]:
        parts += ["## Verifier-guided decoding against plain sampling at the same sampled tokens", "",
                  "| Row | scenes | success % [95% CI] | plain decoding % | blocks / scene | tokens / scene "
                  "| sampling at those tokens: k, pass@k % | s / scene |", "|---|---|---|---|---|---|---|---|"]
        for label, g in report["guided"].items():
            ci = g.get("success_ci95") or [float("nan")] * 2
            eq = g.get("sampling_at_equal_tokens") or {}
            parts.append(f"| {label} | {g['n']} | {g['success_pct']:.1f} [{ci[0]:.1f}, {ci[1]:.1f}] "
                         f"| {g['plain_success_pct']} | {g['blocks_per_scene']} | {g['tokens_per_scene']} "
                         f"| {eq.get('k', '-')}, {eq.get('pass_pct', '-')} | {g['seconds_per_scene']} |")
        parts += ["", "Per level, the share of sampled candidate blocks whose prefix verified feasible, and "
                  "the cost curve (scenes with a feasible answer after at most b sampled blocks, from the "
                  "run's own budget):", "", "| Row | per-level pass % | found within b blocks: b, % |", "|---|---|---|"]
        for label, g in report["guided"].items():
            levels = ", ".join(f"{lvl}: {v:.1f}" for lvl, v in (g.get("level_pass_pct") or {}).items()
                               if v is not None)
            found = ", ".join(f"{b}: {v:.1f}" for b, v in (g.get("found_within_blocks") or {}).items()
                              if v is not None)
            parts.append(f"| {label} | {levels or '-'} | {found or '-'} |")
        parts.append("")
    t = report["targets"]
    parts += ["## Targets (ID)", ""]
    parts += (["- measured on the held-out scenes only: not in a lever screen"] if screen else [
        f"- every stage rises outside the intervals: {t['every_stage_rises']} ({t['rise_outside_intervals']})",
        f"- final ({t['final']}) minus opening_best_heading: {t['final_minus_opening_best_heading_points']} "
        f"points (target >= 10: {t['beats_opening_best_heading_by_10']})",
        f"- moonshot 30% ID: {t['moonshot_30pct_id']}"]) + [""]
    (out / "table.md").write_text("\n".join(parts))
    from narrowpass.viz.learning_plot import learning_figure

    learning_figure(report, out / "learning.png")
    return path


__all__ = ["build_report", "curve_points", "grpo_steps", "read_rows", "targets", "write_report"]
