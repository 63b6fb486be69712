"""Difficulty measures and the opening baselines (issue 9): hand-built scenes, hand
computations; a slot narrower than the heading-0 cross-section defeats the corridor-centre
heuristic under the local connector, and the expert still solves it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from geomjax.baselines.openings import opening_best_heading_waypoints, opening_centres_waypoints
from geomjax.densify import Densifier, DensifyConfig, verify_dense
from geomjax.difficulty import (
    best_heading,
    heading0_cross_section,
    heading_grid,
    intervals,
    scene_difficulty,
)
from geomjax.expert import Expert, ExpertConfig
from geomjax.kernels import KernelConfig
from geomjax.scene import Scene
from geomjax.shapes import build_shape

CONF = Path(__file__).resolve().parents[2] / "conf"
OBJECTS = OmegaConf.to_container(OmegaConf.load(CONF / "objects" / "default.yaml"))


def door_scene(name: str, walls: list[tuple[float, float, float, float]], width=10.0, height=6.0,
               start=(1.2, 3.0, 0.0), goal=(8.8, 3.0, 0.0)) -> Scene:
    """Walls (x0, x1, slot y0, slot y1), each a door of two rectangles."""
    obstacles, openings = [], []
    for x0, x1, y0, y1 in walls:
        obstacles += [{"x": [x0, x1], "y": [0.0, y0]}, {"x": [x0, x1], "y": [y1, height]}]
        openings.append({"x": [x0, x1], "y": [y0, y1]})
    return Scene.model_validate({
        "id": "hand", "split": "id", "workspace": {"x": [0.0, width], "y": [0.0, height]},
        "obstacles": obstacles, "openings": openings,
        "object": {"name": name, "vertices": [list(v) for v in build_shape(name, OBJECTS[name])]},
        "start": list(start), "goal": list(goal),
        "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618}, "waypoints_per_opening": 3})


def test_measures_equal_a_hand_computation():
    """bar 1.4 x 0.3 through a 2 m thick wall, slot 0.5: at fixed heading phi it passes iff
    its y extent 1.4 |sin phi| + 0.3 |cos phi| <= 0.5, i.e. |phi| <= 0.1438 (or near pi)."""
    scene = door_scene("bar", [(3.0, 5.0, 2.75, 3.25), (6.0, 6.2, 2.6, 3.4)])
    d = scene_difficulty(scene)
    assert d["heading0_cross_section"] == pytest.approx(0.3)
    assert d["longest_extent"] == pytest.approx(math.hypot(1.4, 0.3), abs=1e-3)
    first, second = d["openings"]
    assert first["slot_ratio"] == pytest.approx(0.5 / 0.3, abs=1e-4)
    assert first["wall_thickness"] == pytest.approx(2.0)
    assert first["gap"] == pytest.approx(1.0)
    assert first["gap_ratio"] == pytest.approx(1.0 / math.hypot(1.4, 0.3), abs=1e-3)
    assert first["offset_ratio"] == pytest.approx(0.0)
    limit = 0.1438  # root of 1.4 sin + 0.3 cos = 0.5
    step = math.radians(5.0)
    (lo, hi), (lo2, hi2) = first["headings"]
    assert -limit - step <= lo <= -limit + step and limit - step <= hi <= limit + step
    assert hi2 <= -math.pi + limit + step and lo2 >= math.pi - limit - step  # the run through pi
    assert first["best_heading"] == pytest.approx(0.0, abs=1e-9)
    assert d["constant_heading"] is True
    assert d["min_slot_ratio"] == pytest.approx(0.5 / 0.3, abs=1e-4)


def test_heading_runs_and_best_heading():
    grid = heading_grid(math.pi / 4)  # -pi, -3pi/4, ..., 3pi/4
    mask = np.array([1, 0, 0, 1, 1, 1, 0, 1], dtype=bool)
    assert intervals(mask, grid) == [[pytest.approx(-math.pi / 4), pytest.approx(math.pi / 4)],
                                     [pytest.approx(3 * math.pi / 4), pytest.approx(-math.pi)]]
    assert best_heading(mask, grid) == pytest.approx(0.0)
    assert heading0_cross_section(np.array(build_shape("I", OBJECTS["I"]))) == pytest.approx(1.0)


@pytest.fixture(scope="module")
def local():
    return Densifier(DensifyConfig.local())


def test_narrow_slot_defeats_corridor_centres_but_not_the_expert(local):
    """A T (heading-0 cross-section 1.0) and a thin wall whose slot is 0.9 wide: at heading 0
    the cross bar cannot pass; tilted, the thin wall can be threaded."""
    scene = door_scene("T", [(4.0, 4.08, 2.55, 3.45)])
    d = scene_difficulty(scene)
    assert d["openings"][0]["slot_ratio"] < 1
    kernel = KernelConfig(collision="exact")
    centres = opening_centres_waypoints(scene)
    assert centres.shape == (3, 3) and np.allclose(centres[:, 1], 3.0) and np.allclose(centres[:, 2], 0)
    assert not verify_dense(scene, [local.densify(scene, centres)], kernel)[0]["feasible"]
    result = Expert(ExpertConfig(), local).solve(scene)
    assert result.ok, result.reason
    assert result.waypoints.shape == (3, 3)
    assert verify_dense(scene, [local.densify(scene, result.waypoints)], kernel)[0]["feasible"]
    best = opening_best_heading_waypoints(scene)
    assert best.shape == (3, 3) and abs(best[0, 2]) > 0.05  # tilted, not heading 0


def test_difficulty_figure_is_written(local, tmp_path):
    from narrowpass.viz.difficulty_plot import save_difficulty_figure
    from narrowpass.viz.plot import Plan

    scene = door_scene("T", [(4.0, 4.08, 2.55, 3.45), (5.2, 5.5, 2.4, 3.6)])
    kernel = KernelConfig(collision="exact")
    plans = []
    for label, wps in (("opening_centres", opening_centres_waypoints(scene)),
                       ("opening_best_heading", opening_best_heading_waypoints(scene))):
        dense = local.densify(scene, wps)
        plans.append(Plan(scene=scene, waypoints=wps, states=dense.states, label=label,
                          verdict=verify_dense(scene, [dense], kernel)[0]))
    out = save_difficulty_figure([scene], plans, tmp_path / "difficulty.png")
    assert out.exists() and out.stat().st_size > 10_000
