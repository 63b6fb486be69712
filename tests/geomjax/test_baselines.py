"""Classical planner baselines (geomjax/baselines): every ok plan verifies, budgets,
determinism, the exact NumPy check against the kernels, configs.

Compile time dominates on the CPU: the planners use one fixed kernel shape (compiled
once per process), and every plan is verified in one :class:`Verifier` call at the end
of the module fixture (one more compile), not plan by plan.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from support import config_node

from geomjax.baselines import PLANNERS, PlannerConfigError, make_planner
from geomjax.baselines.common import (
    NO_PATH,
    TIMEOUT,
    KernelChecker,
    motion_poses,
    planning_arrays,
    poses_valid,
)
from geomjax.baselines.prm import PRMConfig, PRMSubgoalPlanner, subgoal_regions, travel_axes
from geomjax.baselines.rrt import OMPLUnavailableError, RRTConfig, ompl_available
from geomjax.batch import SceneArrays
from geomjax.generator import generate_scenes, load_ranges
from geomjax.kernels import KernelConfig
from geomjax.scene import Scene
from geomjax.se2 import interpolate, wrap
from geomjax.verifier import Case, Verifier
from narrowpass.compose import compose, scene_ranges

HAVE_OMPL = ompl_available()
NO_OMPL = "ompl is not installed (pip install ompl==2.0.1): rrtconnect is optional"
BAR = [[-0.7, -0.15], [0.7, -0.15], [0.7, 0.15], [-0.7, 0.15]]


def hand_scene(opening_y=(1.5, 4.5), obj=BAR, name="bar", sid="easy") -> Scene:
    """A 10 x 6 workspace with one wall at x in [4.6, 5.0] and the given opening."""
    y0, y1 = opening_y
    return Scene.model_validate({
        "id": sid, "split": "id",
        "workspace": {"x": [0.0, 10.0], "y": [0.0, 6.0]},
        "obstacles": [{"x": [4.6, 5.0], "y": [0.0, y0]}, {"x": [4.6, 5.0], "y": [y1, 6.0]}],
        "openings": [{"x": [4.6, 5.0], "y": [y0, y1]}],
        "object": {"name": name, "vertices": obj},
        "start": [1.5, 3.0, 0.3], "goal": [8.5, 2.5, -0.2],
        "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618},
        "waypoints_per_opening": 3,
    })


def yaml_cfg(name: str) -> dict:
    return config_node("baselines", name)


@pytest.fixture(scope="module")
def scenes() -> list[Scene]:
    objects = compose("scenes_cmd", []).objects
    out = []
    for split in ("id", "ood"):
        out += list(generate_scenes(load_ranges(scene_ranges(split)), objects, 1, seed=3))
    return out


@pytest.fixture(scope="module")
def runs(scenes):
    """Plans of both planners on the generated scenes and the easy scene, all verified.

    Every kernel test depends on it, so the planners' warmup grows the kernels' pair lists
    once, before any other load (each growth is a compile).
    """
    planners = {"prm_subgoal": make_planner("prm_subgoal", yaml_cfg("prm_subgoal"))}
    planners["prm_subgoal"].warmup(scenes[0])
    if HAVE_OMPL:
        planners["rrtconnect"] = make_planner("rrtconnect", yaml_cfg("rrtconnect"))
    cases, keys = [], []
    results = {}
    for name, planner in planners.items():
        # RRT-Connect takes seconds a generated scene (PRM well under one): the ID one is enough for it
        for scene in [*scenes, hand_scene()] if name == "prm_subgoal" else [scenes[0], hand_scene()]:
            res = planner.plan(scene, seed=0)
            results[(name, scene.id)] = (scene, res)
            if res.states is not None:
                cases.append(Case(scene, res.states))
                keys.append((name, scene.id))
    verdicts = dict(zip(keys, Verifier(KernelConfig()).verify(cases), strict=True))
    return planners, results, verdicts


# ----------------------------------------------------------------------------------------
# Geometry helpers


def test_interpolate_obeys_step_limits_and_ends_exactly():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.uniform([-5, -5, -math.pi], [5, 5, math.pi])
        b = rng.uniform([-5, -5, -math.pi], [5, 5, math.pi])
        line = interpolate(a, b, 0.2, 0.25)
        assert np.allclose(line[0], a) and np.allclose(line[-1, :2], b[:2])
        assert abs(wrap(line[-1, 2] - b[2])) < 1e-9
        steps = np.diff(line, axis=0)
        assert np.hypot(steps[:, 0], steps[:, 1]).max() <= 0.2 + 1e-12
        assert np.abs(wrap(steps[:, 2])).max() <= 0.25 + 1e-12
        # se2.interpolate: both ends exactly as given, headings unwrapped in between
        np.testing.assert_array_equal(line[0], a)
        np.testing.assert_array_equal(line[-1], b)
        # Heading moves along the shorter arc, monotonically.
        turn = wrap(steps[:, 2])
        assert np.all(turn * np.sign(wrap(b[2] - a[2])) >= -1e-12)


def test_numpy_check_agrees_with_kernels(runs, scenes):
    """The RRT callback's exact NumPy test and the verifier's kernels, pose by pose."""
    rng = np.random.default_rng(1)
    for scene in scenes:
        arrays = SceneArrays.from_scene(scene)
        ws = arrays.workspace
        n = 4000
        poses = np.stack([rng.uniform(ws[0], ws[1], n), rng.uniform(ws[2], ws[3], n),
                          rng.uniform(-math.pi, math.pi, n)], axis=1)
        kernel = KernelChecker(scene, arrays, KernelConfig()).states_valid(poses)
        numpy = poses_valid(poses, arrays)
        assert 0.1 < numpy.mean() < 0.95  # a mix of valid and invalid poses
        np.testing.assert_array_equal(kernel, numpy)


def test_numpy_check_sees_edge_over_thin_wall():
    """Exact mode: a bar lying across a thin wall with no vertex inside it collides."""
    scene = hand_scene()
    arrays = SceneArrays.from_scene(scene)
    across = np.array([[4.8, 0.5, 0.0]])  # bar from x 4.1 to 5.5 through the wall at y 0.5
    assert not poses_valid(across, arrays)[0]
    assert poses_valid(np.array([[4.8, 3.0, 0.0]]), arrays)[0]  # in the opening
    assert not poses_valid(np.array([[0.2, 3.0, 0.0]]), arrays)[0]  # leaves the workspace


def test_motion_check_agrees_with_kernels(runs, scenes):
    """Motions: kernel lines_valid == NumPy test of every dense state and C3 substep."""
    rng = np.random.default_rng(2)
    scene = scenes[0]
    arrays = planning_arrays(scene, 0.0)
    chk = KernelChecker(scene, arrays, KernelConfig())
    ws = arrays.workspace
    lines = []
    for _ in range(300):
        a = rng.uniform([ws[0], ws[2], -math.pi], [ws[1], ws[3], math.pi])
        b = a + rng.normal(0.0, [0.8, 0.8, 1.0])
        lines.append(interpolate(a, b, 0.245, 0.256))
    kernel = chk.lines_valid(lines)
    numpy = np.array([poses_valid(motion_poses(line, 8), arrays).all() for line in lines])
    assert 0.1 < numpy.mean() < 0.95
    np.testing.assert_array_equal(kernel, numpy)


def test_subgoal_regions_lie_past_each_exit(scenes):
    for scene in scenes:
        assert travel_axes(scene) == [(0, 1.0)] * len(scene.openings)
        for opening, region in zip(scene.openings, subgoal_regions(scene, (0.05, 0.6)),
                                   strict=True):
            x0, x1, y0, y1 = region.box
            assert opening.x[1] < x0 < x1 and (y0, y1) == opening.y


# ----------------------------------------------------------------------------------------
# Planners


def test_every_ok_plan_verifies_feasible(runs):
    _, results, verdicts = runs
    assert results, "no plans were run"
    for key, (scene, res) in results.items():
        if not res.ok:
            continue
        assert verdicts[key]["feasible"], (key, verdicts[key])
        assert np.allclose(res.states[0], scene.start)
        assert np.allclose(res.states[-1, :2], scene.goal[:2])
        assert abs(wrap(res.states[-1, 2] - scene.goal[2])) < 1e-9
        assert res.seconds > 0 and res.reason is None


def test_easy_scene_is_solved_by_prm(runs):
    _, results, verdicts = runs
    _, res = results[("prm_subgoal", "easy")]
    assert res.ok, res.reason
    assert verdicts[("prm_subgoal", "easy")]["feasible"]
    assert res.info["legs"] == 2 and res.info["edges_valid"] > 0


@pytest.mark.skipif(not HAVE_OMPL, reason=NO_OMPL)
def test_easy_scene_is_solved_by_rrtconnect(runs):
    _, results, verdicts = runs
    _, res = results[("rrtconnect", "easy")]
    assert res.ok, res.reason
    assert verdicts[("rrtconnect", "easy")]["feasible"]
    assert res.info["motion_checks"] > 0


def test_prm_is_deterministic_given_seed(runs, scenes):
    planners, results, _ = runs
    scene = hand_scene()
    again = planners["prm_subgoal"].plan(scene, seed=0)
    first = results[("prm_subgoal", "easy")][1]
    np.testing.assert_array_equal(again.states, first.states)
    other = planners["prm_subgoal"].plan(scene, seed=1)
    assert other.ok
    assert other.states.shape != first.states.shape or not np.array_equal(other.states,
                                                                         first.states)


@pytest.mark.skipif(not HAVE_OMPL, reason=NO_OMPL)
def test_rrtconnect_is_deterministic_given_seed(runs, scenes):
    planners, results, _ = runs
    scene = hand_scene()  # tens of state checks, not thousands: the same test at a tenth of the time
    first = results[("rrtconnect", scene.id)][1]
    again = planners["rrtconnect"].plan(scene, seed=0)
    np.testing.assert_array_equal(again.states, first.states)
    assert again.info["state_checks"] == first.info["state_checks"]
    # Another seed grows other trees (simplification may still end on the same path).
    other = planners["rrtconnect"].plan(scene, seed=5)
    assert (other.info["state_checks"], other.info["motion_checks"]) != (
        first.info["state_checks"], first.info["motion_checks"])


def test_prm_respects_time_budget(runs, scenes):
    planner = PRMSubgoalPlanner({**yaml_cfg("prm_subgoal"), "time_budget_s": 0.001})
    res = planner.plan(scenes[0], seed=0)
    assert not res.ok and res.reason == TIMEOUT
    assert res.seconds < 0.001 + 1.0
    # The fallback still runs start -> goal, for scoring, and fails verification.
    assert np.allclose(res.states[0], scenes[0].start)
    assert np.allclose(res.states[-1, :2], scenes[0].goal[:2])


@pytest.mark.skipif(not HAVE_OMPL, reason=NO_OMPL)
def test_rrtconnect_respects_time_budget(runs, scenes):
    planner = make_planner("rrtconnect", {**yaml_cfg("rrtconnect"), "time_budget_s": 0.02})
    res = planner.plan(scenes[1], seed=0)
    assert res.ok or res.reason == TIMEOUT
    assert res.seconds < 0.02 + 1.5


def test_prm_reports_a_leg_it_cannot_solve(runs):
    """An opening narrower than the object: the first leg fails, with the leg named."""
    scene = hand_scene(opening_y=(2.9, 3.1), sid="blocked")
    planner = PRMSubgoalPlanner({**yaml_cfg("prm_subgoal"), "max_rounds": 1,
                                 "samples_per_round": 200})
    res = planner.plan(scene, seed=0)
    assert not res.ok and res.reason == f"{NO_PATH} (leg 1 of 2)"
    assert res.info["legs"] == 0
    assert res.states is not None and len(res.states) > 2


def test_rrtconnect_without_ompl_raises_import_error(monkeypatch):
    for mod in ("ompl", "ompl.base", "ompl.geometric", "ompl.util"):
        monkeypatch.setitem(sys.modules, mod, None)
    with pytest.raises(ImportError, match="pip install ompl") as err:
        make_planner("rrtconnect")
    assert isinstance(err.value, OMPLUnavailableError)


# ----------------------------------------------------------------------------------------
# Configs


@pytest.mark.parametrize("name,cls", [("prm_subgoal", PRMConfig), ("rrtconnect", RRTConfig)])
def test_yaml_configs_load_and_comment_every_field(name, cls):
    cfg = yaml_cfg(name)  # the ConfigStore node: the dataclass's defaults
    assert cfg["name"] == name and name in PLANNERS
    assert set(cfg) == {f for f in cls.__dataclass_fields__}
    for f in cls.__dataclass_fields__.values():
        assert f.metadata.get("help"), f"{cls.__name__}.{f.name}: field without a help text"


def test_bad_settings_name_the_field():
    with pytest.raises(PlannerConfigError, match="baselines.samples_per_rnd: unknown"):
        PRMSubgoalPlanner({"samples_per_rnd": 3})
    with pytest.raises(PlannerConfigError, match="baselines.k_neighbors: invalid"):
        PRMSubgoalPlanner({"k_neighbors": 0})
    with pytest.raises(PlannerConfigError, match="baselines.max_rounds: bad value"):
        PRMSubgoalPlanner({"max_rounds": 2.5})
    with pytest.raises(PlannerConfigError, match="unknown planner"):
        make_planner("rrt_star")


def test_travel_axis_follows_the_wall_even_when_openings_zig_zag():
    """A y offset between openings larger than the gap must not turn the axis to y."""
    scene = Scene.model_validate({
        "id": "zz", "split": "id", "workspace": {"x": [0.0, 8.0], "y": [0.0, 8.0]},
        "obstacles": [{"x": [3.0, 3.05], "y": [0.0, 1.0]}, {"x": [3.0, 3.05], "y": [1.8, 8.0]},
                      {"x": [3.6, 3.65], "y": [0.0, 5.0]}, {"x": [3.6, 3.65], "y": [5.8, 8.0]}],
        "openings": [{"x": [3.0, 3.05], "y": [1.0, 1.8]}, {"x": [3.6, 3.65], "y": [5.0, 5.8]}],
        "object": {"name": "bar", "vertices": [[-0.3, -0.1], [0.3, -0.1], [0.3, 0.1], [-0.3, 0.1]]},
        "start": [1.0, 1.4, 0.0], "goal": [7.0, 5.4, 0.0],
        "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618}, "waypoints_per_opening": 1})
    assert travel_axes(scene) == [(0, 1.0), (0, 1.0)]
