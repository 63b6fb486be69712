"""Self-test of the loop reference (tests/reference.py).

Hand-computed cases pin the semantics; a seeded random comparison checks the
shapely "exact" geometry against the explicit (Liang-Barsky) version.
"""

import dataclasses
import math

import numpy as np
import pytest
import reference as ref  # tests/reference.py: tests/ is on sys.path (tests/conftest.py)

WS = np.array([-10.0, 10.0, -10.0, 10.0])
SQUARE = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
BAR = np.array([[-2.0, -0.05], [2.0, -0.05], [2.0, 0.05], [-2.0, 0.05]])
LIMITS = np.array([1.0, 0.5])
NO_OBS = np.zeros((0, 4))


# --------------------------------------------------------------------------- basics


def test_wrap_and_kinematics():
    assert ref.wrap(np.pi) == -np.pi
    assert ref.wrap(-np.pi) == -np.pi
    assert ref.wrap(0.0) == 0.0
    assert ref.wrap(-6.2) == pytest.approx(2 * np.pi - 6.2)
    w = ref.world_vertices([1.0, 2.0, np.pi / 2], [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    np.testing.assert_allclose(w, [[1.0, 3.0], [0.0, 2.0], [1.0, 2.0]], atol=1e-15)
    sub = ref.substep_poses([0.0, 0.0, 0.0], [3.0, -3.0, 1.5], 2)
    np.testing.assert_allclose(sub, [[1.0, -1.0, 0.5], [2.0, -2.0, 1.0]])


def test_config():
    c = ref.RefConfig()
    assert (c.collision, c.substeps, c.cost_substeps) == ("exact", 8, True)
    p = ref.RefConfig.paper()
    assert (p.collision, p.cost_substeps, p.substeps) == ("vertex", False, 8)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.substeps = 3  # frozen


def test_boundary_cost_and_check():
    # square at x = 9.7: right vertices at 10.2, 0.2 outside the workspace
    pose = [9.7, 0.0, 0.0]
    assert ref.pose_checks(pose, WS, NO_OBS, SQUARE, "vertex") == (True, False)
    cb, co = ref.pose_cost(pose, WS, NO_OBS, SQUARE, "exact")
    assert cb == pytest.approx(2 * 0.2**2)
    assert co == 0.0
    # exactly on the boundary is inside (closed workspace)
    assert ref.pose_checks([9.5, 0.0, 0.0], WS, NO_OBS, SQUARE, "vertex") == (False, False)


# --------------------------------------------------------------------------- obstacle cost


def test_single_vertex_depth_diamond():
    # square rotated 45 deg: tip vertex at (r, 0), r = sqrt(0.5); obstacle face 0.1 behind the tip
    r = math.sqrt(0.5)
    obs = np.array([[r - 0.1, 5.0, -3.0, 3.0]])
    pose = [0.0, 0.0, np.pi / 4]
    cb, co_v = ref.pose_cost(pose, WS, obs, SQUARE, "vertex")
    assert cb == 0.0
    assert co_v == pytest.approx(0.01)
    # exact adds the two edges entering the obstacle: inside length 0.1*sqrt(2) each
    _, co_e = ref.pose_cost(pose, WS, obs, SQUARE, "exact")
    assert co_e == pytest.approx(0.01 + 2 * 0.02)
    assert ref.pose_checks(pose, WS, obs, SQUARE, "vertex") == (False, True)
    assert ref.pose_checks(pose, WS, obs, SQUARE, "exact") == (False, True)


def test_corner_overlap_square():
    # obstacle corner (0.4, 0.4) inside the square; one vertex (0.5, 0.5) 0.1 inside the obstacle
    obs = np.array([[0.4, 2.0, 0.4, 2.0]])
    pose = [0.0, 0.0, 0.0]
    _, co_v = ref.pose_cost(pose, WS, obs, SQUARE, "vertex")
    assert co_v == pytest.approx(0.01)
    # exact: vertex 0.01 + two edges of inside length 0.1 (0.01 each) + corner depth 0.1 (0.01)
    _, co_e = ref.pose_cost(pose, WS, obs, SQUARE, "exact")
    assert co_e == pytest.approx(0.04)
    assert ref.pose_cost_explicit(pose, WS, obs, SQUARE, "exact")[1] == pytest.approx(0.04)


def test_thin_bar_over_thin_wall():
    wall = np.array([[-0.1, 0.1, -1.0, 1.0]])
    pose = [0.0, 0.0, 0.0]
    assert ref.pose_checks(pose, WS, wall, BAR, "vertex") == (False, False)
    assert ref.pose_checks(pose, WS, wall, BAR, "exact") == (False, True)
    assert ref.pose_cost(pose, WS, wall, BAR, "vertex") == (0.0, 0.0)
    # both long edges have 0.2 inside the wall: 2 * 0.2^2
    _, co = ref.pose_cost(pose, WS, wall, BAR, "exact")
    assert co == pytest.approx(0.08)
    states = np.array([[0.0, 0.0, 0.0]])
    rv = ref.reference_verify(WS, wall, BAR, LIMITS, states, ref.RefConfig(collision="vertex"))
    assert rv["feasible"] and rv["violation"] is None and rv["first_fail_state"] is None
    assert rv["cost"] == 0.0 and rv["reward"] == 1.0
    re = ref.reference_verify(WS, wall, BAR, LIMITS, states, ref.RefConfig())
    assert (re["violation"], re["first_fail_state"]) == ("collision", 0)
    assert re["cost"] == pytest.approx(0.08)
    assert re["reward"] == pytest.approx(1 / 1.08)


def test_rect_inside_polygon():
    # small obstacle entirely inside the square: only the corner terms see it
    obs = np.array([[-0.1, 0.1, -0.1, 0.1]])
    pose = [0.0, 0.0, 0.0]
    assert ref.pose_checks(pose, WS, obs, SQUARE, "vertex") == (False, False)
    assert ref.pose_checks(pose, WS, obs, SQUARE, "exact") == (False, True)
    _, co = ref.pose_cost(pose, WS, obs, SQUARE, "exact")
    assert co == pytest.approx(4 * 0.4**2)
    assert ref.polygon_rect_intersects_explicit(ref.world_vertices(pose, SQUARE), obs[0])


def test_empty_obstacle_row_is_ignored():
    obs = np.array([[0.1, -0.1, -0.1, 0.1]])  # a0 > a1: empty set
    pose = [0.0, 0.0, 0.0]
    assert ref.pose_checks(pose, WS, obs, SQUARE, "exact") == (False, False)
    assert ref.pose_cost(pose, WS, obs, SQUARE, "exact") == (0.0, 0.0)


# --------------------------------------------------------------------------- trajectory


def test_check_order_step_size_before_collision():
    obs = np.array([[4.0, 6.0, -1.0, 1.0]])
    states = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])  # 5 > 1 and ends inside obstacle
    r = ref.reference_verify(WS, obs, SQUARE, LIMITS, states, ref.RefConfig())
    assert (r["violation"], r["first_fail_state"]) == ("step_size", 1)
    assert r["c4"].tolist() == [False, True]
    assert r["c2"].tolist() == [False, True]
    assert r["c1"].tolist() == [False, False]
    assert not r["c3"][0]


def test_check_order_state0_boundary_first():
    obs = np.array([[9.0, 11.0, -1.0, 1.0]])
    states = np.array([[10.0, 0.0, 0.0]])
    r = ref.reference_verify(WS, obs, SQUARE, LIMITS, states, ref.RefConfig())
    assert (r["violation"], r["first_fail_state"]) == ("out_of_workspace", 0)
    assert r["c1"][0] and r["c2"][0]


def test_swept_before_end_state():
    # thin wall between two clear states; the end state is out of the workspace
    ws = np.array([-10.0, 0.9, -10.0, 10.0])
    wall = np.array([[-0.05, 0.05, -5.0, 5.0]])
    tiny = SQUARE * 0.1
    states = np.array([[-0.45, 0.0, 0.0], [0.9, 0.0, 0.0]])
    cfg = ref.RefConfig(collision="vertex", substeps=8)
    r = ref.reference_verify(ws, wall, tiny, np.array([2.0, 1.0]), states, cfg)
    assert r["c3"].tolist() == [False, True]
    assert r["c1"].tolist() == [False, True]
    assert (r["violation"], r["first_fail_state"]) == ("swept_collision", 1)


def test_wrap_small_step_across_pi():
    states = np.array([[0.0, 0.0, 3.1], [0.0, 0.0, -3.1]])
    lim = np.array([1.0, 0.1])
    assert not ref.step_fails(states[0], states[1], lim)
    assert ref.step_cost(states[0], states[1], lim) == 0.0
    sub = ref.substep_poses(states[0], states[1], 8)
    assert np.all(sub[:, 2] > 3.1) and np.all(sub[:, 2] < 3.1 + 0.084)
    r = ref.reference_verify(WS, NO_OBS, SQUARE, lim, states, ref.RefConfig())
    assert r["feasible"] and r["cost"] == 0.0
    # the same heading change the long way would fail with a tighter limit
    assert ref.step_fails(states[0], states[1], np.array([1.0, 0.08]))


def test_step_cost_and_substep_cost_toggle():
    # step of 1.5 with limit 1.0 -> C_s = 0.25; heading change 0.7 with limit 0.5 -> 0.04
    states = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.7]])
    r = ref.reference_verify(WS, NO_OBS, SQUARE, LIMITS, states, ref.RefConfig(w_s=2.0, alpha=0.5))
    assert r["cost"] == pytest.approx(2.0 * 0.29)
    assert r["reward"] == pytest.approx(1 / (1 + 0.5 * 0.58))
    # substep boundary cost is only counted when cost_substeps is on
    ws = np.array([-10.0, 1.0, -10.0, 10.0])
    states = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    off = ref.reference_verify(
        ws, NO_OBS, SQUARE * 3, LIMITS, states, ref.RefConfig(cost_substeps=False)
    )
    on = ref.reference_verify(ws, NO_OBS, SQUARE * 3, LIMITS, states, ref.RefConfig(substeps=3))
    per_pose = 2 * 0.5**2
    assert off["cost"] == pytest.approx(2 * per_pose)
    assert on["cost"] == pytest.approx(5 * per_pose)


# --------------------------------------------------------------------------- random cross-check


def _random_star_polygon(rng, n):
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(0.3, 1.5, n)
    return np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)


def test_random_shapely_vs_explicit():
    rng = np.random.default_rng(12345)
    n_hit = n_miss = n_contained = 0
    for _ in range(600):
        verts = _random_star_polygon(rng, int(rng.integers(3, 9)))
        pose = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-4, 4)])
        world = ref.world_vertices(pose, verts)
        obs = []
        for _ in range(3):
            cx, cy = rng.uniform(-2.5, 2.5, 2)
            hw, hh = rng.uniform(0.02, 1.2, 2)
            obs.append([cx - hw, cx + hw, cy - hh, cy + hh])
        obs = np.array(obs)
        for i in range(obs.shape[0]):
            shp = ref.pose_checks(pose, WS, obs[i : i + 1], verts, "exact")[1]
            exp = ref.polygon_rect_intersects_explicit(world, obs[i])
            assert shp == exp, (verts, pose, obs[i])
            vtx = ref.pose_checks(pose, WS, obs[i : i + 1], verts, "vertex")[1]
            assert (not vtx) or shp  # vertex collision implies exact collision
            n_hit += shp
            n_miss += not shp
            n_contained += shp and not vtx
        c_shp = ref.pose_cost(pose, WS, obs, verts, "exact")
        c_exp = ref.pose_cost_explicit(pose, WS, obs, verts, "exact")
        np.testing.assert_allclose(c_shp, c_exp, rtol=1e-9, atol=1e-12)
    # the sample must exercise all branches
    assert n_hit > 100 and n_miss > 100 and n_contained > 20
