"""Scene generator: determinism, ranges, OOD outside ID, valid poses, bad configs."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest
import shapely
from omegaconf import OmegaConf
from support import config_node

from geomjax.config import conf_dir
from geomjax.generator import GeneratorConfigError, generate_scenes, load_ranges
from geomjax.shapes import build_shape, extents
from narrowpass.compose import scene_ranges

OBJECTS = OmegaConf.to_container(OmegaConf.load(conf_dir() / "objects" / "default.yaml"))


def ranges(split: str, **changes):
    data = OmegaConf.to_container(scene_ranges(split))
    data.update(changes)
    return load_ranges(data)


def measured(scene, r=None):
    """The drawn quantities, recovered from a scene: what the ranges constrain. With the
    heading-0 reference, corridors of thin walls are reported as corridor_frac_thin, and a
    convex object's corridors (floored at narrowest + slack) are not reported."""
    poly = build_shape(scene.object.name, OBJECTS[scene.object.name])
    narrow, longest = extents(poly)
    h0 = max(y for _, y in poly) - min(y for _, y in poly)
    height = scene.workspace.y[1]
    widths = [o.y[1] - o.y[0] for o in scene.openings]
    gaps = [b.x[0] - a.x[1] for a, b in zip(scene.openings, scene.openings[1:], strict=False)]
    thin_frac, thick_frac = [], []
    if r is not None and r.corridor_reference == "heading0":
        if scene.object.name != "bar":  # the only convex model
            for o, w in zip(scene.openings, widths, strict=True):
                thin = r.corridor_frac_thin is not None and o.x[1] - o.x[0] < r.thin_wall - 1e-4
                (thin_frac if thin else thick_frac).append(w / h0)
    else:
        thick_frac = [(w - narrow) / (longest - narrow) for w in widths]
    return {
        "corridor_frac": thick_frac,
        "corridor_frac_thin": thin_frac,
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
        for name, values in measured(scene, r).items():
            for v in values:
                assert inside(v, getattr(r, name)), (scene.id, name, v)


def test_ood_outside_id_ranges(ood_scenes):
    id_r = ranges("id")
    for scene in ood_scenes:
        assert scene.split == "ood"
        m = measured(scene, id_r)
        for name in ("corridor_frac", "corridor_frac_thin", "gap_frac", "start_y_frac",
                     "goal_y_frac", "start_phi", "goal_phi", "wall_thickness"):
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
        ({"corridor_frac": [[0.2, 2.5]]}, "scenes.corridor_frac"),
        ({"corridor_reference": "bogus"}, "scenes.corridor_reference"),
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


def test_easy_ranges_keep_the_previous_distribution():
    """easy.yaml is the previous default: corridors drawn between narrowest and longest."""
    r = ranges("easy")
    assert r.corridor_reference == "extents" and r.corridor_frac_thin is None
    for scene in generate_scenes(r, OBJECTS, 20, seed=0):
        for name, values in measured(scene, r).items():
            for v in values:
                assert inside(v, getattr(r, name)), (scene.id, name, v)


def test_hard_ranges_demand_tilted_passage_offsets_and_short_gaps(id_scenes):
    """The mechanisms of id.yaml occur: slots narrower than the heading-0 cross-section,
    consecutive corridors offset by more than their width, gaps below the longest extent."""
    narrow_slot = offset = short = 0
    for scene in id_scenes:
        poly = build_shape(scene.object.name, OBJECTS[scene.object.name])
        h0 = max(y for _, y in poly) - min(y for _, y in poly)
        _, longest = extents(poly)
        ops = scene.openings
        narrow_slot += any(o.y[1] - o.y[0] < h0 for o in ops)
        offset += any(abs((b.y[0] + b.y[1]) / 2 - (a.y[0] + a.y[1]) / 2) > (a.y[1] - a.y[0])
                      for a, b in zip(ops, ops[1:], strict=False))
        short += all(b.x[0] - a.x[1] < longest for a, b in zip(ops, ops[1:], strict=False))
    n = len(id_scenes)
    assert narrow_slot >= 0.5 * n and offset >= 0.4 * n and short == n


def test_certified_scenes_carry_a_reverifiable_certificate():
    """narrowpass scenes' certification: every scene carries the expert's K-per-opening
    waypoints, which densify (densify=local) and verify feasible in exact mode; the bytes
    are the same on a second run."""
    from geomjax.certify import Certifier, reverify
    from geomjax.densify import Densifier, DensifyConfig

    local = asdict(DensifyConfig.local())
    expert = config_node("expert")
    r = ranges("id")
    first = list(generate_scenes(r, OBJECTS, 2, seed=5, certify=Certifier.from_cfg(local, expert)))
    again = list(generate_scenes(r, OBJECTS, 2, seed=5, certify=Certifier.from_cfg(local, expert)))
    assert [s.to_json() for s in first] == [s.to_json() for s in again]
    densifier = Densifier(DensifyConfig.from_cfg(local))
    for scene in first:
        cert = scene.certificate
        assert len(cert["waypoints"]) == scene.waypoints_per_opening * len(scene.openings)
        assert cert["densify"] == "local" and cert["dense_states"] > 0 and cert["plan_length"] > 0
        assert len(cert["difficulty"]["openings"]) == len(scene.openings)
        assert reverify(scene, densifier)["feasible"]
        assert '"certificate"' in scene.to_json()
