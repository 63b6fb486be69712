"""Property tests: the JAX verifier kernels (geomjax/kernels.py) against the loop reference.

The trusted yardstick is ``tests/reference.py`` (plain NumPy + shapely). Comparisons run
in float64 (``jax.enable_x64`` as a context, so other test modules keep JAX's default)
and must agree exactly on verdicts and per-state flags, and to rtol 1e-9 on cost.

Compile time dominates on the CPU, so every float64 comparison packs to one fixed layout
(``BASE``) and the padding tests to one larger layout (``BIG``); the configurations are a
short fixed list. Random geometry comes from a NumPy Generator seeded by a drawn integer
(hypothesis draws only the structure), so exact floating ties do not occur.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref  # tests/reference.py: tests/ is on sys.path (tests/conftest.py)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from geomjax import kernels as K
from geomjax.batch import SceneArrays, VerifyBatch, pack_batch

# Fixed layouts (B, T, N, M): few distinct shapes -> few compiles.
BASE = dict(pad_batch=4, pad_states=40, pad_verts=12, pad_obstacles=8)
BIG = dict(pad_batch=8, pad_states=64, pad_verts=16, pad_obstacles=12)
MAX_T, MAX_N, MAX_M = 40, 12, 6

COST_RTOL, COST_ATOL = 1e-9, 1e-12

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])

# (kernel config, reference config) pairs exercised by the float64 comparisons.
WEIGHTS = dict(w_b=1.7, w_o=0.6, w_s=2.3, alpha=0.35)
CONFIGS = {
    "exact": (K.KernelConfig(), ref.RefConfig()),
    "vertex": (K.KernelConfig(collision="vertex"), ref.RefConfig(collision="vertex")),
    "paper": (K.KernelConfig.paper(), ref.RefConfig.paper()),
    "exact_dense_weighted": (
        K.KernelConfig(cost_substeps=False, **WEIGHTS),
        ref.RefConfig(cost_substeps=False, **WEIGHTS),
    ),
    "exact_s0": (K.KernelConfig(substeps=0), ref.RefConfig(substeps=0)),
    "exact_s1_weighted": (
        K.KernelConfig(substeps=1, **WEIGHTS), ref.RefConfig(substeps=1, **WEIGHTS)
    ),
    "vertex_s0_dense": (
        K.KernelConfig(collision="vertex", substeps=0, cost_substeps=False),
        ref.RefConfig(collision="vertex", substeps=0, cost_substeps=False),
    ),
    "vertex_s1_weighted": (
        K.KernelConfig(collision="vertex", substeps=1, **WEIGHTS),
        ref.RefConfig(collision="vertex", substeps=1, **WEIGHTS),
    ),
}

KINDS = ("free", "turn", "wall", "leave", "bigstep", "random")


# ----------------------------------------------------------------------------------------
# Case generation


@dataclass
class Case:
    scene: SceneArrays
    states: np.ndarray  # (T, 3)
    kind: str = "hand"


def star_polygon(rng: np.random.Generator, n: int) -> np.ndarray:
    """A simple star-shaped polygon: jittered sorted angles, random radii (<= 0.45)."""
    spacing = 2 * np.pi / n
    ang = np.arange(n) * spacing + rng.uniform(-0.35, 0.35, n) * spacing + rng.uniform(0, 2 * np.pi)
    radius = rng.uniform(0.15, 0.45, n)
    return np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)


def random_rect(rng: np.random.Generator, ws: np.ndarray) -> np.ndarray:
    """A thin wall (vertical or horizontal) or a box somewhere over the workspace."""
    cx = rng.uniform(ws[0], ws[1])
    cy = rng.uniform(ws[2], ws[3])
    if rng.random() < 0.5:
        thick, length = rng.uniform(0.03, 0.15), rng.uniform(1.0, 4.0)
        hw, hh = (thick / 2, length / 2) if rng.random() < 0.5 else (length / 2, thick / 2)
    else:
        hw, hh = rng.uniform(0.15, 0.8, 2)
    return np.array([cx - hw, cx + hw, cy - hh, cy + hh])


def _rect_point_distance(rect, x, y):
    dx = np.maximum(np.maximum(rect[0] - x, 0.0), x - rect[1])
    dy = np.maximum(np.maximum(rect[2] - y, 0.0), y - rect[3])
    return np.hypot(dx, dy)


def _clear_of_path(rect, states, clearance) -> bool:
    """Every centre along the (densely sampled) path is farther than ``clearance``."""
    if len(states) == 1:
        pts = states[:, :2]
    else:
        eta = np.linspace(0.0, 1.0, 41)[:, None]
        seg = states[:-1, None, :2] + eta[None] * (states[1:, None, :2] - states[:-1, None, :2])
        pts = seg.reshape(-1, 2)
    return bool(np.all(_rect_point_distance(rect, pts[:, 0], pts[:, 1]) > clearance))


def _keep_away(rng, obstacles, ws, states, clearance):
    """Resample obstacles that come near the path (drop those that keep failing)."""
    out = []
    for rect in obstacles:
        for _ in range(30):
            if _clear_of_path(rect, states, clearance):
                out.append(rect)
                break
            rect = random_rect(rng, ws)
    return out


def _walk(rng, start, n, step_lin, step_ang, box, direction=None):
    """Random walk of n states, reflected into ``box`` (x0, x1, y0, y1)."""
    states = np.empty((n, 3))
    states[0] = start
    heading = rng.uniform(0, 2 * np.pi) if direction is None else direction
    for h in range(1, n):
        heading += rng.normal(0.0, 0.4) if direction is None else rng.normal(0.0, 0.05)
        length = rng.uniform(0.2, 0.9) * step_lin
        x = states[h - 1, 0] + length * math.cos(heading)
        y = states[h - 1, 1] + length * math.sin(heading)
        if box is not None:
            if not box[0] <= x <= box[1]:
                heading = math.pi - heading
                x = states[h - 1, 0] - (x - states[h - 1, 0])
            if not box[2] <= y <= box[3]:
                heading = -heading
                y = states[h - 1, 1] - (y - states[h - 1, 1])
        states[h, 0], states[h, 1] = x, y
        states[h, 2] = states[h - 1, 2] + rng.uniform(-0.9, 0.9) * step_ang
    return states


def make_case(seed: int, n_verts: int, n_obs: int, n_states: int, kind: str) -> Case:
    rng = np.random.default_rng(seed)
    verts = star_polygon(rng, n_verts)
    radius = float(np.max(np.hypot(verts[:, 0], verts[:, 1])))
    x0, y0 = rng.uniform(-3, 3, 2)
    ws = np.array([x0, x0 + rng.uniform(7, 11), y0, y0 + rng.uniform(5, 9)])
    limits = np.array([rng.uniform(0.25, 0.7), rng.uniform(0.35, 1.2)])
    obstacles = [random_rect(rng, ws) for _ in range(n_obs)]
    margin = radius + 0.1
    inner = np.array([ws[0] + margin, ws[1] - margin, ws[2] + margin, ws[3] - margin])
    start = np.array([rng.uniform(inner[0], inner[1]), rng.uniform(inner[2], inner[3]),
                      rng.uniform(-np.pi, np.pi)])

    if kind in ("free", "turn", "bigstep"):
        states = _walk(rng, start, n_states, limits[0], limits[1], inner)
        if kind == "turn":
            # Headings across +-pi, written raw: 3.0 -> -3.0 (a step of 0.283) or -3.1 ->
            # 3.1 (-0.083), then a steady turn, stored wrapped and with random 2 pi offsets.
            first, second = (3.0, -3.0) if rng.random() < 0.5 else (-3.1, 3.1)
            sign = 1.0 if first > 0 else -1.0
            phi = [first, second]
            unwrapped = first + ref.wrap(second - first)
            for _ in range(2, n_states):
                unwrapped += sign * rng.uniform(0.1, 0.8) * limits[1]
                phi.append(ref.wrap(unwrapped) + 2 * np.pi * rng.integers(-1, 2) * (rng.random() < 0.3))
            states[:, 2] = phi[:n_states]
        if kind == "bigstep" and n_states > 1:
            for h in rng.choice(np.arange(1, n_states), size=min(2, n_states - 1), replace=False):
                if rng.random() < 0.6:  # stretch step h beyond max_step_lin, shift the rest
                    d = states[h, :2] - states[h - 1, :2]
                    d_new = d / np.hypot(*d) * limits[0] * rng.uniform(1.1, 3.0)
                    states[h:, :2] += d_new - d
                else:
                    states[h:, 2] += rng.choice([-1, 1]) * rng.uniform(1.1, 2.5) * limits[1]
        if kind != "bigstep":
            obstacles = _keep_away(rng, obstacles, ws, states, radius + 0.05)
    elif kind == "wall":
        # A thin vertical wall across the workspace, sometimes with a narrow opening, and a
        # path through it along x.
        xc = rng.uniform(ws[0] + 2.5, ws[1] - 2.5)
        thick = rng.uniform(0.03, 0.2)
        yc = rng.uniform(inner[2] + 1, inner[3] - 1)
        if rng.random() < 0.5:
            gap = rng.uniform(0.6, 1.6) * 2 * radius
            walls = [[xc - thick / 2, xc + thick / 2, ws[2] - 1, yc - gap / 2],
                     [xc - thick / 2, xc + thick / 2, yc + gap / 2, ws[3] + 1]]
        else:
            walls = [[xc - thick / 2, xc + thick / 2, ws[2] - 1, ws[3] + 1]]
        obstacles = [np.array(w) for w in walls] + obstacles
        obstacles = obstacles[: max(n_obs, len(walls))]
        n_before = rng.integers(0, n_states) if n_states > 1 else 0
        step = rng.uniform(0.3, 0.95) * limits[0]
        xs = xc - (n_before + rng.uniform(0.2, 1.0)) * step + step * np.arange(n_states)
        ys = yc + np.cumsum(rng.normal(0, 0.02, n_states))
        phis = start[2] + np.cumsum(rng.uniform(-0.3, 0.3, n_states) * limits[1])
        states = np.stack([xs, ys, phis], axis=1)
    elif kind == "leave":
        states = _walk(rng, start, n_states, limits[0], limits[1], None,
                       direction=rng.uniform(0, 2 * np.pi))
    elif kind == "random":
        states = np.stack([rng.uniform(ws[0] - 1, ws[1] + 1, n_states),
                           rng.uniform(ws[2] - 1, ws[3] + 1, n_states),
                           rng.uniform(-10, 10, n_states)], axis=1)
    else:
        raise ValueError(kind)
    obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 4)
    return Case(SceneArrays(verts, obstacles, ws, limits), states, kind)


case_strategy = st.builds(
    make_case,
    seed=st.integers(0, 2**32 - 1),
    n_verts=st.integers(3, MAX_N),
    n_obs=st.integers(0, MAX_M),
    n_states=st.integers(1, MAX_T),
    kind=st.sampled_from(KINDS),
)


def sweep_cases(seed: int, count: int) -> list[Case]:
    """A fixed seeded sweep over every kind (deterministic)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        out.append(make_case(int(rng.integers(2**32)), int(rng.integers(3, MAX_N + 1)),
                             int(rng.integers(0, MAX_M + 1)), int(rng.integers(1, MAX_T + 1)),
                             KINDS[i % len(KINDS)]))
    return out


# ----------------------------------------------------------------------------------------
# Running the kernels and the reference


def pack(cases, dtype=np.float64, pads=None):
    pads = BASE if pads is None else pads
    return pack_batch([c.scene for c in cases], [c.states for c in cases], dtype=dtype, **pads)


def run_kernels(batch: VerifyBatch, cfg: K.KernelConfig, checks: bool = True) -> dict:
    """verify (+ first_failure, state_checks) as NumPy arrays."""
    res = K.verify(batch, cfg)
    out = {name: np.asarray(getattr(res, name))
           for name in ("first_fail_state", "code", "cost", "reward")}
    if checks:
        first, code = K.first_failure(batch, cfg)
        out["ff_first"], out["ff_code"] = np.asarray(first), np.asarray(code)
        out.update({k: np.asarray(v) for k, v in K.state_checks(batch, cfg).items()})
    return out


def kernels_f64(cases, cfg, pads=None, checks=True) -> dict:
    with jax.enable_x64(True):
        batch = pack(cases, np.float64, pads)
        assert batch.states.dtype == jnp.float64
        return run_kernels(batch, cfg, checks)


def reference(case: Case, rcfg) -> dict:
    sc = case.scene
    return ref.reference_verify(sc.workspace, sc.obstacles, sc.verts, sc.limits, case.states, rcfg)


def ref_code(r: dict) -> int:
    return K.VIOLATIONS.index(r["violation"])


def ref_first(r: dict) -> int:
    return -1 if r["first_fail_state"] is None else int(r["first_fail_state"])


def describe(case: Case) -> str:
    sc = case.scene
    return (f"kind={case.kind} N={len(sc.verts)} M={len(sc.obstacles)} T={len(case.states)}\n"
            f"verts={sc.verts.tolist()}\nobstacles={sc.obstacles.tolist()}\n"
            f"workspace={sc.workspace.tolist()} limits={sc.limits.tolist()}\n"
            f"states={case.states.tolist()}")


def assert_matches_reference(cases, out, rcfg, cost_rtol=COST_RTOL, cost_atol=COST_ATOL,
                             checks=True):
    refs = []
    for i, case in enumerate(cases):
        r = reference(case, rcfg)
        refs.append(r)
        t = len(case.states)
        where = f"row {i}: {describe(case)}"
        assert (int(out["first_fail_state"][i]), int(out["code"][i])) == (ref_first(r), ref_code(r)), (
            f"verdict kernel=({out['first_fail_state'][i]}, {K.VIOLATIONS[int(out['code'][i])]}) "
            f"reference=({r['first_fail_state']}, {r['violation']}) {where}")
        np.testing.assert_allclose(out["cost"][i], r["cost"], rtol=cost_rtol, atol=cost_atol,
                                   err_msg=where)
        np.testing.assert_allclose(out["reward"][i], r["reward"], rtol=cost_rtol, atol=cost_atol,
                                   err_msg=where)
        if checks:
            assert (int(out["ff_first"][i]), int(out["ff_code"][i])) == (ref_first(r), ref_code(r)), where
            for name in ("c1", "c2", "c3", "c4"):
                np.testing.assert_array_equal(out[name][i, :t], r[name], err_msg=f"{name} {where}")
                assert not out[name][i, t:].any(), f"{name} set on padded states, {where}"
    return refs


# ----------------------------------------------------------------------------------------
# 1-3. Random mixed batches against the reference, every configuration


@pytest.mark.parametrize("name", list(CONFIGS))
def test_random_batches_match_reference(name):
    cfg, rcfg = CONFIGS[name]

    @settings(max_examples=5, **SETTINGS)
    @given(cases=st.lists(case_strategy, min_size=1, max_size=BASE["pad_batch"]))
    def check(cases):
        out = kernels_f64(cases, cfg)
        assert_matches_reference(cases, out, rcfg)
        # trajectory_cost and reward() are the same numbers as verify's.
        with jax.enable_x64(True):
            np.testing.assert_array_equal(
                np.asarray(K.trajectory_cost(pack(cases), cfg)), out["cost"])
            np.testing.assert_allclose(np.asarray(K.reward(jnp.asarray(out["cost"]), cfg.alpha)),
                                       out["reward"], rtol=1e-15)

    check()


@pytest.mark.parametrize("name", ["exact", "vertex"])
def test_seeded_sweep_covers_every_verdict(name):
    """A fixed sweep of mixed batches: matches the reference, every code occurs, R == 1
    exactly iff feasible (defaults; random cases have no exact contact ties)."""
    cfg, rcfg = CONFIGS[name]
    cases = sweep_cases(1234, 48)
    seen = Counter()
    seen_kinds = Counter()
    for lo in range(0, len(cases), BASE["pad_batch"]):
        chunk = cases[lo: lo + BASE["pad_batch"]]
        out = kernels_f64(chunk, cfg)
        assert_matches_reference(chunk, out, rcfg)
        for i, case in enumerate(chunk):
            code = int(out["code"][i])
            seen[K.VIOLATIONS[code]] += 1
            seen_kinds[(case.kind, K.VIOLATIONS[code])] += 1
            if code == 0:
                assert out["cost"][i] == 0.0 and out["reward"][i] == 1.0, describe(case)
            else:
                assert out["cost"][i] > 0.0 and out["reward"][i] < 1.0, describe(case)
    assert set(seen) == set(K.VIOLATIONS), f"verdicts seen: {dict(seen)}"
    # The heading-wrap trajectories must be feasible at least sometimes (they are built
    # in free space with steps under the limits), else they test nothing.
    assert seen_kinds[("turn", None)] >= 2, dict(seen_kinds)
    assert seen_kinds[("free", None)] >= 2, dict(seen_kinds)


# ----------------------------------------------------------------------------------------
# 4. Padding invariance and garbage in the padding


def _compare(a: dict, b: dict, rows: int, t_lens):
    np.testing.assert_array_equal(a["first_fail_state"][:rows], b["first_fail_state"][:rows])
    np.testing.assert_array_equal(a["code"][:rows], b["code"][:rows])
    np.testing.assert_allclose(a["cost"][:rows], b["cost"][:rows], rtol=1e-12, atol=0)
    np.testing.assert_allclose(a["reward"][:rows], b["reward"][:rows], rtol=1e-12, atol=0)
    if "c1" in a and "c1" in b:
        for name in ("c1", "c2", "c3", "c4"):
            for i, t in enumerate(t_lens):
                np.testing.assert_array_equal(a[name][i, :t], b[name][i, :t])
                assert not b[name][i, t:].any()


def _garbage(batch: VerifyBatch, value: float, rng: np.random.Generator) -> VerifyBatch:
    """Overwrite every padded entry (mask False) with ``value`` and filler rows with NaN.

    ``value`` None writes plausible-looking junk instead: random states, and obstacles
    covering the whole plane (they would collide everywhere were they not masked).
    Filler rows (traj_mask False) get NaN only: huge finite junk there would make all of
    their pairs active and only cost compiles of larger pair buckets (the overflow path
    has its own test).
    """
    real = np.asarray(batch.traj_mask)

    rows = ~real

    def fill(arr, pad):  # pad: bool mask over arr's leading axes
        a = np.array(arr)
        expand = lambda m: np.broadcast_to(m.reshape(m.shape + (1,) * (a.ndim - m.ndim)), a.shape)  # noqa: E731
        junk = rng.uniform(-5, 5, a.shape) if value is None else np.full(a.shape, value)
        a[expand(pad)] = junk[expand(pad)]
        a[expand(rows)] = np.nan
        return jnp.asarray(a, dtype=arr.dtype)

    obs_pad = ~np.asarray(batch.obstacle_mask)
    obstacles = np.array(fill(batch.obstacles, obs_pad))
    if value is None:
        obstacles[obs_pad & real[:, None]] = [-1e3, 1e3, -1e3, 1e3]
    return dataclasses.replace(
        batch,
        states=fill(batch.states, ~np.asarray(batch.state_mask)),
        verts=fill(batch.verts, ~np.asarray(batch.vert_mask)),
        obstacles=jnp.asarray(obstacles, dtype=batch.obstacles.dtype),
        workspace=fill(batch.workspace, np.zeros(len(real), bool)),
        limits=fill(batch.limits, np.zeros(len(real), bool)),
    )


@settings(max_examples=5, **SETTINGS)
@given(cases=st.lists(case_strategy, min_size=1, max_size=BASE["pad_batch"]),
       mode=st.sampled_from(["exact", "vertex"]))
def test_padding_invariance_and_garbage(cases, mode):
    cfg = CONFIGS[mode][0]
    t_lens = [len(c.states) for c in cases]
    base = kernels_f64(cases, cfg, BASE)
    big = kernels_f64(cases, cfg, BIG)
    _compare(base, big, len(cases), t_lens)
    rng = np.random.default_rng(len(cases))
    with jax.enable_x64(True):
        clean = pack(cases, np.float64, BIG)
        for value in (np.nan, 1e6, -1e6, None):
            dirty = _garbage(clean, value, rng)
            out = run_kernels(dirty, cfg, checks=(value is None))
            _compare(big, out, len(cases), t_lens)
            assert np.all(np.isfinite(out["cost"][: len(cases)]))


def test_pair_capacity_overflow_matches_reference(monkeypatch):
    """Many (state, obstacle) pairs near the path and a first pair list of 16 slots: the
    list overflows, is retried larger, and nothing may be dropped."""
    monkeypatch.setattr(K, "_initial_capacity", lambda n_pairs: 16)
    K._CAPACITY.clear()
    rng = np.random.default_rng(31)
    cases = []
    for _ in range(BASE["pad_batch"]):
        verts = star_polygon(rng, int(rng.integers(3, MAX_N + 1)))
        states = np.empty((MAX_T, 3))
        states[:, 0] = 5.0 + 0.3 * np.sin(np.linspace(0, 6, MAX_T)) + rng.normal(0, 0.01, MAX_T)
        states[:, 1] = 4.0 + 0.3 * np.cos(np.linspace(0, 5, MAX_T)) + rng.normal(0, 0.01, MAX_T)
        states[:, 2] = np.cumsum(rng.uniform(-0.3, 0.3, MAX_T))
        # Six small boxes ringed around the path's region, some touching the object.
        ang = np.linspace(0, 2 * np.pi, MAX_M, endpoint=False) + rng.uniform(0, 1)
        cx, cy = 5.0 + rng.uniform(0.5, 0.9, MAX_M) * np.cos(ang), 4.0 + rng.uniform(0.5, 0.9, MAX_M) * np.sin(ang)
        obstacles = np.stack([cx - 0.1, cx + 0.1, cy - 0.1, cy + 0.1], axis=1)
        cases.append(Case(SceneArrays(verts, obstacles, np.array([0.0, 10.0, 0.0, 8.0]),
                                      np.array([1.0, 1.0])), states, "dense"))
    out = kernels_f64(cases, K.KernelConfig())
    assert_matches_reference(cases, out, ref.RefConfig())
    shape = (BASE["pad_batch"], BASE["pad_states"], BASE["pad_verts"], BASE["pad_obstacles"])
    assert max(K._CAPACITY[(shape, 8)]) > 16  # the retry did happen
    K._CAPACITY.clear()


def test_masked_obstacle_in_the_middle():
    """obstacle_mask may have any pattern: a masked row between live ones is ignored."""
    cases = sweep_cases(77, 4)
    with jax.enable_x64(True):
        batch = pack(cases, np.float64)
        obstacles = np.array(batch.obstacles)
        mask = np.array(batch.obstacle_mask)
        # Shift real obstacles up one slot and put a masked cover-all row at slot 0.
        obstacles[:, 1:] = obstacles[:, :-1]
        mask[:, 1:] = mask[:, :-1]
        obstacles[:, 0] = [-1e3, 1e3, -1e3, 1e3]
        mask[:, 0] = False
        shifted = dataclasses.replace(batch, obstacles=jnp.asarray(obstacles),
                                      obstacle_mask=jnp.asarray(mask))
        a = run_kernels(batch, K.KernelConfig(), checks=False)
        b = run_kernels(shifted, K.KernelConfig(), checks=False)
    _compare(a, b, len(cases), [len(c.states) for c in cases])


# ----------------------------------------------------------------------------------------
# 5. The float32 default path


def _stable_cases(count: int) -> list[Case]:
    """Seeded cases whose float64 verdict survives small (1e-4) perturbations: away from
    ties, so float32 rounding cannot flip them."""
    rng = np.random.default_rng(2024)
    cfg = K.KernelConfig()
    picked = []
    kinds = ("free", "wall", "leave", "bigstep", "random", "turn")
    attempt = 0
    while len(picked) < count and attempt < 60:
        kind = kinds[attempt % len(kinds)]
        attempt += 1
        case = make_case(int(rng.integers(2**32)), int(rng.integers(3, MAX_N + 1)),
                         int(rng.integers(0, MAX_M + 1)), int(rng.integers(2, MAX_T + 1)), kind)
        variants = [case] + [
            Case(case.scene, case.states + rng.normal(0.0, 1e-4, case.states.shape), kind)
            for _ in range(BASE["pad_batch"] - 1)]
        out = kernels_f64(variants, cfg, checks=False)
        if len(set(zip(out["first_fail_state"].tolist(), out["code"].tolist(), strict=True))) == 1:
            picked.append(case)
    assert len(picked) == count
    return picked


def test_float32_default_path():
    cases = _stable_cases(8)
    codes = set()
    for lo in range(0, len(cases), BASE["pad_batch"]):
        chunk = cases[lo: lo + BASE["pad_batch"]]
        batch = pack(chunk, dtype=np.float32)  # the default dtype
        assert batch.states.dtype == jnp.float32
        out = run_kernels(batch, K.KernelConfig(), checks=False)
        assert out["cost"].dtype == np.float32
        refs = assert_matches_reference(chunk, out, ref.RefConfig(), cost_rtol=1e-3,
                                        cost_atol=1e-5, checks=False)
        codes |= {ref_code(r) for r in refs}
    assert len(codes) >= 3, codes


# ----------------------------------------------------------------------------------------
# 6. world_vertices, substep_poses, wrap


def test_world_vertices_match_reference():
    rng = np.random.default_rng(5)
    verts = star_polygon(rng, 7)
    poses = np.concatenate([rng.uniform(-5, 5, (2, 5, 2)), rng.uniform(-10, 10, (2, 5, 1))], -1)
    poses[0, 0, 2], poses[0, 1, 2], poses[0, 2, 2] = np.pi, -np.pi, 0.0
    with jax.enable_x64(True):
        got = np.asarray(K.world_vertices(jnp.asarray(poses), jnp.asarray(verts)))
    assert got.shape == (2, 5, 7, 2)
    for idx in np.ndindex(2, 5):
        np.testing.assert_allclose(got[idx], ref.world_vertices(poses[idx], verts),
                                   rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("substeps", [0, 1, 8])
def test_substep_poses_match_reference(substeps):
    rng = np.random.default_rng(substeps)
    states = np.concatenate([rng.uniform(-5, 5, (3, 6, 2)), rng.uniform(-4, 4, (3, 6, 1))], -1)
    states[0, :3, 2] = [3.0, -3.0, 3.1]  # across +-pi both ways
    states[1, :2, 2] = [-3.1, 3.1]
    with jax.enable_x64(True):
        got = np.asarray(K.substep_poses(jnp.asarray(states), substeps))
    assert got.shape == (3, 6, substeps, 3)
    for b in range(3):
        np.testing.assert_array_equal(got[b, 0], np.broadcast_to(states[b, 0], (substeps, 3)))
        for h in range(1, 6):
            np.testing.assert_allclose(got[b, h], ref.substep_poses(states[b, h - 1], states[b, h], substeps),
                                       rtol=1e-14, atol=1e-14)
    if substeps == 8:
        # 3.0 -> -3.0 turns the short way (+0.283), not by -6.
        assert np.all(np.diff(got[0, 1, :, 2]) > 0) and got[0, 1, -1, 2] < 3.0 + 0.3


def test_wrap_matches_reference():
    values = np.array([0.0, np.pi, -np.pi, 3 * np.pi, -6.2, 6.0, -6.0, 1e3, 2 * np.pi])
    with jax.enable_x64(True):
        got = np.asarray(K.wrap(jnp.asarray(values)))
    np.testing.assert_array_equal(got, ref.wrap(values))
    assert got[1] == -np.pi


# ----------------------------------------------------------------------------------------
# 7. Hand-built cases

WS = np.array([-10.0, 10.0, -10.0, 10.0])
SQUARE = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
LIMITS = np.array([1.0, 0.5])
ORIGIN = np.array([[0.0, 0.0, 0.0]])


def hand(obstacles, states, verts=SQUARE, limits=LIMITS, ws=WS) -> Case:
    return Case(SceneArrays(np.asarray(verts, float), np.asarray(obstacles, float).reshape(-1, 4),
                            np.asarray(ws, float), np.asarray(limits, float)),
                np.asarray(states, float).reshape(-1, 3))


def run_hand(cases, name):
    cfg, rcfg = CONFIGS[name]
    out = kernels_f64(cases, cfg)
    assert_matches_reference(cases, out, rcfg)
    return out


def test_edge_over_thin_wall_and_rectangle_inside_polygon():
    """No vertex inside: the vertex test misses both, the exact test catches both."""
    wall = hand([[-0.05, 0.05, -2.0, 2.0]], ORIGIN)  # top and bottom edges cross the wall
    pillar = hand([[-0.1, 0.1, -0.1, 0.1]], ORIGIN)  # the rectangle lies inside the square
    # Rotated by 0.5 rad the vertex (0.5, -0.5) sits at x = 0.679, just beyond the wall
    # x in [0.6, 0.65]: its two edges cross the wall, no vertex is in it.
    tilted = hand([[0.6, 0.65, -3.0, 3.0]], [[0.0, 0.0, 0.5]])
    zero_width = hand([[0.0, 0.0, -2.0, 2.0]], ORIGIN)  # a degenerate (segment) wall
    cases = [wall, pillar, tilted, zero_width]
    for case in cases:
        assert not any(_vertex_in(case, rect) for rect in case.scene.obstacles)
    out = run_hand(cases, "exact")
    assert out["code"].tolist() == [2, 2, 2, 2]
    assert out["first_fail_state"].tolist() == [0, 0, 0, 0]
    assert out["cost"][0] == pytest.approx(2 * 0.1**2, rel=1e-12)  # two edges, 0.1 inside
    assert out["cost"][1] == pytest.approx(4 * 0.4**2, rel=1e-12)  # 4 corners, 0.4 deep
    assert out["cost"][2] > 0.0
    # A zero-width wall: collision with zero cost, the "exact contact tie" of
    # docs/design.md#violation-cost-and-reward.
    assert out["cost"][3] == 0.0 and out["reward"][3] == 1.0
    out = run_hand(cases, "vertex")
    assert out["code"].tolist() == [0, 0, 0, 0]
    assert out["reward"].tolist() == [1.0, 1.0, 1.0, 1.0]
    # A segment wall ending inside the square: its duplicated corner (0, 0.3) counts twice.
    stub = hand([[0.0, 0.0, 0.3, 2.0]], ORIGIN)
    out = run_hand([stub], "exact")
    assert (out["first_fail_state"][0], out["code"][0]) == (0, K.CODE_C2)
    assert out["cost"][0] == pytest.approx(2 * 0.2**2, rel=1e-12)
    out = run_hand([stub], "vertex")
    assert out["code"][0] == 0 and out["reward"][0] == 1.0


def _vertex_in(case, rect):
    world = ref.world_vertices(case.states[0], case.scene.verts)
    return any(rect[0] <= x <= rect[1] and rect[2] <= y <= rect[3] for x, y in world)


@pytest.mark.parametrize("name", ["paper", "vertex", "exact"])
def test_vertex_depth_cost(name):
    """A vertex inside an obstacle costs depth^2 (docs/design.md#the-papers-sign-slip)."""
    case = hand([[0.3, 2.0, 0.4, 3.0]], ORIGIN)  # vertex (0.5, 0.5): depth min(0.2, 1.5, 0.1, 2.5)
    out = run_hand([case], name)
    assert (out["first_fail_state"][0], out["code"][0]) == (0, K.CODE_C2)
    depth2 = (0.5 - 0.4) ** 2
    if name != "exact":
        assert out["cost"][0] == pytest.approx(depth2, rel=1e-12)
    else:  # plus the edges through the corner (0.2 and 0.1 inside) and the rectangle's
        # corner (0.3, 0.4) inside the square, 0.1 from its top edge
        assert out["cost"][0] == pytest.approx(depth2 + 0.2**2 + 0.1**2 + 0.1**2, rel=1e-12)
    assert out["reward"][0] < 1.0


@pytest.mark.parametrize("name", ["exact", "vertex"])
def test_order_of_checks_at_one_index(name):
    big_step_into_box = hand([[3.3, 4.0, 0.3, 1.0]], [[0, 0, 0], [3.0, 0, 0]])  # C4 and C2 at 1
    swept_then_end = hand([[1.2, 1.6, -1.0, 1.0]], [[0, 0, 0], [1.0, 0, 0]],
                          limits=[2.0, 0.5])  # C3 and C2 at 1
    out_and_in = hand([[-11.0, -9.6, -1.0, 1.0]], [[-9.8, 0, 0], [0, 0, 0]],
                      limits=[20.0, 0.5])  # C1 and C2 at 0
    leave_swept = hand([], [[8.0, 0, 0], [9.0, 0, 0.0], [10.2, 0, 0]],
                       limits=[2.0, 0.5])  # C3 and C1 at 2
    cases = [big_step_into_box, swept_then_end, out_and_in, leave_swept]
    out = run_hand(cases, name)
    assert out["first_fail_state"].tolist() == [1, 1, 0, 2]
    assert [K.VIOLATIONS[c] for c in out["code"]] == [
        "step_size", "swept_collision", "out_of_workspace", "swept_collision"]
    assert out["c4"][0, 1] and out["c2"][0, 1]
    assert out["c3"][1, 1] and out["c2"][1, 1]
    assert out["c1"][2, 0] and out["c2"][2, 0]
    assert out["c3"][3, 2] and out["c1"][3, 2]


def test_out_of_workspace_with_edge_only_collision_same_state():
    """C1 and an exact-only C2 (an edge over a wall, no vertex inside) at one state: both
    flags set, and the verdict is out_of_workspace (C1 precedes C2)."""
    at_start = hand([[-0.05, 0.05, -9.9, -9.0]], [[0.0, -9.8, 0.0]])
    later = hand([[-0.05, 0.05, -9.9, -9.0]], [[0.0, -5.0, 0.0], [0.0, -9.8, 0.0]],
                 limits=[10.0, 0.5])
    # With substeps, the step into the wall is a swept collision first.
    for name, second in (("exact_s0", "out_of_workspace"), ("exact", "swept_collision")):
        out = run_hand([at_start, later], name)  # the reference comparison catches it first
        assert out["c1"][0, 0] and out["c2"][0, 0]
        assert out["c1"][1, 1] and out["c2"][1, 1]
        assert [K.VIOLATIONS[c] for c in out["code"][:2]] == ["out_of_workspace", second]
        assert out["first_fail_state"][:2].tolist() == [0, 1]


def test_out_of_workspace_before_collision_without_substeps():
    """S = 0: at h >= 1 C1 precedes C2 (and no swept test exists)."""
    case = hand([[10.1, 11.0, -1.0, 1.0]], [[0, 0, 0], [9.8, 0, 0]], limits=[20.0, 0.5])
    out = run_hand([case], "exact_s0")
    assert (out["first_fail_state"][0], K.VIOLATIONS[out["code"][0]]) == (1, "out_of_workspace")
    assert out["c1"][0, 1] and out["c2"][0, 1] and not out["c3"][0, 1]
    out = run_hand([case], "vertex_s0_dense")
    assert (out["first_fail_state"][0], K.VIOLATIONS[out["code"][0]]) == (1, "out_of_workspace")


def test_single_state_trajectories_and_exact_reward():
    feasible = hand([[3.0, 4.0, 3.0, 4.0]], [[0.0, 0.0, 1.0]])
    outside = hand([], [[9.7, 0.0, 0.0]])
    inside = hand([[-1.0, 1.0, -1.0, 1.0]], ORIGIN)
    turning = hand([], [[0, 0, 3.0], [0.1, 0, -3.0], [0.2, 0, -3.1], [0.3, 0, 3.1]],
                   limits=[1.0, 0.3])  # steps 0.283, -0.1, -0.083: all under 0.3
    for name in ("exact", "vertex"):
        out = run_hand([feasible, outside, inside, turning], name)
        assert out["code"].tolist() == [0, K.CODE_C1, K.CODE_C2, 0]
        assert out["first_fail_state"].tolist() == [-1, 0, 0, -1]
        assert out["reward"][0] == 1.0 and out["reward"][3] == 1.0  # exactly, not approx
        assert out["cost"][0] == 0.0 and out["cost"][3] == 0.0
        assert out["reward"][1] < 1.0 and out["reward"][2] < 1.0
        assert out["cost"][1] == pytest.approx(2 * 0.2**2, rel=1e-12)


# ----------------------------------------------------------------------------------------
# 8. A stream of batches compiles only a few shapes


def test_stream_compiles_few_shapes():
    rng = np.random.default_rng(99)
    cfg = K.KernelConfig(collision="vertex", substeps=4)  # a config no other test compiles
    before = K._dense_stage._cache_size()
    shapes = set()
    for _ in range(30):
        n_b = int(rng.integers(3, 9))
        cases = [make_case(int(rng.integers(2**32)), int(rng.integers(5, 9)), int(rng.integers(3, 5)),
                           int(rng.integers(5, 31)), ("wall", "leave", "bigstep", "random")[int(rng.integers(4))])
                 for _ in range(n_b)]
        batch = pack_batch([c.scene for c in cases], [c.states for c in cases])
        shapes.add(batch.shape)
        res = K.verify(batch, cfg)
        assert res.code.shape == (batch.shape[0],)
        codes = np.asarray(res.code)[:n_b]
        assert np.all((codes >= 0) & (codes < len(K.VIOLATIONS)))
    assert len(shapes) <= 8, shapes
    assert K._dense_stage._cache_size() - before <= len(shapes)
