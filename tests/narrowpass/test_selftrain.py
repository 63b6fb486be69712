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


def test_mixed_data_repeats_found_plans_and_caps_the_replay(tmp_path):
    _write(tmp_path / "found.jsonl", [{"k": "f0"}, {"k": "f1"}])
    _write(tmp_path / "demos.jsonl", [{"k": f"d{i}"} for i in range(5)])
    dest = tmp_path / "mix.jsonl"
    assert selftrain_mod.mixed_data(tmp_path / "found.jsonl", tmp_path / "demos.jsonl", 3, dest, repeat=2) == 3
    assert [json.loads(ln)["k"] for ln in dest.read_text().splitlines()] == ["f0", "f1", "f0", "f1", "d0", "d1", "d2"]
    assert selftrain_mod.mixed_data(None, tmp_path / "demos.jsonl", None, dest) == 5
    assert [json.loads(ln)["k"] for ln in dest.read_text().splitlines()] == [f"d{i}" for i in range(5)]


def test_replay_trains_beside_the_found_plans_and_the_control_on_the_replay_alone(setup, monkeypatch):
    tmp_path, args, ran = setup

    def planted(search_dir, dest):
        scenes = [json.loads(line) for line in (search_dir.parent / "scenes.jsonl").read_text().splitlines()]
        _write(dest, [{"scene": r["scene"], "waypoints": SFT_DEMO} for r in scenes])
        return len(scenes)

    monkeypatch.setattr(selftrain_mod, "found_plans", planted)
    _write(tmp_path / "demos.jsonl", [{"scene": sft_scene(20 + i), "waypoints": SFT_DEMO} for i in range(2)])
    selftrain_mod.cmd_selftrain([*args, "rounds=1", f"replay={tmp_path / 'demos.jsonl'}", "found_repeat=2",
                                 "replay_control=true", "canonical=true", "canonical_x=exact",
                                 "canonical_turns=split"])
    report = json.loads((tmp_path / "st" / "selftrain.json").read_text())
    (only,) = report["rounds"]
    assert only["replayed"] == 2 and only["val"]["n"] == 1 and only["val_replay_only"]["n"] == 1
    round_dir = tmp_path / "st" / "round-1"
    # the found plan went through `narrowpass augment canonical=true`, twice into the round's data
    (canon,) = (round_dir / "canon" / "train.jsonl").read_text().splitlines()
    assert sum(only["canonical_openings"].values()) == len(sft_scene(0)["openings"])
    assert (round_dir / "train.jsonl").read_text().splitlines()[:2] == [canon, canon]
    (aug,) = [a for a in ran if a[0] == "augment"]
    assert {"canonical=true", "canonical_x=exact", "canonical_turns=split"} <= set(aug)
    assert len((round_dir / "train.jsonl").read_text().splitlines()) == 2 * 1 + 2
    assert len((round_dir / "replay.jsonl").read_text().splitlines()) == 2
    sfts = [a for a in ran if a[0] == "sft"]
    assert [next(x for x in a if x.startswith("data=")) for a in sfts] == [
        f"data={round_dir / 'replay.jsonl'}", f"data={round_dir / 'train.jsonl'}"]
    assert all(f"sft.init_adapter={tmp_path / 'start'}" in a for a in sfts)
    assert (round_dir / "sft-replay" / "adapter" / "adapter_config.json").is_file()


def test_bad_replay_settings_are_named(tmp_path):
    (tmp_path / "d.jsonl").write_text("")
    save_random_b_adapter(tiny_model_cfg(), tmp_path / "a")
    base = [f"data={tmp_path / 'd.jsonl'}", f"adapter={tmp_path / 'a'}", f"out={tmp_path / 'o'}"]
    with pytest.raises(UsageError, match="replay=.*no such file"):
        selftrain_mod.cmd_selftrain([*base, f"replay={tmp_path / 'none.jsonl'}"])
    with pytest.raises(UsageError, match="replay_control=true needs replay"):
        selftrain_mod.cmd_selftrain([*base, "replay_control=true"])
    with pytest.raises(UsageError, match="found_repeat=0"):
        selftrain_mod.cmd_selftrain([*base, "found_repeat=0"])
    with pytest.raises(UsageError, match="replay_limit=0"):
        selftrain_mod.cmd_selftrain([*base, f"replay={tmp_path / 'd.jsonl'}", "replay_limit=0"])
    with pytest.raises(UsageError, match="canonical_x='middle'"):
        selftrain_mod.cmd_selftrain([*base, "canonical_x=middle"])
    with pytest.raises(UsageError, match="canonical_turns='both'"):
        selftrain_mod.cmd_selftrain([*base, "canonical_turns=both"])
    assert not (tmp_path / "o").exists()  # nothing written before the settings are checked
