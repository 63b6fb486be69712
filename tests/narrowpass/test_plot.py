"""Figures: scene grids, plan panels with the first failure in red, comparisons, bad input."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from matplotlib.figure import Figure
from support import StraightDensifier, line, tiny_scene

from geomjax.scoring import PlanScorer
from narrowpass.cli import main
from narrowpass.viz.plot import (
    FAILURE_GID,
    Plan,
    comparison_table,
    complete_plans,
    draw_plan,
    failure_states,
    save_comparison,
    save_plan_grid,
    save_scene_grid,
)


@pytest.fixture(scope="module")
def verifier():
    return PlanScorer()


def failure_artists(ax):
    return [a for a in (*ax.patches, *ax.texts) if a.get_gid() == FAILURE_GID]


def write_jsonl(path, records):
    path.write_text("".join((r if isinstance(r, str) else json.dumps(r)) + "\n" for r in records))
    return path


def test_scene_grid_png_and_pdf(tmp_path):
    scenes = [tiny_scene("a"), tiny_scene("b", 1.0)]
    png = save_scene_grid(scenes, tmp_path / "s.png", columns=2, trajectories=[line(s.start, s.goal) for s in scenes])
    pdf = save_scene_grid(scenes, tmp_path / "sub" / "s.pdf")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert pdf.read_bytes()[:5] == b"%PDF-"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["s.pdf", "s.png", "sub"]  # no temp left


def test_plan_panel_marks_first_failure_in_red(verifier):
    scene = tiny_scene()
    through_wall = np.concatenate([line(scene.start, (3.0, 3.0, 0.0)), line((3.0, 3.0, 0.0), scene.goal)[1:]])
    plans = complete_plans([Plan(scene, states=through_wall, label="bad"),
                            Plan(scene, states=line(scene.start, scene.goal), label="good")], verifier)
    bad, good = plans
    assert not bad.verdict["feasible"] and bad.verdict["violation"] in ("collision", "swept_collision")
    assert good.verdict["feasible"]
    fig = Figure()
    ax_bad, ax_good = fig.subplots(1, 2)
    draw_plan(ax_bad, bad)
    draw_plan(ax_good, good)
    marks = failure_artists(ax_bad)
    h = bad.verdict["first_fail_state"]
    patches = [a for a in marks if hasattr(a, "get_xy")]
    assert len(patches) == len(failure_states(bad.verdict, len(through_wall))) >= 1
    assert all(p.get_label() == f"first failure: {bad.verdict['violation']}" for p in patches)
    assert np.allclose(patches[-1].get_xy()[:4].mean(axis=0), through_wall[h, :2])
    assert any(t.get_text() == bad.verdict["violation"] for t in marks if hasattr(t, "get_text"))
    assert bad.verdict["violation"] in ax_bad.get_title()
    assert failure_artists(ax_good) == [] and "feasible" in ax_good.get_title()


def test_step_failures_mark_both_ends():
    verdict = {"feasible": False, "violation": "swept_collision", "first_fail_state": 4}
    assert failure_states(verdict, 10) == [3, 4]
    assert failure_states({**verdict, "violation": "collision"}, 10) == [4]
    assert failure_states({"feasible": True, "violation": None, "first_fail_state": None}, 10) == []


def test_waypoints_are_densified_and_failure_names_the_waypoint(verifier, tmp_path):
    scene = tiny_scene()
    plans = [Plan(scene, waypoints=np.array([[3.0, 2.0, 0.0]]), label="through"),
             Plan(scene, waypoints=np.array([[3.0, 3.0, 0.0]]), label="wall")]
    done = complete_plans(plans, PlanScorer(densifier=StraightDensifier()))
    assert done[0].verdict["feasible"] and done[0].segment is not None
    wall = done[1].verdict
    assert not wall["feasible"] and wall["first_fail_waypoint"] == 1
    path = save_plan_grid(done, tmp_path / "plans.png", columns=2)
    assert path.stat().st_size > 0


def test_comparison_groups_by_scene_and_label(tmp_path):
    a, b = tiny_scene("a"), tiny_scene("b", 1.0)
    ok = {"feasible": True, "violation": None, "first_fail_state": None, "reward": 1.0}
    plans = [Plan(a, states=line(a.start, a.goal), verdict=ok, label="sft"),
             Plan(b, states=line(b.start, b.goal), verdict=ok, label="sft"),
             Plan(a, states=line(a.start, a.goal), verdict=ok, label="grpo"),
             Plan(a, states=line(a.start, a.goal), verdict=ok, label="grpo")]
    ids, labels, table = comparison_table(plans)
    assert ids == ["a", "b"] and labels == ["sft", "grpo", "grpo (2)"]
    assert table[1][0] is plans[1] and table[1][1] is None and table[0][2] is plans[3]
    assert save_comparison(plans, tmp_path / "cmp.pdf").read_bytes()[:5] == b"%PDF-"


def plan_record(scene, states=None, **extra):
    record = {"scene_id": scene.id, "scene": scene.model_dump(mode="json"), **extra}
    if states is not None:
        record["states"] = np.asarray(states).tolist()
    return record


def test_cli_plans_png_and_pdf_and_compare(tmp_path, capsys):
    a, b = tiny_scene("a"), tiny_scene("b", 1.0)
    sft = write_jsonl(tmp_path / "sft.jsonl", [plan_record(a, line(a.start, a.goal)),
                                               plan_record(b, line(b.start, (3.0, 3.0, 0.0)))])
    grpo = write_jsonl(tmp_path / "grpo.jsonl", [
        plan_record(a, line(a.start, a.goal), verdict={"feasible": True, "violation": None,
                                                       "first_fail_state": None, "reward": 1.0}),
        plan_record(b, None, verdict={"feasible": False, "violation": "parse_error", "reward": 0.0})])
    for out in ("one.png", "one.pdf"):
        assert main(["plot", f"plans={sft}", f"out={tmp_path / out}"]) == 0
        assert (tmp_path / out).stat().st_size > 0
    assert main(["plot", f"plans=[{sft},{grpo}]", f"out={tmp_path / 'cmp.png'}", "ids=[b,a]"]) == 0
    assert (tmp_path / "cmp.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["plot", f"scenes={tmp_path / 'none.jsonl'}", "out=x.png"]) == 2
    assert main(["plot", f"plans={sft}", f"out={tmp_path / 'x.jpg'}"]) == 2
    err = capsys.readouterr().err
    assert "none.jsonl: cannot open" in err and "x.jpg" in err and ".png or .pdf" in err


def test_cli_scenes_only(tmp_path):
    scenes = write_jsonl(tmp_path / "scenes.jsonl", [tiny_scene("a").to_json(), tiny_scene("b").to_json()])
    assert main(["plot", f"scenes={scenes}", f"out={tmp_path / 'sc.pdf'}", "n=1"]) == 0
    assert (tmp_path / "sc.pdf").read_bytes()[:5] == b"%PDF-"


BAD_LINES = [
    ("{not json", "invalid JSON"),
    ([1, 2], "must be a JSON object"),
    ({"states": [[0, 0, 0]]}, "missing field 'scene'"),
    ({"scene": {"id": "x"}, "states": [[0, 0, 0]]}, "field 'scene."),
    ("GOOD", "field 'waypoints': give"),
    ("GOOD+waypoints", "field 'waypoints[1]'"),
    ("GOOD+states", "field 'states[0]'"),
    ("GOOD+verdict_index", "field 'verdict.first_fail_state'"),
    ("GOOD+verdict_violation", "field 'verdict.violation'"),
    ("GOOD+label", "field 'label'"),
]


@pytest.mark.parametrize(("bad", "message"), BAD_LINES, ids=[m for _, m in BAD_LINES])
def test_bad_plans_file_names_file_line_field(tmp_path, capsys, bad, message):
    scene = tiny_scene()
    good = plan_record(scene, line(scene.start, scene.goal))
    variants = {
        "GOOD": {"scene": good["scene"]},
        "GOOD+waypoints": {**good, "waypoints": [[1, 2, 0], [1, "y", 0]]},
        "GOOD+states": {**good, "states": [[1, 2, float("nan")]]},
        "GOOD+verdict_index": {**good, "verdict": {"feasible": False, "violation": "collision",
                                                   "first_fail_state": 999}},
        "GOOD+verdict_violation": {**good, "verdict": {"feasible": False, "violation": "crash"}},
        "GOOD+label": {**good, "label": 7},
    }
    path = write_jsonl(tmp_path / "plans.jsonl", [good, variants.get(bad, bad) if isinstance(bad, str) else bad])
    assert main(["plot", f"plans={path}", f"out={tmp_path / 'f.png'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"{path}:2:" in err and message in err
    assert not (tmp_path / "f.png").exists()


def test_missing_densifier_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "geomjax.densify", None)  # import now fails as if absent
    scene = tiny_scene()
    path = write_jsonl(tmp_path / "p.jsonl", [plan_record(scene, line(scene.start, scene.goal)),
                                              plan_record(scene, waypoints=[[3.0, 2.0, 0.0]])])
    assert main(["plot", f"plans={path}", f"out={tmp_path / 'f.png'}", "compare=false"]) == 2
    err = capsys.readouterr().err
    assert f"{path}:2:" in err and "densifier" in err


def test_violation_names_match_kernels():
    from geomjax.kernels import VIOLATIONS
    from narrowpass.commands.plot import VIOLATION_NAMES

    assert tuple(VIOLATION_NAMES) == tuple(VIOLATIONS)


def test_real_densifier_through_cli(tmp_path):
    pytest.importorskip("geomjax.densify", reason="geomjax.densify (the densifier) is not built yet")
    scene = tiny_scene()
    path = write_jsonl(tmp_path / "p.jsonl", [plan_record(scene, waypoints=[[3.0, 2.0, 0.0]], label="ok"),
                                              plan_record(scene, waypoints=[[3.0, 3.0, 0.0]], label="wall")])
    assert main(["plot", f"plans={path}", f"out={tmp_path / 'd.png'}"]) == 0
    from narrowpass.commands.plot import iter_plans

    done = complete_plans(list(iter_plans(path)), PlanScorer())
    assert all(p.states is not None and p.segment is not None for p in done)
    assert np.allclose(done[0].states[0], scene.start) and np.allclose(done[0].states[-1], scene.goal)
    assert not done[1].verdict["feasible"] and done[1].verdict.get("first_fail_waypoint") is not None


def test_plans_may_reference_scenes_by_id(tmp_path, capsys):
    a = tiny_scene("a")
    scenes = write_jsonl(tmp_path / "scenes.jsonl", [a.to_json()])
    plans = write_jsonl(tmp_path / "p.jsonl", [{"scene_id": "a", "states": line(a.start, a.goal).tolist()}])
    assert main(["plot", f"plans={plans}", f"scenes={scenes}", f"out={tmp_path / 'f.png'}"]) == 0
    write_jsonl(plans, [{"scene_id": "zz", "states": [[1, 2, 0]]}])
    assert main(["plot", f"plans={plans}", f"scenes={scenes}", f"out={tmp_path / 'f.png'}"]) == 2
    assert f"{plans}:1: field 'scene_id'" in capsys.readouterr().err
