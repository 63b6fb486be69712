"""Scene schema: valid scenes round-trip; each kind of bad input gets a message naming it."""

from __future__ import annotations

import copy
import json

import pytest

from geomjax.scene import (
    SceneError,
    iter_scenes,
    load_scene,
    load_scenes,
    parse_scene,
    save_scenes,
)

GOOD = {
    "id": "id-000017", "split": "id",
    "workspace": {"x": [0.0, 12.0], "y": [0.0, 8.0]},
    "obstacles": [{"x": [3.0, 3.4], "y": [0.0, 3.1]}, {"x": [3.0, 3.4], "y": [4.3, 8.0]}],
    "openings": [{"x": [3.0, 3.4], "y": [3.1, 4.3]}],
    "object": {"name": "T", "vertices": [[-0.6, -0.1], [0.6, -0.1], [0.6, 0.1], [0.1, 0.1],
                                         [0.1, 0.7], [-0.1, 0.7], [-0.1, 0.1], [-0.6, 0.1]]},
    "start": [1.0, 4.0, 0.0], "goal": [11.0, 2.0, 0.0],
    "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618},
    "waypoints_per_opening": 3,
}


def mutated(path, value):
    data = copy.deepcopy(GOOD)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


def test_good_scene_round_trips(tmp_path):
    scene = parse_scene(GOOD)
    assert scene.n_waypoints == 3
    path = tmp_path / "s.jsonl"
    save_scenes([scene, scene], path)
    again = load_scenes(path)
    assert [s.to_json() for s in again] == [scene.to_json()] * 2
    assert json.loads(scene.to_json()) == json.loads(json.dumps(GOOD))


@pytest.mark.parametrize(
    "path, value, expected",
    [
        (("start",), KeyError, "field 'start': missing required field"),
        (("workspace", "x"), [0.0, float("nan")], "field 'workspace.x"),
        (("obstacles", 0, "y"), [3.1, 0.0], "inverted"),
        (("object", "vertices"), [[0, 0], [1, 0]], "at least 3 vertices"),
        (("object", "vertices"), [[0, 0], [1, 1], [1, 0], [0, 1]], "self-intersecting"),
        (("object", "vertices"), [[0, 0], [1, 0], [2, 0]], "zero area"),
        (("start",), [0.1, 4.0, 0.0], "start: the object at this pose leaves the workspace"),
        (("goal",), [11.9, 2.0, 0.0], "goal: the object at this pose leaves the workspace"),
        (("limits", "max_step_lin"), -1.0, "field 'limits.max_step_lin'"),
        (("split",), "has space", "field 'split'"),  # a free label, but one word
        (("waypoints_per_opening",), 0, "field 'waypoints_per_opening'"),
        (("extra",), 1, "field 'extra': unknown field"),
    ],
)
def test_bad_scene_names_the_problem(path, value, expected):
    with pytest.raises(SceneError) as info:
        parse_scene(mutated(path, value), where="f.jsonl:7")
    message = str(info.value)
    assert message.startswith("f.jsonl:7: ")
    assert expected in message


def test_jsonl_errors_name_file_and_line(tmp_path):
    path = tmp_path / "scenes.jsonl"
    bad = mutated(("object", "vertices"), [[0, 0], [1, 0]])
    path.write_text(json.dumps(GOOD) + "\n\n" + json.dumps(bad) + "\n")
    with pytest.raises(SceneError, match=r"scenes.jsonl:3: field 'object.vertices'"):
        load_scenes(path)
    path.write_text(json.dumps(GOOD) + "\n{not json\n")
    with pytest.raises(SceneError, match=r"scenes.jsonl:2: invalid JSON"):
        load_scenes(path)


def test_missing_file_and_single_json(tmp_path):
    with pytest.raises(SceneError, match="cannot"):
        load_scene(tmp_path / "nope.json")
    one = tmp_path / "one.json"
    one.write_text(json.dumps(GOOD, indent=2))
    assert load_scene(one).id == "id-000017"


def test_iter_scenes_reads_records_that_wrap_a_scene(tmp_path):
    """demos / eval files hold {"scene": {...}, ...} records; they are scene files too."""
    scene = parse_scene(GOOD)
    path = tmp_path / "demos.jsonl"
    path.write_text(json.dumps({"scene": scene.model_dump(mode="json"), "waypoints": []}) + "\n"
                    + scene.to_json() + "\n")
    assert [s.id for s in iter_scenes(path)] == [scene.id, scene.id]
    bad = tmp_path / "bad.jsonl"
    broken = scene.model_dump(mode="json")
    del broken["goal"]
    bad.write_text(json.dumps({"scene": broken}) + "\n")
    with pytest.raises(SceneError, match="bad.jsonl:1: .*scene.goal"):
        list(iter_scenes(bad))
