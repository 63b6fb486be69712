"""Mirror augmentation (narrowpass/data/augment.py): the reflections against a NumPy
reference of the world polygon, the involution, verified output, and bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geomjax.errors import UsageError
from narrowpass.data.augment import (
    TRANSFORMS,
    augment_file,
    mirror_pose,
    mirror_scene,
    mirror_vertices,
)

DEMOS = Path(__file__).resolve().parents[2] / "conf" / "demo_data" / "demo_train.jsonl"
WS = {"x": [0.0, 9.0], "y": [-1.0, 6.0]}


def world(pose, verts) -> np.ndarray:
    """NumPy reference: the body polygon placed at pose (x, y, phi)."""
    x, y, phi = pose
    c, s = math.cos(phi), math.sin(phi)
    return np.asarray(verts, float) @ np.array([[c, s], [-s, c]]) + [x, y]


def reflect(points: np.ndarray, transform: str) -> np.ndarray:
    out = points.copy()
    if "y" in transform:
        out[:, 1] = WS["y"][0] + WS["y"][1] - out[:, 1]
    if "x" in transform:
        out[:, 0] = WS["x"][0] + WS["x"][1] - out[:, 0]
    return out


coord = st.floats(-3, 3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(transform=st.sampled_from(TRANSFORMS), x=st.floats(0, 9), y=st.floats(-1, 6), phi=st.floats(-3.2, 3.2),
       verts=st.lists(st.tuples(coord, coord), min_size=3, max_size=8))
def test_the_mirrored_pose_and_body_are_the_reflected_polygon(transform, x, y, phi, verts):
    got = world(mirror_pose((x, y, phi), transform, WS), mirror_vertices(verts, transform))
    want = reflect(world((x, y, phi), verts), transform)
    if transform != "xy":  # a reflection reverses the boundary order; mirror_vertices restores it
        want = want[::-1]
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert -math.pi <= mirror_pose((x, y, phi), transform, WS)[2] < math.pi


@pytest.mark.parametrize("transform", TRANSFORMS)
def test_mirroring_twice_gives_the_demonstration_back(transform):
    record = json.loads(DEMOS.read_text().splitlines()[0])
    once, plan = mirror_scene(record["scene"], record["waypoints"], transform)
    twice, back = mirror_scene(once, plan, transform)
    np.testing.assert_allclose(back, record["waypoints"], atol=2e-4)
    np.testing.assert_allclose(twice["start"], record["scene"]["start"], atol=2e-4)
    np.testing.assert_allclose([o["x"] for o in twice["openings"]], [o["x"] for o in record["scene"]["openings"]])
    assert "certificate" not in once and once["id"].endswith(f"-m{transform}")
    # still left to right: the start stays left of the first opening
    assert once["start"][0] < once["openings"][0]["x"][0] and once["goal"][0] > once["openings"][-1]["x"][1]


def test_augment_writes_the_originals_and_only_verified_mirrors(tmp_path):
    from geomjax.certify import reverify
    from geomjax.densify import Densifier, DensifyConfig
    from geomjax.scene import parse_scene

    manifest = augment_file(DEMOS, tmp_path / "aug", ["y", "xy"], limit=3)
    lines = [json.loads(line) for line in (tmp_path / "aug" / "train.jsonl").read_text().splitlines()]
    assert manifest["demonstrations"] == 3 and len(lines) == manifest["train"] == 3 + manifest["mirrors_kept"]
    assert manifest["mirrors_kept"] + sum(manifest["mirrors_rejected"].values()) == 6
    assert manifest["mirrors_kept"] >= 3
    originals = [json.loads(line) for line in DEMOS.read_text().splitlines()[:3]]
    assert [r for r in lines if "augmented" not in r] == originals  # the demonstrations, as they were
    densifier = Densifier(DensifyConfig.local())
    for rec in lines:
        if "augmented" in rec:
            scene = parse_scene(rec["scene"])
            assert rec["scene"]["certificate"]["waypoints"] == rec["waypoints"]
            assert reverify(scene, densifier)["feasible"]  # every mirror kept verifies
            assert len(rec["waypoints"]) == scene.waypoints_per_opening * len(scene.openings)
    assert not (tmp_path / "aug" / "train.jsonl.tmp").exists()


def test_bad_input_is_one_line(tmp_path, capsys):
    from narrowpass.cli import main

    with pytest.raises(UsageError, match="transforms="):
        augment_file(DEMOS, tmp_path / "a", ["z"])
    with pytest.raises(UsageError, match="no such file"):
        augment_file(tmp_path / "missing.jsonl", tmp_path / "a", ["y"])
    bad = tmp_path / "bad.jsonl"
    record = json.loads(DEMOS.read_text().splitlines()[0])
    bad.write_text(json.dumps(record) + "\n" + json.dumps({"scene": record["scene"]}) + "\n")
    with pytest.raises(UsageError, match=r"bad.jsonl:2: missing field 'waypoints'"):
        augment_file(bad, tmp_path / "a", ["y"])
    assert not (tmp_path / "a" / "train.jsonl").exists()  # nothing half-written
    assert main(["augment", f"data={bad}", f"out={tmp_path / 'b'}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing field 'waypoints'" in err[0]
