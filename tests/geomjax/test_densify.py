"""Densifier: C4 everywhere, exact waypoints, free corridors feasible, walls fall back,
determinism, a cache that never changes results, and the `narrowpass densify` command."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from support import config_node

from geomjax.densify import Densifier, DensifyConfig, straight_segment, verify_dense
from geomjax.generator import generate_scenes, load_ranges
from geomjax.scene import Scene
from geomjax.verifier import Case, Verifier
from narrowpass.cli import main
from narrowpass.compose import scene_ranges

CONF = Path(__file__).resolve().parents[2] / "conf"
BAR = [[-0.5, -0.1], [0.5, -0.1], [0.5, 0.1], [-0.5, 0.1]]


def wall_scene(opening_y=(1.6, 2.4), height: float = 4.0, scene_id: str = "t-000001") -> Scene:
    """6 x height workspace, one wall at x in [2.8, 3.2] with an opening in y, a 1 x 0.2 bar."""
    lo, hi = opening_y
    return Scene.model_validate({
        "id": scene_id, "split": "id",
        "workspace": {"x": [0.0, 6.0], "y": [0.0, height]},
        "obstacles": [{"x": [2.8, 3.2], "y": [0.0, lo]}, {"x": [2.8, 3.2], "y": [hi, height]}],
        "openings": [{"x": [2.8, 3.2], "y": [lo, hi]}],
        "object": {"name": "bar", "vertices": BAR},
        "start": [1.0, 2.0, 0.0], "goal": [5.0, 2.0, 0.0],
        "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618},
        "waypoints_per_opening": 1,
    })


def c4_ok(scene: Scene, states: np.ndarray) -> bool:
    """Every step within the scene's C4 limits (the verifier's formula, float64)."""
    d = np.diff(states, axis=0)
    lin = np.hypot(d[:, 0], d[:, 1])
    ang = np.abs(np.mod(d[:, 2] + math.pi, 2 * math.pi) - math.pi)
    return bool((lin <= scene.limits.max_step_lin).all() and (ang <= scene.limits.max_step_ang).all())


def check_structure(scene: Scene, waypoints: np.ndarray, dense) -> None:
    """P appears exactly, in order; segment labels match; C4 holds."""
    pts = np.vstack([scene.start, waypoints.reshape(-1, 3), scene.goal])
    assert dense.states.dtype == np.float64 and dense.states.shape[1] == 3
    assert np.array_equal(dense.states[0], pts[0]) and np.array_equal(dense.states[-1], pts[-1])
    assert len(dense.waypoint_index) == len(pts) and len(dense.fallback) == len(pts) - 1
    assert np.array_equal(dense.states[dense.waypoint_index], pts)
    assert dense.segment[0] == 0 and len(dense.segment) == len(dense.states)
    assert (np.diff(dense.segment) >= 0).all()
    for k in range(1, len(pts)):  # segment k holds the states after P[k-1] up to P[k]
        lo, hi = dense.waypoint_index[k - 1], dense.waypoint_index[k]
        assert hi > lo and (dense.segment[lo + 1:hi + 1] == k).all()
    assert c4_ok(scene, dense.states)


@pytest.fixture(scope="module")
def densifier():
    return Densifier()


@pytest.fixture(scope="module")
def scenes():
    ranges = load_ranges(scene_ranges("easy"))  # mechanics, not difficulty
    objects = OmegaConf.to_container(OmegaConf.load(CONF / "objects" / "default.yaml"))
    return list(generate_scenes(ranges, objects, 3, seed=11))


def lattice_plan(densifier: Densifier, scene: Scene, every: int = 7) -> np.ndarray:
    """Waypoints taken from a whole-scene lattice path (feasible by construction)."""
    from geomjax.expert import Expert

    path, _, reason = Expert(densifier=densifier).plan(scene, 1.5)
    assert reason is None
    return np.round(path[every:-every:every], 4)


def test_yaml_defaults_equal_dataclass_defaults():
    from_yaml = DensifyConfig.from_cfg(config_node("densify", "search"))
    assert from_yaml == DensifyConfig()
    local = DensifyConfig.local()
    # The local connector differs from search only in its small, bounded repair.
    assert local.window_margin < 0.1 and local.max_expansions <= 50
    assert {f: getattr(local, f) for f in local.__dataclass_fields__
            if f not in ("window_margin", "max_expansions")} == \
        {f: getattr(from_yaml, f) for f in from_yaml.__dataclass_fields__
         if f not in ("window_margin", "max_expansions")}
    with pytest.raises(ValueError, match="densify.bogus"):
        DensifyConfig.from_cfg({"bogus": 1})
    with pytest.raises(ValueError, match="densify.max_expansions"):
        DensifyConfig.from_cfg({"max_expansions": "many"})
    with pytest.raises(ValueError, match="densify.window_margin"):
        DensifyConfig(window_margin=-1.0)


def test_straight_segment_is_exact_and_within_limits():
    a, b = np.array([0.0, 0.0, 3.0]), np.array([1.0, 0.3, -3.0])  # turns the short way
    states = straight_segment(a, b, 0.25, 0.2618, 0.95)
    assert np.array_equal(states[0], a) and np.array_equal(states[-1], b)
    d = np.diff(states, axis=0)
    assert (np.hypot(d[:, 0], d[:, 1]) <= 0.25).all()
    assert (np.abs(np.mod(d[:, 2] + math.pi, 2 * math.pi) - math.pi) <= 0.2618).all()


def test_plans_obey_c4_pass_through_every_waypoint_and_verify(densifier, scenes):
    """Lattice-derived plans on generated scenes: exact waypoints, C4, feasible (two of the
    three: each costs a whole-scene expert search)."""
    for scene in scenes[:2]:
        wps = lattice_plan(densifier, scene)
        dense = densifier.densify(scene, wps)
        check_structure(scene, wps, dense)
        assert not dense.fallback.any(), dense.reason
        verdict = verify_dense(scene, [dense])[0]
        assert verdict["feasible"], verdict
        assert verdict["first_fail_waypoint"] is None


def test_random_waypoints_keep_structure_and_search_agrees_with_verifier(densifier, scenes):
    """Arbitrary (often bad) waypoints: the structure holds, and where no segment fell back
    the only failures the verifier may find are the waypoints themselves."""
    rng = np.random.default_rng(5)
    scene = scenes[0]
    ws = scene.workspace
    plans = [np.column_stack([rng.uniform(ws.x[0] + 0.5, ws.x[1] - 0.5, 3),
                              rng.uniform(ws.y[0] + 0.5, ws.y[1] - 0.5, 3),
                              rng.uniform(-4, 4, 3)]) for _ in range(3)]
    plans.append(np.zeros((0, 3)))  # no waypoints: P = [start, goal]
    denses = densifier.densify_many(scene, plans)
    for wps, dense in zip(plans, denses, strict=True):
        check_structure(scene, wps, dense)
    for dense, verdict in zip(denses, verify_dense(scene, denses), strict=True):
        if not dense.fallback.any() and not verdict["feasible"]:
            assert verdict["first_fail_state"] in set(dense.waypoint_index.tolist())
            assert verdict["violation"] in ("out_of_workspace", "collision")
        if verdict["feasible"]:
            assert not dense.fallback.any()


def test_segment_in_one_free_corridor_is_feasible(densifier):
    """A turn on the spot and a detour through the opening: planned, feasible, C4."""
    scene = wall_scene()
    turn = np.array([[1.5, 2.0, 1.4]])  # a 1.4 rad turn in free space: several steps
    dense = densifier.densify(scene, turn)
    check_structure(scene, turn, dense)
    assert not dense.fallback.any()
    assert verify_dense(scene, [dense])[0]["feasible"]
    # Straight from (2.2, 1.0) to (3.8, 1.0) runs into the wall; the opening at y 1.6-2.4
    # lies inside the window, so the lattice finds the way round.
    detour = np.array([[2.2, 1.0, 0.0], [3.8, 1.0, 0.0]])
    dense = densifier.densify(scene, detour)
    check_structure(scene, detour, dense)
    assert dense.method[1] == "lattice" and not dense.fallback.any()
    verdict = verify_dense(scene, [dense])[0]
    assert verdict["feasible"], verdict
    straight = straight_segment(detour[0], detour[1], 0.25, 0.2618, 0.95)
    assert not verify_dense(scene, [straight])[0]["feasible"]


def test_segment_through_a_wall_falls_back_and_fails_verification(densifier):
    """Opening far away (outside the window): straight fallback, infeasible, and the
    verdict names the waypoint that ends the bad segment."""
    scene = wall_scene(opening_y=(6.5, 7.5), height=8.0)
    wps = np.array([[2.0, 1.0, 0.0], [4.0, 1.0, 0.0]])
    dense = densifier.densify(scene, wps)
    check_structure(scene, wps, dense)
    assert dense.fallback.tolist() == [False, True, False]
    assert dense.method[1] == "fallback" and dense.reason[1]
    lo, hi = dense.waypoint_index[1], dense.waypoint_index[2]
    expected = straight_segment(wps[0], wps[1], 0.25, 0.2618, 0.95)
    assert np.array_equal(dense.states[lo:hi + 1], expected)
    verdict = verify_dense(scene, [dense])[0]
    assert not verdict["feasible"]
    assert verdict["violation"] in ("collision", "swept_collision")
    assert verdict["first_fail_waypoint"] == 2


def test_deterministic_and_cache_does_not_change_results(scenes):
    """Fresh densifiers, a warm one (other plans first), and densify_many all agree."""
    scene, other = scenes[1], scenes[2]
    rng = np.random.default_rng(0)
    base = lattice_plan(Densifier(), scene)
    plans = [base, base + rng.normal(0.0, 0.05, base.shape), base[::-1].copy()]
    first = [Densifier().densify(scene, p) for p in plans]
    again = [Densifier().densify(scene, p) for p in plans]
    warm = Densifier()
    warm.densify(other, lattice_plan(warm, other))
    warm.densify_many(scene, plans[::-1])  # populate the scene's edges in another order
    warm_out = [warm.densify(scene, p) for p in plans]
    batched = Densifier().densify_many(scene, plans)
    for runs in (again, warm_out, batched):
        for a, b in zip(first, runs, strict=True):
            assert np.array_equal(a.states, b.states)
            assert np.array_equal(a.segment, b.segment)
            assert np.array_equal(a.fallback, b.fallback)
            assert a.method == b.method


def test_verify_dense_matches_the_verifier(densifier, scenes):
    """Fixed-shape verification is the verifier's kernel: the same verdicts."""
    scene = scenes[0]
    plans = [lattice_plan(densifier, scene), np.array([[scene.goal[0], scene.start[1], 0.0]])]
    denses = densifier.densify_many(scene, plans)
    ours = verify_dense(scene, denses)
    theirs = Verifier().verify([Case(scene, d.states, d.segment) for d in denses])
    for a, b in zip(ours, theirs, strict=True):
        assert a.keys() == b.keys()
        for key in ("feasible", "violation", "first_fail_state", "first_fail_waypoint"):
            assert a[key] == b[key]
        assert a["cost"] == pytest.approx(b["cost"], rel=1e-5, abs=1e-7)


def test_bad_waypoints_are_rejected(densifier):
    scene = wall_scene()
    with pytest.raises(ValueError, match="non-finite"):
        densifier.densify(scene, np.array([[1.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        densifier.densify(scene, np.array([[1.0, 2.0]]))


def test_densify_cli_writes_states_and_verdicts_and_names_bad_lines(tmp_path, capsys):
    scene = wall_scene()
    good = {"scene": scene.model_dump(mode="json"), "waypoints": [[3.0, 2.0, 0.0]]}
    wall = {"scene": scene.model_dump(mode="json"), "waypoints": [[3.0, 3.0, 0.0]]}
    cases, out = tmp_path / "cases.jsonl", tmp_path / "dense.jsonl"
    cases.write_text(json.dumps(good) + "\n" + json.dumps(wall) + "\n")
    assert main(["densify", f"input={cases}", f"output={out}"]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == 2
    assert set(rows[0]) == {"id", "states", "segment", "fallback", "method", "feasible",
                            "violation", "first_fail_state", "first_fail_waypoint", "cost",
                            "reward"}
    assert rows[0]["feasible"] and rows[0]["first_fail_waypoint"] is None
    assert rows[0]["states"][0] == list(scene.start) and rows[0]["states"][-1] == list(scene.goal)
    assert len(rows[0]["segment"]) == len(rows[0]["states"]) and len(rows[0]["fallback"]) == 2
    assert not rows[1]["feasible"] and rows[1]["first_fail_waypoint"] in (1, 2)
    # A bad third line: one-line error naming file:line:field, the first two lines kept.
    bad = {"scene": scene.model_dump(mode="json"), "waypoints": [[3.0, 2.0, 0.0], [1, "y", 0]]}
    cases.write_text(cases.read_text() + json.dumps(bad) + "\n")
    assert main(["densify", f"input={cases}", f"output={out}"]) == 2
    err = capsys.readouterr().err
    assert f"{cases}:3:" in err and "field 'waypoints[1]'" in err and "Traceback" not in err
    assert len(out.read_text().splitlines()) == 2
    cases.write_text(json.dumps({"scene": scene.model_dump(mode="json")}) + "\n")
    assert main(["densify", f"input={cases}", f"output={out}"]) == 2
    assert "missing field 'waypoints'" in capsys.readouterr().err
    assert main(["densify", f"input={cases}", f"output={out}", "densify.max_expansions=-3"]) == 2
    assert "densify.max_expansions" in capsys.readouterr().err


def test_workspace_too_large_for_the_lattice_falls_back_with_the_reason():
    big = wall_scene().model_dump(mode="json")
    big["workspace"] = {"x": [0.0, 3000.0], "y": [0.0, 3000.0]}
    scene = Scene.model_validate(big)
    dense = Densifier(DensifyConfig(max_nodes=100_000)).densify(scene, np.array([[3.0, 2.0, 0.0]]))
    check_structure(scene, np.array([[3.0, 2.0, 0.0]]), dense)
    assert dense.fallback.all() and "max_nodes" in dense.reason[0]


def test_lattice_primitives_and_prefilter_agree_with_the_kernels(densifier, scenes):
    """Primitives obey C4 and come in reverse pairs; what the NumPy pre-filter decides
    without the kernels (surely free poses and edges, surely out-of-workspace poses) the
    kernels confirm on a sample."""
    scene = scenes[0]
    lat = densifier.lattice(scene)
    assert (lat.prim_len <= scene.limits.max_step_lin).all()
    assert (np.abs(lat.dk) * lat.dphi <= scene.limits.max_step_ang).all()
    assert (lat.rev[lat.rev] == np.arange(lat.n_prims)).all()
    assert (lat.di[lat.rev] == -lat.di).all() and (lat.dk[lat.rev] == -lat.dk).all()
    rng = np.random.default_rng(3)
    nodes = rng.integers(0, lat.nx * lat.ny * lat.nk, 3000)
    clear, out = lat.state_prefilter(nodes)
    assert clear.sum() > 100 and out.sum() > 100 and not (clear & out).any()
    picked = np.concatenate([nodes[clear][:400], nodes[out][:400]])
    (kernel_free, _), = lat.check_polylines([lat.poses(picked)], exact=False)
    n_clear = min(400, int(clear.sum()))
    assert kernel_free[:n_clear].all() and not kernel_free[n_clear:].any()
    prims = rng.integers(0, lat.n_prims, len(nodes))
    succ, ingrid = lat.successors(nodes)
    rows = np.arange(len(nodes))
    sure = lat.edge_surely_free(nodes, prims) & ingrid[rows, prims]
    a, b = nodes[sure][:400], succ[rows, prims][sure][:400]
    assert len(a) > 100
    lines = [np.stack([p, q]) for p, q in zip(lat.poses(a), lat.poses(b), strict=True)]
    for state_free, step_free in lat.check_polylines(lines, exact=False):
        assert state_free.all() and step_free.all()


def test_per_scene_work_is_cached_and_reused(scenes):
    """The second densify of a plan on the same scene checks no new lattice edges and
    builds no new occupancy; a new scene gets its own lattice."""
    densifier = Densifier(DensifyConfig(cache_scenes=1))
    scene = scenes[2]
    plan = np.array([[scene.openings[0].x[0] - 1.0, scene.start[1] + 0.3, 0.0],
                     [scene.openings[-1].x[1] + 1.0, scene.goal[1] - 0.3, 0.0]])
    first = densifier.densify(scene, plan)
    lat = densifier.lattice(scene)
    edges, states = lat.stats.edges_checked, lat.stats.states_checked
    assert edges > 0  # the plan needed the lattice
    again = densifier.densify(scene, plan)
    assert densifier.lattice(scene) is lat
    assert lat.stats.edges_checked == edges and lat.stats.states_checked == states
    assert np.array_equal(first.states, again.states)
    densifier.densify(scenes[0], plan)  # evicts the first scene (cache_scenes=1)
    assert densifier.lattice(scene) is not lat


def test_a_prefix_is_the_first_segments_of_every_plan_that_continues_it():
    """Guided decoding checks partial plans (to_goal=False): start -> the waypoints so far. Each
    segment is planned on its own, so the prefix's states are the full plan's first segments,
    and a feasible full plan has feasible prefixes; a prefix whose last row collides fails."""
    from geomjax.config import conf_path
    from geomjax.scene import parse_scene
    from geomjax.scoring import PlanScorer

    record = json.loads((conf_path("demo_data") / "demo_train.jsonl").read_text().splitlines()[0])
    scene, wps = parse_scene(record["scene"]), np.asarray(record["waypoints"], float)
    scorer = PlanScorer()
    full = scorer.densifier.densify(scene, wps)
    prefixes = [wps[:m] for m in range(1, len(wps) + 1)]
    dense = scorer.densifier.densify_many(scene, prefixes, to_goal=False)
    for m, d in enumerate(dense, 1):
        end = full.waypoint_index[m]
        np.testing.assert_array_equal(d.states, full.states[: end + 1])
        np.testing.assert_array_equal(d.segment, full.segment[: end + 1])
    scored = scorer.score_groups([(scene, prefixes)], to_goal=False)[0]
    assert all(s.feasible for s in scored)
    bad = wps[:4].copy()
    bad[-1, 1] = scene.obstacles[0].y[0] + 0.05  # inside the first wall's lower block
    bad[-1, 0] = sum(scene.obstacles[0].x) / 2
    (got,) = scorer.score_groups([(scene, [bad])], to_goal=False)[0]
    assert not got.feasible and got.verdict["first_fail_waypoint"] <= 4
    with pytest.raises(ValueError, match="at least one waypoint"):
        scorer.densifier.densify_many(scene, [np.zeros((0, 3))], to_goal=False)
