"""The narrowpass CLI: scenes and verify end to end, and clean errors for user mistakes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from geomjax.scene import load_scenes
from geomjax.verifier import straight_line
from narrowpass.cli import main


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scenes") / "id.jsonl"
    assert main(["scenes", "split=id", "n=6", "seed=3", f"out={path}"]) == 0
    return path


def write_cases(path, scenes, bad_line=None):
    with path.open("w") as handle:
        for k, scene in enumerate(scenes):
            if k == bad_line:
                handle.write('{"scene": {"id": "x"}, "states": [[0, 0, 0]]}\n')
                continue
            states = straight_line(scene)
            if k % 2:  # a short, feasible hop at the start pose
                states = np.array([scene.start, scene.start])
            record = {"scene": scene.model_dump(mode="json"), "states": states.tolist()}
            handle.write(json.dumps(record) + "\n")


def test_scenes_cli_is_deterministic(scene_file, tmp_path):
    # scene i depends on (seed, i) alone: the first 3 of the fixture's 6, byte for byte
    again = tmp_path / "again.jsonl"
    assert main(["scenes", "split=id", "n=3", "seed=3", f"out={again}"]) == 0
    assert again.read_text().splitlines() == scene_file.read_text().splitlines()[:3]
    ood = tmp_path / "ood.jsonl"
    assert main(["scenes", "split=ood", "n=1", "seed=3", f"out={ood}"]) == 0
    assert all(s.split == "ood" for s in load_scenes(ood))


def test_verify_cli_writes_one_verdict_per_line(scene_file, tmp_path):
    scenes = load_scenes(scene_file)
    cases, out = tmp_path / "cases.jsonl", tmp_path / "verdicts.jsonl"
    write_cases(cases, scenes)
    assert main(["verify", f"input={cases}", f"output={out}", "verifier.batch_size=4"]) == 0
    verdicts = [json.loads(line) for line in out.read_text().splitlines()]
    assert [v["id"] for v in verdicts] == [s.id for s in scenes]
    for k, v in enumerate(verdicts):
        assert set(v) == {"id", "feasible", "violation", "first_fail_state", "cost", "reward"}
        if k % 2:
            assert v["feasible"] and v["violation"] is None and v["first_fail_state"] is None
            assert v["reward"] == 1.0 and v["cost"] == 0.0
        else:  # the straight line runs into a wall
            assert not v["feasible"] and v["violation"] in ("collision", "swept_collision")
            assert v["first_fail_state"] > 0 and 0.0 < v["reward"] < 1.0
    paper = tmp_path / "paper.jsonl"
    assert main(["verify", f"input={cases}", f"output={paper}", "verifier=paper", "reward.alpha=5"]) == 0
    assert len(paper.read_text().splitlines()) == len(scenes)


def test_bad_line_keeps_earlier_verdicts(scene_file, tmp_path, capsys):
    scenes = load_scenes(scene_file)
    cases, out = tmp_path / "cases.jsonl", tmp_path / "verdicts.jsonl"
    write_cases(cases, scenes, bad_line=4)
    assert main(["verify", f"input={cases}", f"output={out}", "verifier.batch_size=256"]) == 2
    err = capsys.readouterr().err
    assert f"{cases}:5:" in err and "field 'scene.workspace'" in err and "Traceback" not in err
    assert len(out.read_text().splitlines()) == 4


@pytest.mark.parametrize(
    "with_scene, record, expected",
    [
        (False, {"states": [[0, 0, 0]]}, "missing field 'scene'"),
        (True, {"waypoints": [[1, 1]]}, "field 'waypoints[0]'"),
        (True, {"states": [[0, 0]]}, "field 'states[0]'"),
        (True, {"states": [[0, 0, "x"]]}, "field 'states[0]'"),
        (True, {"states": []}, "field 'states'"),
        (True, {}, "either 'states' or 'waypoints'"),
    ],
)
def test_bad_records(scene_file, tmp_path, capsys, with_scene, record, expected):
    if with_scene:
        record = {"scene": load_scenes(scene_file)[0].model_dump(mode="json"), **record}
    cases = tmp_path / "c.jsonl"
    cases.write_text(json.dumps(record) + "\n")
    assert main(["verify", f"input={cases}", f"output={tmp_path / 'o.jsonl'}"]) == 2
    err = capsys.readouterr().err
    assert expected in err and f"{cases}:1" in err


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["verify"], "input=..."),
        (["verify", "input=a", "output=b", "verifier.collision=fuzzy"], "verifier.collision"),
        (["verify", "input=/nonexistent.jsonl", "output=/tmp/x.jsonl"], "cannot open"),
        (["scenes", "split=mars"], "split=mars"),
        (["scenes", "nokey"], "config"),
        (["frobnicate"], "unknown command"),
    ],
)
def test_user_mistakes_are_one_line_errors(argv, expected, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err


def test_every_sweep_goes_through_hydras_launcher(scene_file, tmp_path, capsys):
    """`verify -m` runs through Hydra's sweeper and launcher like `grpo -m`: a launcher that
    does not exist is an error naming it (never ignored), and the joblib launcher runs
    the sweep's runs, each as the command typed alone would."""
    scenes = load_scenes(scene_file)[:2]
    cases = tmp_path / "cases.jsonl"
    write_cases(cases, scenes)
    out = tmp_path / "v_${verifier.substeps}.jsonl"
    assert main(["verify", "-m", "hydra/launcher=nosuch", f"input={cases}", f"output={out}",
                 "verifier.substeps=4,8"]) == 2
    assert "hydra/launcher" in capsys.readouterr().err and not list(tmp_path.glob("v_*"))
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    assert main(["verify", "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                 f"hydra.sweep.dir={tmp_path / 'sweep'}", f"input={cases}", f"output={out}",
                 "verifier.substeps=4,8"]) == 0
    for substeps in (4, 8):
        alone = tmp_path / f"alone_{substeps}.jsonl"
        assert main(["verify", f"input={cases}", f"output={alone}", f"verifier.substeps={substeps}"]) == 0
        assert (tmp_path / f"v_{substeps}.jsonl").read_text() == alone.read_text()
    assert sorted(p.name for p in (tmp_path / "sweep").iterdir() if p.is_dir()) == ["0", "1"]
