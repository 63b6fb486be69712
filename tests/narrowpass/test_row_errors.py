"""Row errors (narrowpass/eval/row_errors.py): roles, wrapped headings, the comparison with
the canonical rows, the swap tests and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geomjax.errors import UsageError
from narrowpass.eval.row_errors import (
    SWAPS,
    RowErrors,
    load_inputs,
    main,
    row_differences,
    row_roles,
    swapped,
    wrapped,
)

DEMOS = Path(__file__).resolve().parents[2] / "conf" / "demo_data" / "demo_train.jsonl"


def test_row_roles():
    assert row_roles(1, 2).tolist() == ["middle", "middle"]
    assert row_roles(2, 1).tolist() == ["entry", "exit"]
    assert row_roles(4, 2).tolist() == ["entry", "middle", "middle", "exit"] * 2
    with pytest.raises(UsageError, match="waypoints_per_opening=0"):
        row_roles(0, 3)


@settings(max_examples=60, deadline=None)
@given(a=st.floats(-20, 20), b=st.floats(-20, 20))
def test_wrapped_heading_difference_is_the_shortest_turn(a, b):
    d = float(wrapped(np.array([a - b]))[0])
    assert -np.pi <= d < np.pi
    assert np.cos(d) == pytest.approx(np.cos(a - b), abs=1e-9)
    assert np.sin(d) == pytest.approx(np.sin(a - b), abs=1e-9)
    rows = row_differences(np.array([[1.0, 2.0, a]]), np.array([[1.5, 1.0, b]]))
    assert rows[0, :2].tolist() == [0.5, 1.0] and rows[0, 2] == pytest.approx(abs(d))


def test_swapped_replaces_only_the_named_rows():
    model, canon = np.zeros((6, 3)), np.ones((6, 3))
    roles = row_roles(3, 2)
    turns = swapped(model, canon, roles, ("entry", "exit"))
    assert turns[:, 0].tolist() == [1, 0, 1, 1, 0, 1]
    assert swapped(model, canon, roles, ("x",))[:, 0].tolist() == [1] * 6
    assert swapped(model, canon, roles, ("x",))[:, 1:].sum() == 0
    assert model.sum() == 0  # the model's rows are not touched


@pytest.fixture(scope="module")
def demo_scenes():
    records = [json.loads(line) for line in DEMOS.read_text().splitlines()[:2]]
    return [r["scene"] for r in records]


def test_canonical_answers_have_no_error_and_wrong_turns_are_found(demo_scenes):
    rows = RowErrors()
    canon = {s["id"]: rows.canonical_rows(s)[0] for s in demo_scenes}
    exact = rows.analyse(demo_scenes, {i: {"waypoints": c.tolist()} for i, c in canon.items()})
    assert exact["compared"] == 2 and exact["no_answer"] == 0
    for role in ("entry", "middle", "exit"):
        assert exact["roles"][role]["rows"] > 0
        assert all(exact["roles"][role][c]["exact_pct"] == 100.0 for c in ("x", "y", "phi"))
    assert all(v["scenes"] == 2 for v in exact["feasible"].values())  # the canonical plan verifies

    shifted = {}
    for scene in demo_scenes:  # every turn row 0.4 m off in y: a collision with the walls' sides
        rows_ = canon[scene["id"]].copy()
        roles = row_roles(scene["waypoints_per_opening"], len(scene["openings"]))
        rows_[roles != "middle", 1] += 0.4
        shifted[scene["id"]] = {"waypoints": rows_.tolist()}
    shifted[demo_scenes[1]["id"]]["waypoints"] = shifted[demo_scenes[1]["id"]]["waypoints"][:-1]  # a row short
    report = rows.analyse(demo_scenes, shifted)
    assert report["compared"] == 1 and report["unparsed_or_wrong_rows"] == 1
    assert report["roles"]["entry"]["y"]["median"] == pytest.approx(0.4)
    assert report["roles"]["middle"]["y"]["median"] == pytest.approx(0.0)
    assert report["roles"]["entry"]["x"]["exact_pct"] == 100.0
    assert report["feasible"]["turns_canonical"]["scenes"] == 1  # canonical turns fix it
    assert report["feasible"]["middle_canonical"]["scenes"] == report["feasible"]["model"]["scenes"]
    assert set(report["feasible"]) == set(SWAPS)


def test_bad_input_is_named_and_writes_nothing(tmp_path, capsys):
    scenes = tmp_path / "scenes.jsonl"
    scenes.write_text(json.dumps({"id": "a"}) + "\n")
    answers = tmp_path / "answers.jsonl"
    answers.write_text('{"scene_id": "a"}\nnot json\n')
    with pytest.raises(UsageError, match=r"answers.jsonl, line 2: not JSON"):
        load_inputs(scenes, answers)
    answers.write_text('{"id": "a"}\n')
    with pytest.raises(UsageError, match=r"line 1: no scene_id"):
        load_inputs(scenes, answers)
    answers.write_text('{"scene_id": "a", "waypoints": [[0, 0, 0]]}\n')
    out = tmp_path / "report.json"
    assert main(["--scenes", str(scenes), "--answers", str(answers), "--out", str(out)]) == 2
    assert "scene 'a': no certificate.waypoints" in capsys.readouterr().err
    assert main(["--scenes", str(tmp_path / "none.jsonl"), "--answers", str(answers), "--out", str(out)]) == 2
    assert "none.jsonl: no such file" in capsys.readouterr().err
    assert not out.exists()
