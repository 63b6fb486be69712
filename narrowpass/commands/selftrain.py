"""``narrowpass selftrain``: self-training on the plans verifier-guided decoding finds.

Guided decoding turns a weak per-opening policy into some solved training scenes; those plans
(every one verified feasible) are SFT data for the next round, so the policy learns from its
own search instead of from the expert (expert iteration, rejection-sampling fine-tuning).
Round N (``conf/selftrain_cmd.yaml``):

1. the N-th slice of the training scenes, ``scenes_per_round`` of them (fresh scenes each round);
2. ``narrowpass eval decoding=guided`` of the current adapter on them;
3. the feasible answers as demonstrations (``round-N/found.jsonl``: scene and waypoints);
4. ``narrowpass sft sft.init_adapter=<current>`` on them: the next adapter; with ``replay=DEMOS``
   the demonstrations are trained on beside them (``round-N/train.jsonl``);
5. plain decoding of it on the validation scenes (``eval/round-N``), beside the start (``eval/start``).

``canonical=true`` rewrites the found plans into the canonical rows first (``narrowpass augment
canonical=true transforms=[]``, ``round-N/canon``; ``canonical_x`` / ``canonical_turns`` as the
start adapter's demonstrations were written, or the found plans teach it a second row style): a
search samples its blocks at T=1, so the rows it keeps are one feasible chain among many, the blur
canonical demonstrations removed.

Why replay: the plans a search finds are the scenes the policy already nearly solves (in the
first canonical round, 18 of 24 were two-opening scenes), and SFT on them alone taught the
model six-row answers (validation parse fell from 97.5% to 75%, every miss a wrong row count).
Replaying the demonstrations keeps the answer's shape; ``replay_control=true`` trains the same
SFT on the replay alone (``round-N/sft-replay``, evaluated as ``eval/round-N-replay``) so that
what the found plans add is measured apart from what more epochs on the demonstrations add.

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
from narrowpass.data.canonical import check_modes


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


def mixed_data(found: Path | None, replay: Path | None, limit: int | None, dest: Path, repeat: int = 1) -> int:
    """``found`` ``repeat`` times (None: no found plans) plus the first ``limit`` (all when None)
    records of ``replay`` in ``dest``; the number of replayed records. Repeating the found plans
    keeps a few dozen of them from drowning among hundreds of replayed demonstrations."""
    lines = [ln for ln in found.read_text().splitlines() if ln.strip()] * repeat if found is not None else []
    replayed: list[str] = []
    if replay is not None:
        replayed = [ln for ln in replay.read_text().splitlines() if ln.strip()]
        replayed = replayed[:limit] if limit is not None else replayed
    dest.write_text("".join(ln + "\n" for ln in [*lines, *replayed]))
    return len(replayed)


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
    replay = Path(str(cfg.replay)) if cfg.replay else None
    if replay is not None and not replay.is_file():
        raise UsageError(f"replay={replay}: no such file")
    replay_limit = None if cfg.replay_limit is None else int(cfg.replay_limit)
    if replay_limit is not None and replay_limit < 1:
        raise UsageError(f"replay_limit={cfg.replay_limit}: must be at least 1 (null: all of replay)")
    if int(cfg.found_repeat) < 1:
        raise UsageError(f"found_repeat={cfg.found_repeat}: must be at least 1")
    if cfg.replay_control and replay is None:
        raise UsageError("replay_control=true needs replay=DEMOS (the control trains on the replay alone)")
    # before the ~40-min search, not when the augment rewrite after it would reject them
    check_modes(str(cfg.canonical_x), str(cfg.canonical_turns))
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
        found_file = folder / "found.jsonl"
        if cfg.canonical:  # the found plans in the canonical demonstrations' rows (where they verify)
            canon = [["augment", f"data={found_file}", f"out={folder / 'canon'}", "canonical=true", "transforms=[]",
                      f"canonical_x={cfg.canonical_x}", f"canonical_turns={cfg.canonical_turns}"]]
            run_stages([Stage(f"round {rnd}: canonical rows of the found plans", canon)], log, run_step,
                       job="selftrain")
            found_file = folder / "canon" / "train.jsonl"
            manifest = folder / "canon" / "manifest.json"
            if manifest.is_file():
                entry["canonical_openings"] = json.loads(manifest.read_text()).get("canonical_openings")
        train_data = found_file
        if replay is not None:
            train_data = folder / "train.jsonl"
            entry["replayed"] = mixed_data(found_file, replay, replay_limit, train_data,
                                           repeat=int(cfg.found_repeat))

        def sft(data_file: Path, dest: Path, start: Path = adapter) -> list[str]:
            return ["sft", f"data={data_file}", f"out={dest}", f"sft={cfg.sft_preset}", *prompt, *model,
                    f"sft.epochs={int(cfg.sft_epochs)}", f"sft.init_adapter={start}", "sft.limit=null",
                    *lora_overrides(start), "resume=true", *map(str, cfg.sft_overrides)]

        if cfg.replay_control:
            control = folder / "sft-replay"
            control_data = folder / "replay.jsonl"
            mixed_data(None, replay, replay_limit, control_data)
            run_stages([Stage(f"round {rnd}: SFT on the replay alone (control)",
                              [sft(control_data, control)] + evaluate(control / "adapter", f"round-{rnd}-replay"))],
                       log, run_step, job="selftrain")
            entry["val_replay_only"] = _summary(out / "eval" / f"round-{rnd}-replay")
        run_stages([Stage(f"round {rnd}: SFT on found plans", [sft(train_data, sft_dir)]
                          + evaluate(sft_dir / "adapter", f"round-{rnd}"))], log, run_step, job="selftrain")
        adapter = sft_dir / "adapter"
        entry["adapter_out"] = str(adapter)
        entry["val"] = _summary(out / "eval" / f"round-{rnd}")
        write_report()
    write_report()
    print(json.dumps({"start": report.get("start"), "rounds": [
        {k: r.get(k) for k in ("round", "scenes", "found", "val")} for r in report["rounds"]]}, indent=1))
    return out / "selftrain.json"
