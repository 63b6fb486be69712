"""`narrowpass demos`: three JSONL sets and a manifest; disjoint, K x openings waypoints,
rejection statistics, and the same bytes for any number of workers."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import pytest

from narrowpass.cli import main
from narrowpass.compose import compose
from narrowpass.data.demos import SETS, build_demos


def small(out, *extra):
    return compose("demos_cmd", [f"out={out}", "n_train=2", "n_eval_id=1", "n_eval_ood=1",
                                 "jobs=1", "progress=false", "runtime.compile_cache=null", *extra])


def read(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    return out, build_demos(small(out))


def test_sets_manifest_and_records(built):
    out, manifest = built
    assert manifest["counts"] == {"train": 2, "eval_id": 1, "eval_ood": 1}
    assert manifest["seeds"] == {"train": 1000, "eval_id": 2000, "eval_ood": 3000}
    assert manifest["scene_overlap_between_sets"] == 0
    assert json.loads((out / "manifest.json").read_text())["counts"] == manifest["counts"]
    ids = []
    for name in SETS:
        stats = manifest["rejection"][name]
        assert stats["scenes"] == manifest["counts"][name]
        assert stats["layouts_tried"] == stats["scenes"] + sum(stats["rejected"].values())
        assert 0 <= stats["rejection_rate"] < 1
        rows = read(out / f"{name}.jsonl")
        assert len(rows) == manifest["counts"][name]
        for row in rows:
            scene = row["scene"]
            assert scene["split"] == ("ood" if name == "eval_ood" else "id")
            ids.append(scene["id"])
            # Every scene is certified: the expert's waypoints are in the scene itself.
            assert len(row["waypoints"]) == scene["waypoints_per_opening"] * len(scene["openings"])
            assert all(len(w) == 3 for w in row["waypoints"])
            assert row["expert"]["ok"]
            assert scene["certificate"]["waypoints"] == row["waypoints"]
            assert "difficulty" in scene["certificate"]
    assert len(set(ids)) == len(ids)
    assert {i.split("-0")[0] for i in ids} == {"id-train", "id-eval", "ood-eval"}


def test_same_output_for_any_number_of_workers(built, tmp_path):
    """Two workers (threads here: the ordering logic is what is tested; spawned processes
    would only add their compile time) and one task per scene: identical files."""
    out, manifest = built
    again = tmp_path / "two"
    build_demos(small(again, "jobs=2", "chunk=1"),
                executor_factory=lambda jobs: ThreadPoolExecutor(jobs))
    for name in SETS:
        assert (again / f"{name}.jsonl").read_bytes() == (out / f"{name}.jsonl").read_bytes()
    other = json.loads((again / "manifest.json").read_text())
    first = json.loads((out / "manifest.json").read_text())
    other.pop("timing"), first.pop("timing")
    first["config"]["chunk"] = other["config"]["chunk"]
    assert other == first


@pytest.mark.parametrize("override, expected", [
    ("seed_eval_id=1000", "seed_eval_id"),
    ("n_train=-1", "n_train"),
    ("jobs=0", "jobs"),
    ("expert.max_expansions=0", "expert.max_expansions"),
    ("densify.xy_resolution=0", "densify.xy_resolution"),
])
def test_bad_settings_are_one_line_errors(tmp_path, capsys, override, expected):
    assert main(["demos", f"out={tmp_path}", override, "runtime.compile_cache=null"]) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err


def test_train_set_that_cannot_be_filled_is_an_error(tmp_path, capsys):
    """An expert with one expansion certifies nothing: the run stops with the statistics."""
    argv = ["demos", f"out={tmp_path}", "n_train=1", "n_eval_id=0", "n_eval_ood=0",
            "jobs=1", "max_draw_factor=1", "expert.max_expansions=1",
            "scenes_id.max_certify_attempts=1", "expert.heuristic_weights=[1.5]",
            "runtime.compile_cache=null"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "only 0 certified scenes in 21 indices" in err and "no path within budget" in err
