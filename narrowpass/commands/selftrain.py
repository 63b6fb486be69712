"""``narrowpass selftrain``: self-training on the plans verifier-guided decoding finds.

Guided decoding turns a weak per-opening policy into some solved training scenes; those plans
(every one verified feasible) are SFT data for the next round, so the policy learns from its
own search instead of from the expert (expert iteration, rejection-sampling fine-tuning).
Round N (``conf/selftrain_cmd.yaml``):

1. the N-th slice of the training scenes, ``scenes_per_round`` of them (fresh scenes each round);
2. ``narrowpass eval decoding=guided`` of the current adapter on them;
3. the feasible answers as demonstrations (``round-N/found.jsonl``: scene and waypoints);
4. ``narrowpass sft sft.init_adapter=<current>`` on them: the next adapter;
5. plain decoding of it on the validation scenes (``eval/round-N``), beside the start (``eval/start``).

A round that finds nothing ends the loop (there is nothing to train on), and says so.
``selftrain.json`` has, per round: scenes searched, plans found, blocks and tokens sampled,
and the plain-decoding validation success with its Wilson interval. Resumable as the
pipeline: finished command lines are skipped (``OUT/stages.json``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from geomjax.errors import UsageError
from narrowpass.commands.pipeline import resolve_engine_name, run_step
from narrowpass.commands.stages import Stage, StageLog, run_stages


def _slice(data: Path, start: int, n: int, dest: Path) -> int:
    lines = [ln for ln in data.read_text().splitlines() if ln.strip()]
    chosen = lines[start:start + n]
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text("".join(ln + "\n" for ln in chosen))
    return len(chosen)


def found_plans(search_dir: Path, dest: Path) -> int:
    """The feasible answers of a guided search as demonstration records; their count."""
    from narrowpass.eval.harness import read_records

    records = read_records(search_dir / "scenes.jsonl")
    kept = [{"scene": r["scene"], "waypoints": r["waypoints"], "found_by": "guided"}
            for r in records if (r.get("verdict") or {}).get("feasible") and r.get("waypoints")]
    dest.write_text("".join(json.dumps(r) + "\n" for r in kept))
    return len(kept)


def lora_overrides(adapter: Path) -> list[str]:
    """The ``sft.*`` LoRA shape of ``adapter`` (rank, alpha, targets, top layers), so that
    ``sft.init_adapter`` continues it whatever preset the round trains with."""
    cfg = json.loads((adapter / "adapter_config.json").read_text())
    targets = cfg.get("target_modules") or []
    targets = sorted(targets) if isinstance(targets, (list, set, tuple)) else [targets]
    layers = cfg.get("layers_to_transform")
    out = [f"sft.lora_r={int(cfg['r'])}", f"sft.lora_alpha={float(cfg['lora_alpha'])}",
           f"sft.target_modules=[{','.join(targets)}]"]
    out.append(f"sft.lora_layers={len(layers)}" if layers else "sft.lora_layers=null")
    return out


def _summary(folder: Path) -> dict | None:
    path = folder / "metrics.json"
    if not path.is_file():
        return None
    entry = json.loads(path.read_text())["by_split"]["all"]
    return {k: entry.get(k) for k in ("n", "parse_pct", "success_pct", "success_ci95", "opening_pass_pct",
                                      "reward_mean", "tokens_per_scene", "blocks_per_scene", "seconds_per_scene")}


def cmd_selftrain(overrides) -> Path:
    """Self-training rounds: guided search on training scenes, SFT on what it found, evaluation."""
    from narrowpass.compose import compose

    cfg = compose("selftrain_cmd", overrides)
    out, data, start_adapter = Path(cfg.out), Path(str(cfg.data)), Path(str(cfg.adapter))
    if not data.is_file():
        raise UsageError(f"data={data}: no such file")
    if not (start_adapter / "adapter_config.json").is_file():
        raise UsageError(f"adapter={start_adapter}: not a LoRA adapter folder (no adapter_config.json)")
    for key in ("rounds", "scenes_per_round", "guided_budget", "sft_epochs"):
        if int(cfg[key]) < 1:
            raise UsageError(f"{key}={cfg[key]}: must be at least 1")
    engine = resolve_engine_name(str(cfg.llm_engine))
    model = [str(o) for o in cfg.model_overrides]
    prompt = [f"prompt={cfg.llm_prompt}"] if cfg.llm_prompt else []
    llm = ["policy=llm", *prompt, *model, f"engine={engine}", f"eval.threads={int(cfg.threads)}",
           "eval.figures=0"]
    out.mkdir(parents=True, exist_ok=True)
    log = StageLog(out / "stages.json")
    report: dict[str, Any] = {"config": {k: (list(v) if not isinstance(v, (str, int, float, bool, type(None)))
                                             else v) for k, v in cfg.items() if k != "hydra"},
                              "rounds": []}

    def evaluate(adapter: Path, label: str) -> list[list[str]]:
        if not cfg.val:
            return []
        return [["eval", *llm, f"model.adapter={adapter}", f"scenes={cfg.val}", f"out={out / 'eval'}",
                 f"eval.label={label}"]]

    def write_report() -> None:
        report["start"] = _summary(out / "eval" / "start")
        (out / "selftrain.json").write_text(json.dumps(report, indent=1) + "\n")

    run_stages([Stage("start", evaluate(start_adapter, "start"))], log, run_step, job="selftrain")
    adapter = start_adapter
    n_per = int(cfg.scenes_per_round)
    for rnd in range(1, int(cfg.rounds) + 1):
        folder = out / f"round-{rnd}"
        scenes = folder / "scenes.jsonl"
        count = _slice(data, (rnd - 1) * n_per, n_per, scenes)
        if count == 0:
            print(f"selftrain: {data} has no scenes left for round {rnd} ({(rnd - 1) * n_per} used)", flush=True)
            break
        search = [["eval", *llm, f"model.adapter={adapter}", "decoding=guided",
                   f"decoding.budget={int(cfg.guided_budget)}", *map(str, cfg.guided_overrides),
                   f"scenes={scenes}", f"out={folder}", "eval.label=search"]]
        run_stages([Stage(f"round {rnd}: guided search", search)], log, run_step, job="selftrain")
        found = found_plans(folder / "search", folder / "found.jsonl")
        entry = {"round": rnd, "adapter_in": str(adapter), "scenes": count, "found": found,
                 "search": _summary(folder / "search")}
        report["rounds"].append(entry)
        print(f"selftrain: round {rnd}: guided decoding solved {found} of {count} training scenes", flush=True)
        if found == 0:
            entry["stopped"] = "nothing found: no data to train on"
            write_report()
            break
        sft_dir = folder / "sft"
        train = [["sft", f"data={folder / 'found.jsonl'}", f"out={sft_dir}", f"sft={cfg.sft_preset}", *prompt,
                  *model, f"sft.epochs={int(cfg.sft_epochs)}", f"sft.init_adapter={adapter}", "sft.limit=null",
                  *lora_overrides(adapter), "resume=true", *map(str, cfg.sft_overrides)]]
        run_stages([Stage(f"round {rnd}: SFT on found plans", train + evaluate(sft_dir / "adapter", f"round-{rnd}"))],
                   log, run_step, job="selftrain")
        adapter = sft_dir / "adapter"
        entry["adapter_out"] = str(adapter)
        entry["val"] = _summary(out / "eval" / f"round-{rnd}")
        write_report()
    write_report()
    print(json.dumps({"start": report.get("start"), "rounds": [
        {k: r.get(k) for k in ("round", "scenes", "found", "val")} for r in report["rounds"]]}, indent=1))
    return out / "selftrain.json"
