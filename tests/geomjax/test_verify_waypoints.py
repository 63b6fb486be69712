"""`narrowpass verify` with waypoint inputs: densified first, verdicts name the waypoint."""

from __future__ import annotations

import json

import numpy as np

from geomjax.scene import Scene
from geomjax.scoring import PlanScorer
from geomjax.verifier import Case, Verifier
from narrowpass.cli import main
from narrowpass.data.jsonl import iter_plans

BAR = [[-0.5, -0.1], [0.5, -0.1], [0.5, 0.1], [-0.5, 0.1]]


def wall_scene() -> Scene:
    """6 x 4 workspace, a wall at x in [2.8, 3.2] with an opening at y in [1.6, 2.4]."""
    return Scene.model_validate({
        "id": "w-000001", "split": "id",
        "workspace": {"x": [0.0, 6.0], "y": [0.0, 4.0]},
        "obstacles": [{"x": [2.8, 3.2], "y": [0.0, 1.6]}, {"x": [2.8, 3.2], "y": [2.4, 4.0]}],
        "openings": [{"x": [2.8, 3.2], "y": [1.6, 2.4]}],
        "object": {"name": "bar", "vertices": BAR},
        "start": [1.0, 2.0, 0.0], "goal": [5.0, 2.0, 0.0],
        "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618},
        "waypoints_per_opening": 1,
    })


def test_verify_cli_densifies_waypoints_and_names_the_failing_waypoint(tmp_path):
    scene = wall_scene().model_dump(mode="json")
    records = [
        {"scene": scene, "waypoints": [[3.0, 2.0, 0.0]]},            # through the opening
        {"scene": scene, "waypoints": [[3.0, 3.0, 0.0]]},            # inside the wall
        {"scene": scene, "states": [scene["start"], scene["start"]]},  # bare states
        {"scene": scene, "waypoints": []},                           # start -> goal only
    ]
    cases, out = tmp_path / "cases.jsonl", tmp_path / "verdicts.jsonl"
    cases.write_text("".join(json.dumps(r) + "\n" for r in records))
    assert main(["verify", f"input={cases}", f"output={out}", "verifier.batch_size=2"]) == 0
    verdicts = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(verdicts) == 4
    assert verdicts[0]["feasible"] and verdicts[0]["first_fail_waypoint"] is None
    assert not verdicts[1]["feasible"] and verdicts[1]["first_fail_waypoint"] == 1
    assert verdicts[1]["violation"] in ("collision", "swept_collision")
    assert verdicts[2]["feasible"] and "first_fail_waypoint" not in verdicts[2]
    assert "first_fail_waypoint" in verdicts[3]  # the straight start -> goal line is searched


def test_iter_plans_waypoints_carry_segments_and_the_verifier_maps_them(tmp_path):
    scene = wall_scene()
    cases = tmp_path / "c.jsonl"
    cases.write_text(json.dumps({"scene": scene.model_dump(mode="json"),
                                 "waypoints": [[3.0, 3.0, 0.0]]}) + "\n")
    (_, _, _, plan), = list(iter_plans(cases))
    score, = PlanScorer().score_plans(scene, [plan])
    case = Case(scene, score.states, score.dense.segment)
    assert len(case.segment) == len(case.states)
    verdict, = Verifier().verify([case])
    assert verdict == score.verdict
    assert verdict["first_fail_waypoint"] == int(case.segment[verdict["first_fail_state"]])
    bare, = Verifier().verify([Case(scene, np.array([scene.start, scene.start]))])
    assert "first_fail_waypoint" not in bare


def test_bad_waypoints_name_line_and_field(tmp_path, capsys):
    scene = wall_scene().model_dump(mode="json")
    cases = tmp_path / "c.jsonl"
    cases.write_text(json.dumps({"scene": scene, "waypoints": [[3.0, 2.0, 0.0]]}) + "\n"
                     + json.dumps({"scene": scene, "waypoints": [[1, 2, 0], [1, "y", 0]]}) + "\n")
    out = tmp_path / "o.jsonl"
    assert main(["verify", f"input={cases}", f"output={out}"]) == 2
    err = capsys.readouterr().err
    assert f"{cases}:2:" in err and "field 'waypoints[1]'" in err and "Traceback" not in err
    assert len(out.read_text().splitlines()) == 1  # the good first line was written
