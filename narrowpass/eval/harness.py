"""The evaluation harness: scenes in, per-scene records, Table-1 metrics and figures out.

For every scene: ask the policy (in batches), parse (text), densify (waypoints), verify
(exact mode by default, the verifier config of the run), score; optionally retry failed
answers with the verifier's failure note (``eval.retries``). Files, per policy label:

* ``DIR/<label>/scenes.jsonl``: one record per scene, appended batch by batch, so a killed
  run resumes where it stopped (records already there are kept, a torn last line is
  dropped);
* ``DIR/<label>/metrics.json``: :func:`narrowpass.eval.metrics.compute_metrics` of the records;
* ``DIR/<label>/best.png`` / ``worst.png``: the best and worst scenes by reward;
* ``DIR/table.md``: one row per policy evaluated into DIR (every ``*/metrics.json``).

A record: ``scene_id``, ``split``, ``policy``, ``scene`` (the scene JSON, so figures and
re-verification need no other file), ``attempts`` (each with ``answer``, ``parse_ok``,
``parse_reason``, ``parse_detail``, ``waypoints``, ``verdict``, ``note``, ``reason``,
``plan_seconds``), the first attempt's fields repeated at top level (``answer``,
``parse_reason``, ``waypoints``, ``verdict``: what single-shot metrics and the plot
command read), ``seconds`` (wall time for the scene) and, with ``eval.save_states``, the
dense ``states`` of the first attempt.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from geomjax.scene import Scene
from narrowpass.eval.metrics import compute_metrics, markdown_table
from narrowpass.eval.policies import Policy, PolicyOutput
from narrowpass.settings import EvalSettings  # noqa: F401 - re-exported


def _round(a: np.ndarray | None, decimals: int = 5) -> list | None:
    return None if a is None else np.round(np.asarray(a, float), decimals).tolist()


def attempt_record(answer, out: PolicyOutput) -> dict:
    """An evaluation attempt: the scored answer's JSON plus the policy's own fields."""
    att = answer.to_json()
    att.pop("reason", None)
    att.update({"reason": out.reason, "plan_seconds": round(out.plan_seconds, 6), "info": out.info})
    return att


def read_records(path: Path) -> list[dict]:
    """Records already written; a torn last line (a kill mid-write) is cut off the file."""
    if not path.exists():
        return []
    records, good_bytes = [], 0
    with path.open("rb") as handle:
        for raw in handle:
            try:
                records.append(json.loads(raw))
            except json.JSONDecodeError:
                break
            if not raw.endswith(b"\n"):
                records.pop()
                break
            good_bytes += len(raw)
    if good_bytes != path.stat().st_size:
        with path.open("r+b") as handle:
            handle.truncate(good_bytes)
    return records


def _batches(items: Sequence, size: int) -> Iterator[Sequence]:
    for i in range(0, len(items), size):
        yield items[i:i + size]


def evaluate(policy: Policy, scenes: Sequence[Scene], out_dir: Path, scorer,
             settings: EvalSettings, *, progress: bool = True, log=print) -> dict:
    """Evaluate ``policy`` on ``scenes`` into ``out_dir`` (resumable); returns the metrics."""
    from tqdm import tqdm

    out_dir.mkdir(parents=True, exist_ok=True)
    records_path = out_dir / "scenes.jsonl"
    done = read_records(records_path)
    done_ids = {r["scene_id"] for r in done}
    todo = [s for s in scenes if s.id not in done_ids]
    if done:
        log(f"resuming {out_dir}: {len(done)} scenes done, {len(todo)} to go")
    bar = tqdm(total=len(scenes), initial=len(scenes) - len(todo), desc=f"eval {policy.name}",
               unit="scene", disable=not progress)
    with records_path.open("a") as handle:
        for batch in _batches(todo, settings.batch_size):
            t0 = time.perf_counter()
            attempts: list[list[dict]] = [[] for _ in batch]
            first_states: list[np.ndarray | None] = [None] * len(batch)
            pending = list(range(len(batch)))
            notes: list[str | None] = [None] * len(batch)
            for round_ in range(settings.retries + 1):
                outs = policy.answer([batch[i] for i in pending], [notes[i] for i in pending])
                # One scoring call per round: the batch's plans in one kernel call.
                scored = scorer.score_outputs([(batch[i], [out]) for i, out in
                                               zip(pending, outs, strict=True)])
                still = []
                for i, out, (answer,) in zip(pending, outs, scored, strict=True):
                    att = attempt_record(answer, out)
                    att["note"] = notes[i]
                    attempts[i].append(att)
                    if round_ == 0:
                        first_states[i] = answer.states
                    if not answer.feasible and policy.kind == "text":
                        notes[i] = answer.note(scorer.prompts)
                        still.append(i)
                pending = still
                if not pending:
                    break
            per_scene = (time.perf_counter() - t0) / len(batch)
            for i, scene in enumerate(batch):
                first = attempts[i][0]
                record = {"scene_id": scene.id, "split": scene.split, "policy": policy.name,
                          "label": out_dir.name,
                          "answer": first["answer"], "parse_reason": first["parse_reason"],
                          "waypoints": first["waypoints"], "verdict": first["verdict"],
                          "reward": first["reward"],
                          "seconds": round(per_scene, 6), "attempts": attempts[i],
                          "scene": scene.model_dump(mode="json")}
                if settings.save_states and first_states[i] is not None:
                    record["states"] = _round(first_states[i])
                handle.write(json.dumps(record) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
            bar.update(len(batch))
    bar.close()
    records = read_records(records_path)
    wanted = {s.id for s in scenes}
    records = [r for r in records if r["scene_id"] in wanted]
    metrics = compute_metrics(records)
    metrics["policy"] = policy.name
    _write_json(out_dir / "metrics.json", metrics)
    if settings.figures:
        _figures(records, out_dir, settings.figures, log, scorer.plans)
    return metrics


def _write_json(path: Path, data) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def _figures(records: list[dict], out_dir: Path, n: int, log, plan_scorer=None) -> None:
    """Best and worst scenes by reward (first attempt), drawn with their verdicts."""
    from geomjax.scene import parse_scene
    from narrowpass.viz.plot import Plan, complete_plans, save_plan_grid

    drawable = [r for r in records if r.get("verdict") is not None]
    if not drawable:
        return
    ranked = sorted(drawable, key=lambda r: (-r["verdict"]["reward"], r["scene_id"]))
    for name, chosen in (("best", ranked[:n]), ("worst", ranked[::-1][:n])):
        plans = [Plan(scene=parse_scene(r["scene"]),
                      waypoints=None if r.get("waypoints") is None else np.asarray(r["waypoints"]),
                      states=None if r.get("states") is None else np.asarray(r["states"]),
                      verdict=r["verdict"] if r.get("states") is not None else None,
                      label=f"{r['policy']} {r['scene_id']}")
                 for r in chosen]
        try:
            plans = complete_plans(plans, scorer=plan_scorer)
            path = save_plan_grid(plans, out_dir / f"{name}.png", columns=min(3, len(plans)))
            log(f"figure: {path}")
        except Exception as err:  # noqa: BLE001 - a figure must not lose an evaluation
            log(f"figure {name} skipped: {err}")


def write_table(root: Path) -> Path:
    """``root/table.md`` from every ``root/*/metrics.json`` (one row per policy)."""
    rows = {}
    for path in sorted(root.glob("*/metrics.json")):
        rows[path.parent.name] = json.loads(path.read_text())
    table = root / "table.md"
    tmp = table.with_suffix(".md.tmp")
    tmp.write_text(markdown_table(rows))
    tmp.replace(table)
    return table


