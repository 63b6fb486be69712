"""Expert: kept demonstrations verify feasible (exact mode) with exactly K x openings
waypoints; extraction places entry / inside / exit; unsolvable scenes are reported."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from support import config_node

from geomjax.densify import Densifier
from geomjax.expert import NO_PATH, Expert, ExpertConfig, extract_indices
from geomjax.generator import generate_scenes, load_ranges
from geomjax.kernels import KernelConfig
from geomjax.scene import Scene
from geomjax.verifier import Case, Verifier
from narrowpass.compose import scene_ranges

CONF = Path(__file__).resolve().parents[2] / "conf"


def generated(split: str, n: int, seed: int) -> list[Scene]:
    ranges = load_ranges(scene_ranges(split))
    objects = OmegaConf.to_container(OmegaConf.load(CONF / "objects" / "default.yaml"))
    return list(generate_scenes(ranges, objects, n, seed))


@pytest.fixture(scope="module")
def expert():
    return Expert(ExpertConfig(), Densifier())


def test_yaml_defaults_equal_dataclass_defaults():
    assert ExpertConfig.from_cfg(config_node("expert")) == ExpertConfig()
    with pytest.raises(ValueError, match="expert.nope"):
        ExpertConfig.from_cfg({"nope": 1})
    with pytest.raises(ValueError, match="expert.entry_distances"):
        ExpertConfig(entry_distances=())


def test_kept_demonstrations_verify_feasible_with_k_per_opening(expert):
    """Fixed generated scenes (the easy distribution: mechanics, under densify=search):
    every kept demonstration, densified again from its rounded waypoints, verifies
    feasible with the verifier in exact mode."""
    scenes = generated("easy", 6, seed=7)
    results = [expert.solve(s) for s in scenes]
    kept = [(s, r) for s, r in zip(scenes, results, strict=True) if r.ok]
    assert sum(r.ok for r in results[:4]) >= 3  # the ID target is >= 95 %; allow one miss here
    for scene, result in kept:
        assert result.reason is None and result.verdict["feasible"]
        assert result.waypoints.shape == (scene.waypoints_per_opening * len(scene.openings), 3)
        assert np.array_equal(result.waypoints, np.round(result.waypoints, 4))
    for result in results:
        if not result.ok:
            assert result.reason and result.waypoints is None
    verifier = Verifier(KernelConfig(collision="exact"))
    fresh = Densifier()  # a cold densifier: the demonstration does not rely on the cache
    cases = []
    for scene, result in kept:
        dense = fresh.densify(scene, result.waypoints)
        assert np.array_equal(dense.states, result.dense.states)
        cases.append(Case(scene, dense.states, dense.segment))
    verdicts = verifier.verify(cases)
    assert all(v["feasible"] for v in verdicts), verdicts


def test_expert_solves_hard_scenes_under_the_local_connector():
    """The default (hard) ID ranges and densify=local: the expert's K-per-opening waypoints
    join with straight interpolation; most layouts are solved (the rest are what scene
    certification rejects), and every solution re-verifies from a cold densifier."""
    from geomjax.densify import DensifyConfig

    local = DensifyConfig.local()
    scenes = generated("id", 4, seed=3)
    results = [Expert(ExpertConfig(), Densifier(local)).solve(s) for s in scenes]
    assert sum(r.ok for r in results) >= 2
    verifier = Verifier(KernelConfig(collision="exact"))
    for scene, result in zip(scenes, results, strict=True):
        if result.ok:
            dense = Densifier(local).densify(scene, result.waypoints)
            assert all(m == "straight" for m in dense.method) or result.verdict["feasible"]
            assert verifier.verify([Case(scene, dense.states, dense.segment)])[0]["feasible"]


def corridor_scene(k: int, second=(1.6, 2.4)) -> Scene:
    """8 x 4 workspace, walls at x = 3 and x = 5 with openings in y, a 1 x 0.2 bar."""
    lo, hi = second
    return Scene.model_validate({
        "id": "t-000002", "split": "id",
        "workspace": {"x": [0.0, 8.0], "y": [0.0, 4.0]},
        "obstacles": [{"x": [2.8, 3.2], "y": [0.0, 1.6]}, {"x": [2.8, 3.2], "y": [2.4, 4.0]},
                      {"x": [4.8, 5.2], "y": [0.0, lo]}, {"x": [4.8, 5.2], "y": [hi, 4.0]}],
        "openings": [{"x": [2.8, 3.2], "y": [1.6, 2.4]}, {"x": [4.8, 5.2], "y": [lo, hi]}],
        "object": {"name": "bar", "vertices": [[-0.5, -0.1], [0.5, -0.1], [0.5, 0.1], [-0.5, 0.1]]},
        "start": [1.0, 2.0, 0.0], "goal": [7.0, 2.0, 0.0],
        "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618},
        "waypoints_per_opening": k,
    })


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_extraction_places_k_ordered_waypoints_per_opening(k):
    scene = corridor_scene(k)
    xs = np.linspace(1.0, 7.0, 61)  # 0.1 m steps along y = 2
    path = np.column_stack([xs, np.full_like(xs, 2.0), np.zeros_like(xs)])
    idx, reason = extract_indices(path, scene, entry_distance=1.0, tolerance=0.05)
    assert reason is None and len(idx) == 2 * k
    assert all(b > a for a, b in zip(idx, idx[1:], strict=False))
    radius = float(np.hypot(0.5, 0.1))
    for o, rect in enumerate(scene.openings):
        picks = path[idx[o * k:(o + 1) * k], 0]
        if k >= 2:  # entry before the wall, exit after it, at least a radius away
            assert picks[0] <= rect.x[0] - radius + 0.1 and picks[-1] >= rect.x[1] + radius - 0.1
        if k % 2 == 1:  # the middle one inside the opening
            assert rect.x[0] <= picks[k // 2] <= rect.x[1]
    # The walls are 1.6 m apart: exit of the first and entry of the second never cross.
    assert path[idx[k - 1], 0] < path[idx[k], 0]


def test_a_path_that_misses_an_opening_is_reported():
    scene = corridor_scene(3)
    xs = np.linspace(1.0, 7.0, 61)
    path = np.column_stack([xs, np.full_like(xs, 3.5), np.zeros_like(xs)])  # through walls, off the openings
    idx, reason = extract_indices(path, scene, entry_distance=1.0, tolerance=0.05)
    assert idx is None and "opening" in reason


def test_unsolvable_scene_is_reported_not_hidden():
    """An opening narrower than the bar is wide: no path; the result says so."""
    scene = corridor_scene(3, second=(1.95, 2.05))
    result = Expert(ExpertConfig(max_expansions=300), Densifier()).solve(scene)
    assert not result.ok and result.reason == NO_PATH
    assert result.waypoints is None and result.dense is None and result.expansions > 0
