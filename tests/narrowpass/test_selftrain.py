"""``narrowpass selftrain``: guided search on training scenes, SFT on what it found."""

from __future__ import annotations

import json

import pytest
from support import SFT_DEMO, save_random_b_adapter, sft_scene, tiny_model_cfg

from geomjax.errors import UsageError
from narrowpass.commands import selftrain as selftrain_mod


def _write(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def test_found_plans_keep_only_verified_feasible_answers(tmp_path):
    scene = sft_scene(0)
    records = [{"scene_id": "a", "scene": scene, "waypoints": SFT_DEMO, "verdict": {"feasible": True}},
               {"scene_id": "b", "scene": scene, "waypoints": SFT_DEMO, "verdict": {"feasible": False}},
               {"scene_id": "c", "scene": scene, "waypoints": None, "verdict": None}]
    (tmp_path / "search").mkdir()
    _write(tmp_path / "search" / "scenes.jsonl", records)
    assert selftrain_mod.found_plans(tmp_path / "search", tmp_path / "found.jsonl") == 1
    (kept,) = [json.loads(line) for line in (tmp_path / "found.jsonl").read_text().splitlines()]
    assert kept["waypoints"] == SFT_DEMO and kept["scene"] == scene


@pytest.fixture
def setup(tmp_path, monkeypatch):
    from narrowpass.commands.stages import run_in_process

    ran = []

    def in_process(argv):
        ran.append(argv)
        run_in_process(argv)

    monkeypatch.setattr(selftrain_mod, "run_step", in_process)
    _write(tmp_path / "train.jsonl", [{"scene": sft_scene(i), "waypoints": SFT_DEMO} for i in range(3)])
    _write(tmp_path / "val.jsonl", [sft_scene(9)])
    save_random_b_adapter(tiny_model_cfg(), tmp_path / "start")
    args = [f"data={tmp_path / 'train.jsonl'}", f"adapter={tmp_path / 'start'}", f"out={tmp_path / 'st'}",
            f"val={tmp_path / 'val.jsonl'}", "scenes_per_round=1", "guided_budget=2", "llm_engine=hf",
            "llm_prompt=null", "model_overrides=['model=tiny']", "sft_preset=default", "sft_epochs=1",
            "guided_overrides=['decoding.n=1','decoding.beam=1','generation.max_new_tokens=auto','generation.tokens_per_row=6',"
            "'generation.margin_tokens=2']", "sft_overrides=['sft.progress=false']"]
    return tmp_path, args, ran


def test_a_round_that_finds_nothing_ends_the_loop_and_says_so(setup):
    tmp_path, args, ran = setup
    selftrain_mod.cmd_selftrain([*args, "rounds=2"])  # the random tiny model solves nothing
    report = json.loads((tmp_path / "st" / "selftrain.json").read_text())
    (only,) = report["rounds"]
    assert only["found"] == 0 and "nothing found" in only["stopped"] and report["start"]["n"] == 1
    assert not any(a[0] == "sft" for a in ran)
    searches = [a for a in ran if "decoding=guided" in a]
    assert len(searches) == 1 and "decoding.budget=2" in searches[0]


def test_found_plans_train_the_next_adapter_round_after_round(setup, monkeypatch):
    tmp_path, args, ran = setup

    def planted(search_dir, dest):  # the search "found" the demonstration of its scene
        scenes = [json.loads(line) for line in (search_dir.parent / "scenes.jsonl").read_text().splitlines()]
        _write(dest, [{"scene": r["scene"], "waypoints": SFT_DEMO} for r in scenes])
        return len(scenes)

    monkeypatch.setattr(selftrain_mod, "found_plans", planted)
    selftrain_mod.cmd_selftrain([*args, "rounds=2"])
    report = json.loads((tmp_path / "st" / "selftrain.json").read_text())
    assert [r["found"] for r in report["rounds"]] == [1, 1]
    sfts = [a for a in ran if a[0] == "sft"]
    assert f"sft.init_adapter={tmp_path / 'start'}" in sfts[0]
    assert f"sft.init_adapter={tmp_path / 'st' / 'round-1' / 'sft' / 'adapter'}" in sfts[1]
    assert report["rounds"][1]["val"]["n"] == 1
    # round 2 searched the second slice of the training scenes
    second = json.loads((tmp_path / "st" / "round-2" / "scenes.jsonl").read_text())
    assert second["scene"]["id"] == "t-1"
    before = len(ran)
    selftrain_mod.cmd_selftrain([*args, "rounds=2"])  # again: every command line is done
    assert len(ran) == before


def test_bad_input_is_named(tmp_path):
    with pytest.raises(UsageError, match="data=.*no such file"):
        selftrain_mod.cmd_selftrain([f"data={tmp_path / 'x.jsonl'}", f"adapter={tmp_path}"])
    (tmp_path / "d.jsonl").write_text("")
    with pytest.raises(UsageError, match="not a LoRA adapter folder"):
        selftrain_mod.cmd_selftrain([f"data={tmp_path / 'd.jsonl'}", f"adapter={tmp_path}"])
