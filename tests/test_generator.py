"""Scene generator: determinism, ranges, OOD outside ID, valid poses, bad configs."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from omegaconf import OmegaConf

from geomjax.compose import conf_dir
from geomjax.generator import GeneratorConfigError, generate_scenes, load_ranges
from geomjax.shapes import build_shape, extents

OBJECTS = OmegaConf.to_container(OmegaConf.load(conf_dir() / "objects" / "default.yaml"))


def ranges(split: str, **changes):
    data = OmegaConf.to_container(OmegaConf.load(conf_dir() / "scene_ranges" / f"{split}.yaml"))
    data.update(changes)
    return load_ranges(data)


def measured(scene):
    """The drawn quantities, recovered from a scene: what the ranges constrain."""
    narrow, longest = extents(build_shape(scene.object.name, OBJECTS[scene.object.name]))
    height = scene.workspace.y[1]
    widths = [o.y[1] - o.y[0] for o in scene.openings]
    gaps = [b.x[0] - a.x[1] for a, b in zip(scene.openings, scene.openings[1:], strict=False)]
    return {
        "corridor_frac": [(w - narrow) / (longest - narrow) for w in widths],
        "gap_frac": [g / longest for g in gaps],
        "start_y_frac": [scene.start[1] / height], "goal_y_frac": [scene.goal[1] / height],
        "start_phi": [scene.start[2]], "goal_phi": [scene.goal[2]],
        "wall_thickness": [o.x[1] - o.x[0] for o in scene.openings],
    }


def inside(value, intervals, tol=2e-3):
    return any(lo - tol <= value <= hi + tol for lo, hi in intervals)


@pytest.fixture(scope="module")
def id_scenes():
    return list(generate_scenes(ranges("id"), OBJECTS, 120, seed=0))


@pytest.fixture(scope="module")
def ood_scenes():
    return list(generate_scenes(ranges("ood"), OBJECTS, 120, seed=0))


def test_same_seed_same_bytes_and_prefix_stable(id_scenes):
    again = list(generate_scenes(ranges("id"), OBJECTS, 120, seed=0))
    assert [s.to_json() for s in again] == [s.to_json() for s in id_scenes]
    prefix = list(generate_scenes(ranges("id"), OBJECTS, 10, seed=0))
    assert [s.to_json() for s in prefix] == [s.to_json() for s in id_scenes[:10]]
    other = list(generate_scenes(ranges("id"), OBJECTS, 10, seed=1))
    assert [s.to_json() for s in other] != [s.to_json() for s in id_scenes[:10]]


def test_id_ranges_respected(id_scenes):
    r = ranges("id")
    for scene in id_scenes:
        assert scene.split == "id" and scene.id.startswith("id-")
        assert r.num_openings[0] <= len(scene.openings) <= r.num_openings[1]
        assert len(scene.obstacles) == 2 * len(scene.openings)
        for name, values in measured(scene).items():
            for v in values:
                assert inside(v, getattr(r, name)), (scene.id, name, v)


def test_ood_outside_id_ranges(ood_scenes):
    id_r = ranges("id")
    for scene in ood_scenes:
        assert scene.split == "ood"
        m = measured(scene)
        for name in ("corridor_frac", "gap_frac", "start_y_frac", "goal_y_frac", "start_phi", "goal_phi"):
            for v in m[name]:
                assert not inside(v, getattr(id_r, name), tol=-2e-3), (scene.id, name, v)


def test_openings_are_doors_and_gaps_are_tight(id_scenes):
    tight = 0
    for scene in id_scenes:
        for k, opening in enumerate(scene.openings):
            low, high = scene.obstacles[2 * k], scene.obstacles[2 * k + 1]
            assert low.x == opening.x == high.x
            assert low.y[1] == opening.y[0] and high.y[0] == opening.y[1]
            assert low.y[0] == scene.workspace.y[0] and high.y[1] == scene.workspace.y[1]
        xs = [o.x for o in scene.openings]
        assert all(a[1] < b[0] for a, b in zip(xs, xs[1:], strict=False)), "openings in travel order"
        tight += any(g < 1.0 for g in measured(scene)["gap_frac"])
    assert tight >= 0.3 * len(id_scenes), "too few scenes where the object cannot turn between openings"


def test_start_and_goal_are_free_and_inside(id_scenes, ood_scenes):
    for scene in id_scenes + ood_scenes:
        verts = np.asarray(scene.object.vertices)
        ws = shapely.box(scene.workspace.x[0], scene.workspace.y[0], scene.workspace.x[1], scene.workspace.y[1])
        for pose in (scene.start, scene.goal):
            c, s = np.cos(pose[2]), np.sin(pose[2])
            pts = verts @ np.array([[c, s], [-s, c]]) + np.array(pose[:2])
            body = shapely.Polygon(pts)
            assert ws.covers(body), scene.id
            for o in scene.obstacles:
                assert not body.intersects(shapely.box(o.x[0], o.y[0], o.x[1], o.y[1])), scene.id


@pytest.mark.parametrize(
    "changes, expected",
    [
        ({"gap_frac": [[1.3, 0.7]]}, "scenes.gap_frac"),
        ({"objects": ["I", "Z"]}, "unknown object"),
        ({"corridor_frac": [[0.2, 1.5]]}, "scenes.corridor_frac"),
        ({"num_openings": [3, 2]}, "num_openings"),
        ({"wall_thickness": [[0.0, 0.5]]}, "scenes.wall_thickness"),
        ({"bogus": 1}, "scenes.bogus"),
    ],
)
def test_bad_config_rejected(changes, expected):
    with pytest.raises(GeneratorConfigError, match=expected):
        ranges("id", **changes)


def test_impossible_layout_reported():
    r = ranges("id", workspace_width=[[5.0, 5.0]], max_attempts=20)
    with pytest.raises(GeneratorConfigError, match="no valid id scene in 20 draws"):
        list(generate_scenes(r, OBJECTS, 1, seed=0))
