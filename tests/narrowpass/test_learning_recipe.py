"""The learning recipe (``narrowpass pipeline``): its stages, resuming, the adapter exports
and the report. One tiny end-to-end run (tiny model, shipped data slices, in-process steps)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from support import save_random_b_adapter, tiny_model_cfg

from geomjax.config import conf_path
from geomjax.errors import UsageError
from narrowpass.commands import pipeline as pipeline_mod
from narrowpass.commands.stages import Stage, StageLog, run_stages
from narrowpass.compose import compose
from narrowpass.eval.learning import build_report, curve_points, targets
from narrowpass.eval.metrics import compute_metrics

SHIPPED = conf_path("demo_data")


def make_data(out: Path, n_train=4, n_val=2, n_id=2, n_ood=2) -> None:
    """The recipe's three data sets from the shipped demo data, with manifests that say what
    ``narrowpass demos`` would have been asked (so the data stage keeps them)."""
    def lines(name, start, stop):
        return "".join((SHIPPED / name).read_text().splitlines(keepends=True)[start:stop])

    sets = {"train": ({"train.jsonl": lines("demo_train.jsonl", 0, n_train)},
                      {"train": n_train, "eval_id": 0, "eval_ood": 0}, {"train": 1000}),
            "val": ({"eval_id.jsonl": lines("demo_eval_id.jsonl", 10, 10 + n_val)},
                    {"train": 0, "eval_id": n_val, "eval_ood": 0}, {"eval_id": 4000}),
            "eval": ({"eval_id.jsonl": lines("demo_eval_id.jsonl", 0, n_id),
                      "eval_ood.jsonl": lines("demo_eval_ood.jsonl", 0, n_ood)},
                     {"train": 0, "eval_id": n_id, "eval_ood": n_ood}, {"eval_id": 2000, "eval_ood": 3000})}
    for name, (files, counts, seeds) in sets.items():
        folder = out / "data" / name
        folder.mkdir(parents=True, exist_ok=True)
        for file, text in files.items():
            (folder / file).write_text(text)
        (folder / "manifest.json").write_text(json.dumps({"counts": counts, "seeds": seeds}))


def small(out: Path, *extra: str):
    return compose("pipeline_cmd", [f"out={out}", "n_train=4", "n_val=2", "n_eval_id=2", "n_eval_ood=2",
                                    "llm_engine=hf", *extra])


# ---- stages and resuming ------------------------------------------------------------------

def test_finished_command_lines_are_skipped_and_python_steps_rerun(tmp_path):
    ran, called = [], []
    stages = [Stage("a", [["x", "1"], lambda: called.append(1), ["x", "2"]]), Stage("b", [["y"]])]
    log = StageLog(tmp_path / "stages.json")
    run_stages(stages, log, ran.append, job="t")
    assert ran == [["x", "1"], ["x", "2"], ["y"]] and called == [1]
    ran.clear()
    run_stages(stages, StageLog(tmp_path / "stages.json"), ran.append, job="t")
    assert ran == [] and called == [1, 1]
    # a changed command line is a new step: it runs
    stages[1].steps[0] = ["y", "changed"]
    run_stages(stages, StageLog(tmp_path / "stages.json"), ran.append, job="t")
    assert ran == [["y", "changed"]]


def test_a_kill_midway_keeps_the_finished_steps(tmp_path):
    ran = []

    def runner(argv):
        if argv == ["boom"]:
            raise KeyboardInterrupt
        ran.append(argv)

    stages = [Stage("a", [["one"], ["boom"], ["three"]])]
    with pytest.raises(KeyboardInterrupt):
        run_stages(stages, StageLog(tmp_path / "s.json"), runner, job="t")
    record = json.loads((tmp_path / "s.json").read_text())
    assert list(record["steps"]) == ["a#0"] and record["stages"]["a"]["finished"] is False
    stages[0].steps[1] = ["two"]  # the step works now: the rest continues, "one" is not rerun
    run_stages(stages, StageLog(tmp_path / "s.json"), runner, job="t")
    assert ran == [["one"], ["two"], ["three"]]
    assert json.loads((tmp_path / "s.json").read_text())["stages"]["a"]["finished"] is True
    # a later run with another command line that stops midway: the stage is unfinished again
    stages[0].steps[2] = ["boom"]
    with pytest.raises(KeyboardInterrupt):
        run_stages(stages, StageLog(tmp_path / "s.json"), runner, job="t")
    assert json.loads((tmp_path / "s.json").read_text())["stages"]["a"]["finished"] is False


def test_a_broken_stage_record_is_a_clear_error(tmp_path):
    (tmp_path / "s.json").write_text("{not json")
    with pytest.raises(UsageError, match="s.json: not JSON"):
        StageLog(tmp_path / "s.json")
    (tmp_path / "s.json").write_text("[]")
    with pytest.raises(UsageError, match="not a stage record"):
        StageLog(tmp_path / "s.json")


def test_stages_say_the_recipe(tmp_path):
    make_data(tmp_path)
    stages, adapters = pipeline_mod.pipeline_stages(small(tmp_path, "grpo_steps=10", "grpo_eval_every=4"))
    names = [s.name for s in stages]
    assert names == ["data", "planners and heuristics", "base model", "LoRA SFT", "failure-driven SFT",
                     "GRPO", "pass@k"]
    assert stages[0].commands == []  # every set's manifest matches: nothing to build
    assert list(adapters) == ["sft", "fd-sft", "grpo"]
    commands = [c for s in stages for c in s.commands]
    models = [c for c in commands if c[0] in ("sft", "grpo") or "policy=llm" in c]
    assert models and all("prompt=compact" in c for c in models)  # one prompt for every model step
    assert all("resume=true" in c for c in commands if c[0] in ("sft", "grpo"))
    fd = next(c for c in commands if c[0] == "sft" and "sft.failure_notes=true" in c)
    assert f"sft.branch_from={tmp_path / 'runs' / 'sft'}" in fd and "sft.branch_epoch=2" in fd
    assert "sft.notes_feasible=false" not in fd
    grpo = next(c for c in commands if c[0] == "grpo")
    assert f"adapter={tmp_path / 'runs' / 'fd-sft' / 'adapter'}" in grpo
    assert "grpo.checkpoint_every=4" in grpo and "grpo.checkpoint_keep=3" in grpo
    curve = [c for c in commands if any(a.startswith("eval.label=grpo@") for a in c)]
    assert [next(a for a in c if a.startswith("eval.label=")) for c in curve] == ["eval.label=grpo@4",
                                                                                  "eval.label=grpo@8"]
    # rows on held-out and validation scenes, baselines included
    held = [c for c in commands if f"scenes={tmp_path / 'data' / 'eval' / 'eval_all.jsonl'}" in c]
    val = [c for c in commands if f"scenes={tmp_path / 'data' / 'val' / 'eval_id.jsonl'}" in c]
    assert len(held) == len(val) == 5 + 4
    # a set whose manifest differs is built again, with the recipe's seeds
    (tmp_path / "data" / "val" / "manifest.json").unlink()
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path))
    assert stages[0].commands == [["demos", f"out={tmp_path / 'data' / 'val'}", "n_train=0", "n_eval_id=2",
                                   "n_eval_ood=0", "seed_eval_id=4000", "jobs=2"]]


def test_stage_options(tmp_path, monkeypatch):
    make_data(tmp_path)
    stages, adapters = pipeline_mod.pipeline_stages(small(tmp_path, "failure_driven=false", "base_row=false",
                                                          "grpo_steps=0", "pass_at_k_n=0"))
    assert [s.name for s in stages] == ["data", "planners and heuristics", "LoRA SFT"]
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "curriculum_easy=3"))
    assert [s.name for s in stages][3:5] == ["SFT on easy scenes", "LoRA SFT"]
    assert ["demos", f"out={tmp_path / 'data' / 'train-easy'}", "n_train=3", "n_eval_id=0", "n_eval_ood=0",
            "seed_train=1001", "scene_ranges@scenes_id=easy", "jobs=2"] in stages[0].commands
    easy, main = stages[3].commands[0], stages[4].commands[0]
    assert f"out={tmp_path / 'runs' / 'sft-easy'}" in easy and "sft.limit=3" in easy
    assert f"sft.init_adapter={tmp_path / 'runs' / 'sft-easy' / 'adapter'}" in main
    fd = next(c for s in stages for c in s.commands if "sft.failure_notes=true" in c)
    assert not any(a.startswith("sft.init_adapter") for a in fd)  # the branch starts from the trunk
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "guided_rows=[sft,grpo]", "guided_budget=16"))
    guided = next(s for s in stages if s.name == "guided decoding").commands
    assert [next(a for a in c if a.startswith("eval.label=")) for c in guided] == [
        "eval.label=sft+guided", "eval.label=grpo+guided"]
    assert all("decoding=guided" in c and "decoding.budget=16" in c for c in guided)
    with pytest.raises(UsageError, match="guided_rows"):
        pipeline_mod.pipeline_stages(small(tmp_path, "guided_rows=[expert]"))
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "fd_notes_feasible=false"))
    fd = next(c for s in stages for c in s.commands if "sft.failure_notes=true" in c)
    assert "sft.notes_feasible=false" in fd and "sft.notes_dropout=0.5" in fd
    assert not any(a.startswith("sft.notes_pair") for a in fd)  # the default command line is unchanged
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "fd_notes_pair=true"))
    fd = next(c for s in stages for c in s.commands if "sft.failure_notes=true" in c)
    assert "sft.notes_pair=true" in fd and "sft.notes_dropout=0.0" in fd
    assert list(adapters) == ["sft"]
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "augment=[y,xy]"))
    aug = tmp_path / "data" / "train-aug"
    assert ["augment", f"data={tmp_path / 'data' / 'train' / 'train.jsonl'}", f"out={aug}", "transforms=[y,xy]",
            "limit=4"] in stages[0].commands
    sfts = [c for s in stages for c in s.commands if isinstance(c, list) and c[0] == "sft"]
    assert sfts and all(f"data={aug / 'train.jsonl'}" in c and "sft.limit=null" in c for c in sfts)  # all of it
    aug.mkdir(parents=True)
    (aug / "train.jsonl").write_text("")
    (aug / "manifest.json").write_text(json.dumps({"transforms": ["y", "xy"], "demonstrations": 4}))
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "augment=[y,xy]"))
    assert not any(isinstance(c, list) and c[0] == "augment" for c in stages[0].commands)  # built: kept
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "canonical=true"))  # not the mirrors' folder
    canon = tmp_path / "data" / "train-canon"
    assert ["augment", f"data={tmp_path / 'data' / 'train' / 'train.jsonl'}", f"out={canon}", "transforms=[]",
            "canonical=true", "canonical_x=nearest", "canonical_turns=joint", "limit=4"] in stages[0].commands
    sfts = [c for s in stages for c in s.commands if isinstance(c, list) and c[0] == "sft"]
    assert sfts and all(f"data={canon / 'train.jsonl'}" in c for c in sfts)
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "canonical=true", "canonical_x=exact"))
    exact = tmp_path / "data" / "train-canon-exact"  # its own folder: the nearest rows stay
    assert ["augment", f"data={tmp_path / 'data' / 'train' / 'train.jsonl'}", f"out={exact}", "transforms=[]",
            "canonical=true", "canonical_x=exact", "canonical_turns=joint", "limit=4"] in stages[0].commands
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "canonical=true", "canonical_x=exact",
                                                   "canonical_turns=split"))
    split = tmp_path / "data" / "train-canon-exact-split"  # its own folder again
    assert ["augment", f"data={tmp_path / 'data' / 'train' / 'train.jsonl'}", f"out={split}", "transforms=[]",
            "canonical=true", "canonical_x=exact", "canonical_turns=split", "limit=4"] in stages[0].commands
    canon.mkdir(parents=True)
    (canon / "train.jsonl").write_text("")
    (canon / "manifest.json").write_text(json.dumps({"transforms": [], "demonstrations": 4}))  # not canonical
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "canonical=true"))
    assert any(isinstance(c, list) and c[0] == "augment" for c in stages[0].commands)  # rebuilt
    (canon / "manifest.json").write_text(json.dumps({"transforms": [], "demonstrations": 4, "canonical": True}))
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "canonical=true"))
    assert not any(isinstance(c, list) and c[0] == "augment" for c in stages[0].commands)  # built: kept
    (canon / "manifest.json").write_text(json.dumps({"transforms": [], "demonstrations": 4, "canonical": True,
                                                     "canonical_x": "exact"}))
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "canonical=true"))  # other rows: rebuilt
    assert any(isinstance(c, list) and c[0] == "augment" for c in stages[0].commands)
    (canon / "manifest.json").write_text(json.dumps({"transforms": [], "demonstrations": 4, "canonical": True,
                                                     "canonical_turns": "split"}))
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "canonical=true"))  # other turns: rebuilt
    assert any(isinstance(c, list) and c[0] == "augment" for c in stages[0].commands)
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "held_out=false"))
    evals = [c for s in stages for c in s.commands if isinstance(c, list) and c[0] == "eval"]
    assert evals and all(f"scenes={tmp_path / 'data' / 'val' / 'eval_id.jsonl'}" in c for c in evals)
    passk = [c for s in stages for c in s.commands if isinstance(c, list) and c[0] == "python"]
    assert passk and all(str(tmp_path / "data" / "val" / "eval_id.jsonl") in c for c in passk)
    assert not any(c for c in evals if any(a.startswith("eval.label=grpo@") for a in c))  # no held-out curve
    with pytest.raises(UsageError, match="fd_branch_epoch=4"):
        pipeline_mod.pipeline_stages(small(tmp_path, "fd_branch_epoch=4"))
    with pytest.raises(UsageError, match="must all differ"):
        pipeline_mod.pipeline_stages(small(tmp_path, "seed_val=2000"))
    with pytest.raises(UsageError, match="n_val=0"):
        pipeline_mod.pipeline_stages(small(tmp_path, "n_val=0"))
    with pytest.raises(UsageError, match="llm_engine=gguf"):
        pipeline_mod.pipeline_stages(small(tmp_path, "llm_engine=gguf"))
    monkeypatch.setattr("lmpolicy.engines.vllm_installed", lambda: False)
    stages, _ = pipeline_mod.pipeline_stages(small(tmp_path, "llm_engine=vllm"))
    rows = [c for s in stages for c in s.commands if "policy=llm" in c]
    assert rows and all("engine=hf" in c for c in rows)


def test_overlapping_sets_are_refused(tmp_path):
    make_data(tmp_path)
    val = tmp_path / "data" / "val" / "eval_id.jsonl"
    val.write_text((tmp_path / "data" / "eval" / "eval_id.jsonl").read_text())
    pipeline_mod._mix(tmp_path / "data" / "eval")
    with pytest.raises(UsageError, match="is also in the"):
        pipeline_mod._check_disjoint({"val": val, "held-out": tmp_path / "data" / "eval" / "eval_all.jsonl"})


# ---- adapters from checkpoints, adapters in bf16 -------------------------------------------

def _lora(folder: Path):
    from peft import PeftModel

    from lmpolicy.loading import load_model

    model = PeftModel.from_pretrained(load_model(tiny_model_cfg()).model, str(folder))
    return {k: v.detach().clone() for k, v in model.named_parameters() if "lora_" in k}


def test_checkpoint_and_bf16_adapters_load_the_same_weights(tmp_path):
    from safetensors.torch import load_file, save_file

    from trainer.adapter_export import checkpoint_adapter, convert_adapter

    src = tmp_path / "sft"
    save_random_b_adapter(tiny_model_cfg(), src)
    (src / "narrowpass.json").write_text(json.dumps({"trained_by": "sft", "prompt": {"template": "x"}}))
    saved = load_file(str(src / "adapter_model.safetensors"))
    ckpt = tmp_path / "checkpoints" / "step-00000003"
    ckpt.mkdir(parents=True)  # a checkpoint: peft's in-memory names, weights moved by "training"
    moved = {k.replace(".lora_A.weight", ".lora_A.default.weight").replace(".lora_B.weight", ".lora_B.default.weight"):
             v + 0.01 for k, v in saved.items()}
    save_file(moved, str(ckpt / "trainable.safetensors"))
    (ckpt / "state.json").write_text(json.dumps({"step": 3}))
    out = checkpoint_adapter(ckpt, src, tmp_path / "step3")
    card = json.loads((out / "narrowpass.json").read_text())
    assert card["trained_by"] == "grpo" and card["prompt"] == {"template": "x"}
    assert card["exported_from"]["step"] == 3
    before, after = _lora(src), _lora(out)
    assert before.keys() == after.keys()
    assert all(torch.allclose(after[k], before[k] + 0.01) for k in before)
    half = convert_adapter(out, tmp_path / "half", "bfloat16")
    size = (half / "adapter_model.safetensors").stat().st_size
    assert size < 0.6 * (out / "adapter_model.safetensors").stat().st_size
    got = _lora(half)
    assert all(got[k].dtype == after[k].dtype for k in after)  # cast to the model's dtype on load
    assert all(torch.allclose(got[k], after[k].to(torch.bfloat16).float()) for k in after)
    assert json.loads((half / "narrowpass.json").read_text())["weights_dtype"] == "bfloat16"
    with pytest.raises(UsageError, match="not a training checkpoint"):
        checkpoint_adapter(tmp_path, src, tmp_path / "x")
    with pytest.raises(UsageError, match="not a LoRA adapter folder"):
        convert_adapter(tmp_path, tmp_path / "y")
    with pytest.raises(UsageError, match="dtype='int8'"):
        convert_adapter(src, tmp_path / "z", "int8")


# ---- the report -----------------------------------------------------------------------------

def _records(label: str, successes: list[bool], split: str = "id", start: int = 0) -> list[dict]:
    return [{"scene_id": f"{split}-{start + i}", "split": split, "label": label, "seconds": 1.0,
             "attempts": [{"parse_ok": True, "verdict": {"feasible": ok, "reward": 1.0 if ok else 0.2,
                                                          "violation": None if ok else "swept_collision"}}],
             "verdict": {"feasible": ok, "reward": 1.0 if ok else 0.2,
                         "violation": None if ok else "swept_collision"}}
            for i, ok in enumerate(successes)]


def _write_row(root: Path, label: str, records: list[dict]) -> None:
    (root / label).mkdir(parents=True, exist_ok=True)
    (root / label / "scenes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (root / label / "metrics.json").write_text(json.dumps(compute_metrics(records)))


def test_targets_count_a_gain_only_outside_the_intervals(tmp_path):
    rows = {"sft": [True] * 5 + [False] * 95, "fd-sft": [True] * 8 + [False] * 92,
            "grpo": [True] * 40 + [False] * 60, "opening_best_heading": [True] * 10 + [False] * 90}
    for label, succ in rows.items():
        _write_row(tmp_path / "eval", label, _records(label, succ))
    from narrowpass.eval.learning import read_rows

    got = targets(read_rows(tmp_path / "eval"))
    assert got["rise_outside_intervals"] == {"sft -> fd-sft": False, "fd-sft -> grpo": True}
    assert got["every_stage_rises"] is False and got["final"] == "grpo"
    assert got["final_minus_opening_best_heading_points"] == pytest.approx(30.0)
    assert got["beats_opening_best_heading_by_10"] is True and got["moonshot_30pct_id"] is True


def test_the_curve_uses_the_same_scenes_and_waits_for_finished_points(tmp_path):
    _write_row(tmp_path / "eval", "fd-sft", _records("fd-sft", [True, False, False, False])
               + _records("fd-sft", [True], split="ood"))
    _write_row(tmp_path / "curve", "grpo@5", _records("grpo@5", [True, True, False]))
    _write_row(tmp_path / "curve", "grpo@10", _records("grpo@10", [True]))  # still running: no point
    _write_row(tmp_path / "eval", "grpo", _records("grpo", [True, True, True, False]))
    points = curve_points(tmp_path / "eval", tmp_path / "curve", [5, 10], 3, 15)
    assert [(p["step"], p["n"], p["success_pct"]) for p in points] == [
        (0, 3, pytest.approx(100 / 3)), (5, 3, pytest.approx(200 / 3)), (15, 3, 100.0)]
    assert all(p["success_ci95"][0] <= p["success_pct"] <= p["success_ci95"][1] for p in points)


def test_a_partial_report_says_what_is_missing(tmp_path):
    _write_row(tmp_path / "eval", "straight", _records("straight", [False, False]))
    (tmp_path / "stages.json").write_text(json.dumps({"steps": {}, "stages": {
        "data": {"seconds": 10.0, "finished": True}, "planners and heuristics": {"seconds": 5.0,
                                                                               "finished": False}}}))
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(small(tmp_path), resolve=True)
    report = build_report(tmp_path, cfg, ["data", "planners and heuristics", "LoRA SFT"], [])
    assert report["complete"] is False and report["seconds_total"] == 15.0
    assert report["held_out"]["straight"]["id"]["success_pct"] == 0.0
    assert report["grpo_steps"] == [] and report["pass_at_k"] == {}
    # the stage writing the report counts as finished (the ship stage writes the card's table)
    stages = ["data", "planners and heuristics"]
    assert build_report(tmp_path, cfg, stages, [], writing=("planners and heuristics",))["complete"] is True
    from narrowpass.eval.learning import write_report

    write_report(tmp_path, cfg, stages, [])
    assert (tmp_path / "table.md").read_text().startswith("# Learning recipe (partial: planners and heuristics to go)")
    write_report(tmp_path, cfg, stages, [], writing=("planners and heuristics",))
    assert (tmp_path / "table.md").read_text().startswith("# Learning recipe (complete)")


def test_a_lever_screen_s_table_says_its_scenes_and_data(tmp_path):
    from omegaconf import OmegaConf

    from narrowpass.eval.learning import write_report

    _write_row(tmp_path / "eval-val", "straight", _records("straight", [False, True]))
    cfg = OmegaConf.to_container(small(tmp_path, "held_out=false", "canonical=true", "augment=[y]"), resolve=True)
    write_report(tmp_path, cfg, ["data"], [])
    table = (tmp_path / "table.md").read_text()
    assert "Validation scenes: 2 ID (seed 4000); 4 training demonstrations + verified mirrors (y), canonical rows" \
        in table
    assert "Held-out scenes" not in table and "not in a lever screen" in table and "target >= 10" not in table


def test_a_guided_row_is_set_beside_sampling_at_the_same_tokens():
    from narrowpass.eval.learning import guided_comparison, pass_at_tokens
    from narrowpass.eval.metrics import pass_at_k

    passk = {"n": 16, "tokens_per_sample": 50.0, "per_scene": [{"successes": 0}, {"successes": 2}, {"successes": 16}]}
    at4 = np.mean([pass_at_k(16, s, 4) for s in (0, 2, 16)])
    assert pass_at_tokens(passk, 200.0) == {"k": 4.0, "pass_pct": pytest.approx(100 * at4, abs=0.01), "scenes": 3}
    at5 = np.mean([pass_at_k(16, s, 5) for s in (0, 2, 16)])
    assert pass_at_tokens(passk, 225.0)["pass_pct"] == pytest.approx(100 * (at4 + at5) / 2, abs=0.01)
    assert pass_at_tokens(passk, 5000.0)["pass_pct"] is None  # k = 100 > 16 samples: not measured
    held = {"sft": {"id": {"success_pct": 0.0}},
            "sft+guided": {"id": {"success_pct": 12.0, "success_ci95": [4.0, 30.0], "n": 25,
                                  "tokens_per_scene": 200.0, "blocks_per_scene": 20.0, "seconds_per_scene": 9.0}}}
    got = guided_comparison(held, {"sft": passk})
    assert list(got) == ["sft+guided"] and got["sft+guided"]["plain_success_pct"] == 0.0
    assert got["sft+guided"]["sampling_at_equal_tokens"]["k"] == 4.0


def test_a_shipped_adapter_is_replaced_only_by_a_better_one(tmp_path):
    from narrowpass.eval.ship import best_row, ship

    adapters = {}
    for label in ("sft", "grpo"):
        save_random_b_adapter(tiny_model_cfg(), tmp_path / label)
        adapters[label] = tmp_path / label

    def report(sft, grpo):
        val = {label: {"n": 40, "success_pct": v, "reward_mean": 0.1, "success_ci95": [0, 1], "parse_pct": 100.0}
               for label, v in (("sft", sft), ("grpo", grpo))}
        return {"validation": {**val, "opening_best_heading": {"n": 40, "success_pct": 99.0, "reward_mean": 1.0}},
                "held_out": {}, "config": {"n_val": 40, "seed_val": 4000}}

    assert best_row(report(5.0, 10.0), adapters) == "grpo"  # heuristics are not candidates
    dest = tmp_path / "models" / "np"
    assert ship(report(5.0, 10.0), adapters, dest, "table", "cmd") == dest
    assert json.loads((dest / "shipped.json").read_text())["row"] == "grpo"
    assert ship(report(7.5, 2.5), adapters, dest, "table", "cmd") is None  # 7.5 < 10: kept
    assert ship(report(12.5, 2.5), adapters, dest, "table", "cmd") == dest
    assert json.loads((dest / "shipped.json").read_text())["row"] == "sft"
    other = report(1.0, 0.0)
    other["config"]["seed_val"] = 5000  # other validation scenes: not comparable, so it is written
    assert ship(other, adapters, dest, "table", "cmd") == dest
    card = (dest / "README.md").read_text()
    assert "decoding=guided" in card and "not measured" in card and "canonical" not in card
    canon = report(50.0, 0.0)
    canon["config"].update(canonical=True, guided_budget=64)
    canon["held_out"] = {"sft": {"id": {"n": 100, "success_pct": 3.0, "success_ci95": [1.0, 8.5], "parse_pct": 99.0}},
                         "sft+guided": {"id": {"n": 100, "success_pct": 41.0, "success_ci95": [31.9, 50.8],
                                               "parse_pct": 100.0}}}
    assert ship(canon, adapters, dest, "table", "cmd") == dest
    card = (dest / "README.md").read_text()
    assert "rewritten into canonical rows" in card and "(budget 64 sampled blocks a scene):\n  41.0% [31.9, 50.8]" in card
    assert "canonical_x=exact" not in card
    assert json.loads((dest / "shipped.json").read_text())["guided"]["id"]["success_pct"] == 41.0
    exact = report(60.0, 0.0)
    exact["config"].update(canonical=True, canonical_x="exact")
    assert ship(exact, adapters, dest, "table", "cmd") == dest
    assert "`canonical_x=exact`: every anchored row at its anchor x" in (dest / "README.md").read_text()
    assert "canonical_turns=split" not in (dest / "README.md").read_text()
    split = report(70.0, 0.0)
    split["config"].update(canonical=True, canonical_x="exact", canonical_turns="split")
    assert ship(split, adapters, dest, "table", "cmd") == dest
    assert "`canonical_turns=split`: each turn half on the passage" in (dest / "README.md").read_text()


# ---- the certificate row ---------------------------------------------------------------------

def test_certificate_policy_answers_the_stored_plan():
    from geomjax.scene import parse_scene
    from narrowpass.eval.policies import make_policy

    record = json.loads((SHIPPED / "demo_eval_id.jsonl").read_text().splitlines()[0])
    scene = parse_scene(record["scene"])
    policy = make_policy("certificate", {})
    (out,) = policy.answer([scene], [None])
    np.testing.assert_allclose(out.waypoints, scene.certificate["waypoints"])
    bare = scene.model_copy(update={"certificate": None})
    (none,) = policy.answer([bare], [None])
    assert none.waypoints is None and "carries none" in none.reason


# ---- one tiny run, end to end, then again -----------------------------------------------------

def test_tiny_recipe_runs_end_to_end_and_a_second_run_does_nothing(tmp_path, monkeypatch):
    from narrowpass.commands.stages import run_in_process
    from narrowpass.eval import pass_at_k

    ran = []

    def in_process(argv):  # the same command lines, without a process start-up each
        ran.append(argv)
        if argv[0] == "python":
            assert pass_at_k.main(argv[3:]) == 0
        else:
            run_in_process(argv)

    monkeypatch.setattr(pipeline_mod, "run_step", in_process)
    make_data(tmp_path, n_train=2, n_val=1, n_id=1, n_ood=1)
    args = [f"out={tmp_path}", "n_train=2", "n_val=1", "n_eval_id=1", "n_eval_ood=1", "llm_engine=hf",
            "model_overrides=['model=tiny']", "planners=[certificate]", "base_row=false",
            "sft_preset=default", "sft_epochs=1", "failure_driven=false",
            "sft_overrides=['sft.batch_size=2','sft.progress=false']", "grpo_steps=2", "grpo_eval_every=1",
            "grpo_overrides=['rollout.num_workers=0','grpo.group_size=2','grpo.prompts_per_step=1',"
            "'grpo.max_new_tokens=8','grpo.progress=false']",
            "pass_at_k_n=2", "pass_at_k_k=[1,2]", "pass_at_k_scenes=1", "pass_at_k_rows=[grpo]", "curve_scenes=1", "figures=0",
            f"report_copy={tmp_path / 'copy' / 'learning.json'}", f"ship_to={tmp_path / 'models' / 'np'}"]
    pipeline_mod.cmd_pipeline(args)
    report = json.loads((tmp_path / "learning.json").read_text())
    assert report["complete"] is True
    assert set(report["held_out"]) == {"sft", "grpo", "certificate"}
    assert report["held_out"]["certificate"]["id"]["success_pct"] == 100.0
    assert [p["step"] for p in report["grpo_held_out_curve"]] == [0, 1, 2]
    assert [s["step"] for s in report["grpo_steps"]] == [1, 2]
    assert set(report["pass_at_k"]) == {"grpo"}  # pass_at_k_rows
    assert (tmp_path / "learning.png").is_file() and "## Held-out" in (tmp_path / "table.md").read_text()
    assert json.loads((tmp_path / "copy" / "learning.json").read_text()) == report
    shipped = json.loads((tmp_path / "models" / "np" / "shipped.json").read_text())
    assert shipped["row"] in ("sft", "grpo") and shipped["validation_scenes"] == {"n_val": 1, "seed_val": 4000}
    assert "narrowpass eval policy=llm model.adapter=models/np" in (tmp_path / "models" / "np" / "README.md").read_text()
    assert "# Learning recipe (complete)" in (tmp_path / "models" / "np" / "README.md").read_text()
    first = len(ran)
    written = (tmp_path / "models" / "np" / "shipped.json").stat().st_mtime_ns
    pipeline_mod.cmd_pipeline(args)
    assert len(ran) == first  # everything finished: nothing runs again
    assert (tmp_path / "models" / "np" / "shipped.json").stat().st_mtime_ns == written  # as good: kept


def test_a_step_runs_as_its_own_process_and_a_failure_names_it(tmp_path):
    from narrowpass.commands.stages import run_subprocess

    marker = tmp_path / "ran"
    run_subprocess(["python", "-c", f"open({str(marker)!r}, 'w').write('x')"])
    assert marker.read_text() == "x"
    with pytest.raises(UsageError, match=r"exit status 3\): python -c"):
        run_subprocess(["python", "-c", "raise SystemExit(3)"])
    with pytest.raises(UsageError, match=r"narrowpass nosuchcommand"):
        run_subprocess(["nosuchcommand"])
