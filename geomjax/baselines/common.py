"""Shared parts of the classical planner baselines: result type, configs, interpolation,
and validity checking (batched JAX kernels and an exact NumPy test).

Two ways of deciding "is this state / motion valid", both with the verifier's meaning:

* :class:`KernelChecker` runs :func:`geomjax.kernels.state_checks` (the verifier's own
  kernels) on many states or motions per call. Everything goes in rows of ``row_states``
  consecutive states, ``rows_per_call`` rows a call, with fixed vertex and obstacle
  padding, so a process compiles two kernel programs (the shape the densifier's lattice
  uses, so the two share them). Single states are laid end to end in rows and checked
  with substeps = 0 (c1/c2 are per state; the meaningless steps between them are
  ignored); motions are interpolated at the C4 step limit and laid end to end, rows
  overlapping by one state, so every step and its C3 substeps are checked exactly once.
* :func:`poses_valid` is a plain NumPy exact polygon/rectangle test (vertex in rectangle,
  edge clipping, rectangle corner in polygon), for callers that ask one state at a time
  (OMPL's validity callback), where a kernel call per state would cost milliseconds.

Planning checks use the scene with obstacles grown and the workspace shrunk by a small
``clearance``: a plan then stays that far from every wall, so the float32 rounding of the
kernels can never make the final verification (on the true scene) disagree.

A motion a -> b is valid iff its interpolation :func:`interpolate` (the same function
that builds the returned dense states) passes C1-C4 with the verifier's C3 substeps; the
returned path is the concatenation of those interpolations, so it is valid by
construction, and is still verified once more on the true scene before ``ok`` is set.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from geomjax.batch import SceneArrays, bucket_size, pack_batch
from geomjax.errors import UserError
from geomjax.kernels import KernelConfig, state_checks
from geomjax.scene import Scene
from geomjax.se2 import interpolate
from geomjax.se2 import substeps as substeps_of
from geomjax.shapes import extents

# Stable failure reasons (the evaluation counts them).
TIMEOUT = "timeout"
NO_PATH = "no path"
INVALID_START = "start pose invalid"
INVALID_GOAL = "goal pose invalid"
NOT_VERIFIED = "path failed final verification"


@dataclass(frozen=True)
class PlanResult:
    """One planning attempt.

    ``states`` are dense (T, 3) states start..goal with steps within C4 when ``ok``; when
    not ok they may hold a fallback (the part found, then a straight line to the goal, see
    the planners' ``fallback`` option) so that a caller can still verify and score it, or
    None. ``seconds`` is the wall-clock planning time (one-time JIT compilation excluded,
    reported as ``info["warmup_s"]``).
    """

    ok: bool
    states: np.ndarray | None
    seconds: float
    reason: str | None
    info: dict = field(default_factory=dict)


class PlannerConfigError(UserError, ValueError):
    """A planner setting is wrong; the message names ``baselines.<field>``.

    A :class:`geomjax.errors.UserError`, so the CLI prints it as one line (exit 2).
    """


def config_from_mapping(cls, cfg: Mapping | None, group: str = "baselines"):
    """Build frozen dataclass ``cls`` from a config mapping, checking names and types.

    Unknown keys and values of the wrong type raise PlannerConfigError naming the field,
    so a typo in a YAML file or an override never passes silently.
    """
    from geomjax.config import config_from_mapping as _typed

    return _typed(cls, cfg, group, PlannerConfigError)


# ----------------------------------------------------------------------------------------
# Geometry helpers


def step_limits(scene: Scene, fraction: float) -> tuple[float, float]:
    """(linear, angular) step used for interpolation: ``fraction`` of the C4 limits.

    A fraction below 1 keeps float32 rounding in the verifier from ever tipping a step
    over the limit.
    """
    return scene.limits.max_step_lin * fraction, scene.limits.max_step_ang * fraction


def planning_arrays(scene: Scene, clearance: float) -> SceneArrays:
    """The scene's arrays with obstacles grown and the workspace shrunk by ``clearance``."""
    arrays = SceneArrays.from_scene(scene)
    if clearance == 0:
        return arrays
    grow = np.array([-clearance, clearance, -clearance, clearance])
    return SceneArrays(verts=arrays.verts, obstacles=arrays.obstacles + grow,
                       workspace=arrays.workspace - grow, limits=arrays.limits)


def longest_extent(scene: Scene) -> float:
    """The object's diameter: the room it needs to turn freely (metres)."""
    return extents([tuple(v) for v in scene.object.vertices])[1]


def straight_fallback(prefix: np.ndarray | None, scene: Scene, lin: float, ang: float):
    """``prefix`` (or the start) continued by a straight line to the goal.

    What a failed planner hands back so that its failure can still be verified and scored
    (it normally collides): the same role as the densifier's straight-segment fallback.
    """
    head = np.asarray(scene.start, dtype=np.float64)[None] if prefix is None else prefix
    tail = interpolate(head[-1], scene.goal, lin, ang)
    return np.vstack([head, tail[1:]])


# ----------------------------------------------------------------------------------------
# Exact NumPy check (one state or a few hundred per call)


def poses_valid(poses: np.ndarray, arrays: SceneArrays) -> np.ndarray:
    """(P,) True where the polygon at the pose passes C1 and exact C2 against ``arrays``.

    C1: every vertex in the closed workspace. C2 (exact): the polygon meets a closed
    rectangle iff one of its edges (closed segment) meets it (Liang-Barsky clipping; this
    covers a vertex inside) or the rectangle lies wholly inside the polygon (one corner
    in the polygon, even-odd rule). An AABB broad phase skips far obstacles.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    vx, vy = arrays.verts[:, 0], arrays.verts[:, 1]
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    px = poses[:, 0:1] + c * vx - s * vy
    py = poses[:, 1:2] + s * vx + c * vy
    ws = arrays.workspace
    valid = ((px >= ws[0]) & (px <= ws[1]) & (py >= ws[2]) & (py <= ws[3])).all(axis=1)
    bx0, bx1, by0, by1 = px.min(1), px.max(1), py.min(1), py.max(1)
    for x0, x1, y0, y1 in arrays.obstacles:
        cand = np.flatnonzero(valid & (bx0 <= x1) & (bx1 >= x0) & (by0 <= y1) & (by1 >= y0))
        if len(cand):
            hit = _polygon_meets_rect(px[cand], py[cand], x0, x1, y0, y1)
            valid[cand[hit]] = False
    return valid


def _polygon_meets_rect(px, py, x0, x1, y0, y1) -> np.ndarray:
    """(P,) closed polygons (P, N) world vertices meet the closed rectangle."""
    ax, ay = px, py
    bx, by = np.roll(px, -1, axis=1), np.roll(py, -1, axis=1)
    dx, dy = bx - ax, by - ay
    t0 = np.zeros_like(ax)
    t1 = np.ones_like(ax)
    reject = np.zeros(ax.shape, dtype=bool)
    # Liang-Barsky on the closed segment: constraints p * t <= q for the four slabs.
    for p, q in ((-dx, ax - x0), (dx, x1 - ax), (-dy, ay - y0), (dy, y1 - ay)):
        parallel = p == 0
        reject |= parallel & (q < 0)
        r = q / np.where(parallel, 1.0, p)
        t0 = np.where(~parallel & (p < 0), np.maximum(t0, r), t0)
        t1 = np.where(~parallel & (p > 0), np.minimum(t1, r), t1)
    edge_hit = (~reject & (t0 <= t1)).any(axis=1)
    # Rectangle wholly inside the polygon: its corner (x0, y0) inside (even-odd).
    crosses = (ay > y0) != (by > y0)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = ax + (y0 - ay) * dx / np.where(dy == 0, 1.0, dy)
    inside = (np.sum(crosses & (x0 < xint), axis=1) % 2) == 1
    return edge_hit | inside


def motion_poses(states: np.ndarray, substeps: int) -> np.ndarray:
    """Every pose the verifier tests along dense ``states``: the states and the substeps."""
    return np.vstack([states, substeps_of(states, substeps)])


# ----------------------------------------------------------------------------------------
# Batched kernel checks


@dataclass
class CheckStats:
    """Work counters, reported in PlanResult.info."""

    kernel_calls: int = 0
    states_checked: int = 0
    motions_checked: int = 0


class KernelChecker:
    """C1-C4 with the verifier's kernels, many states or motions per call, one shape.

    ``arrays`` is the (possibly clearance-grown) scene the checks use. The padded shape
    (rows_per_call, row_states, pad_verts, pad_obstacles) is fixed per process, so after
    the first call (see :meth:`warmup`) no call compiles again, except when the kernels'
    pair-list capacity grows.
    """

    def __init__(self, scene: Scene, arrays: SceneArrays, kernel_cfg: KernelConfig, *,
                 row_states: int = 128, rows_per_call: int = 64, pad_verts: int = 12,
                 pad_obstacles: int = 8, dtype: str = "float32"):
        self.scene = scene
        self.arrays = arrays
        self.kernel_cfg = kernel_cfg
        self.row_states = int(row_states)
        self.rows_per_call = int(rows_per_call)
        self.pad_verts = max(int(pad_verts), bucket_size(len(arrays.verts), 4))
        self.pad_obstacles = max(int(pad_obstacles), bucket_size(len(arrays.obstacles)))
        self.dtype = np.float32 if dtype == "float32" else np.float64
        self._state_cfg = replace(kernel_cfg, substeps=0)
        self.stats = CheckStats()

    def _flags(self, rows: Sequence[np.ndarray], cfg: KernelConfig,
               deadline: float | None = None):
        """(R, row_states, 4) flags c1, c2, c3, c4; None if ``deadline`` passed first."""
        t = self.row_states
        out = np.zeros((len(rows), t, 4), dtype=bool)
        for start in range(0, len(rows), self.rows_per_call):
            if deadline is not None and time.perf_counter() > deadline:
                return None
            chunk = rows[start:start + self.rows_per_call]
            batch = pack_batch([self.arrays] * len(chunk), chunk, dtype=self.dtype,
                               pad_batch=self.rows_per_call, pad_states=t,
                               pad_verts=self.pad_verts, pad_obstacles=self.pad_obstacles)
            flags = state_checks(batch, cfg)
            stacked = np.stack([np.asarray(flags[k]) for k in ("c1", "c2", "c3", "c4")], -1)
            out[start:start + len(chunk)] = stacked[: len(chunk)]
            self.stats.kernel_calls += 1
        return out

    def states_valid(self, poses: np.ndarray, deadline: float | None = None):
        """(P,) True where the state passes C1 and C2; None if the deadline passed.

        Runs with substeps = 0: the states are unrelated, and substeps over the junk steps
        between them would only make the broad phase select work for nothing.
        """
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        if len(poses) == 0:
            return np.zeros(0, dtype=bool)
        t = self.row_states
        rows = [poses[s:s + t] for s in range(0, len(poses), t)]
        flags = self._flags(rows, self._state_cfg, deadline)
        if flags is None:
            return None
        self.stats.states_checked += len(poses)
        hit = (flags[..., 0] | flags[..., 1]).reshape(-1)[: len(poses)]
        return ~hit

    def lines_valid(self, lines: Sequence[np.ndarray], deadline: float | None = None):
        """(L,) True where every state of the dense line passes C1, C2 and every step C3, C4.

        The lines are laid end to end (the junk step into each line's first state is
        ignored) and cut into rows overlapping by one state, so each real step is checked
        exactly once. None if the deadline passed.
        """
        if not lines:
            return np.zeros(0, dtype=bool)
        lines = [np.asarray(line, dtype=np.float64).reshape(-1, 3) for line in lines]
        lengths = np.array([len(line) for line in lines])
        seq = np.concatenate(lines)
        t = self.row_states
        starts = list(range(0, max(len(seq) - 1, 1), t - 1))
        rows = [seq[s:s + t] for s in starts]
        flags = self._flags(rows, self.kernel_cfg, deadline)
        if flags is None:
            return None
        state_bad = np.zeros(len(seq), dtype=bool)
        step_bad = np.zeros(len(seq), dtype=bool)  # index h: the step (h-1, h)
        for r, s in enumerate(starts):
            f = flags[r, : len(rows[r])]
            state_bad[s:s + len(f)] |= f[:, 0] | f[:, 1]
            step_bad[s + 1:s + len(f)] |= f[1:, 2] | f[1:, 3]
        offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        step_bad[offsets] = False
        self.stats.motions_checked += len(lines)
        self.stats.states_checked += len(seq)
        return ~np.logical_or.reduceat(state_bad | step_bad, offsets)

    def path_valid(self, states: np.ndarray) -> bool:
        """The dense path passes C1-C4 everywhere (what the verifier calls feasible)."""
        return bool(self.lines_valid([states])[0])

    def warmup(self) -> None:
        """Compile both kernel programs and grow their pair lists on a realistic load.

        Random poses over the workspace, and short motions from them: one-time work per
        process (per padded shape), kept out of the planning time.
        """
        key = (self.row_states, self.rows_per_call, self.pad_verts, self.pad_obstacles,
               self.kernel_cfg, self.dtype)
        if key in _WARM:
            return
        rng = np.random.default_rng(0)
        n = self.row_states * self.rows_per_call
        poses = self._near_walls(rng, n)
        self.states_valid(poses)
        lin, ang = self.scene.limits.max_step_lin, self.scene.limits.max_step_ang
        lines, total = [], 0
        while total < n:
            a = poses[len(lines) % n]
            line = interpolate(a, a + rng.normal(0.0, [0.6, 0.6, 0.8]), lin, ang)
            lines.append(line)
            total += len(line)
        self.lines_valid(lines)
        _WARM.add(key)

    def _near_walls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` random poses whose bodies touch obstacles or the workspace border often.

        The heaviest load the planners put on the kernels' broad phase (roadmaps are
        densest at the openings), so the pair lists reach their working size at warmup.
        """
        ws = self.arrays.workspace
        obst = self.arrays.obstacles
        radius = float(np.sqrt((self.arrays.verts ** 2).sum(1)).max())
        if len(obst):
            pick = obst[rng.integers(len(obst), size=n)]
            x = rng.uniform(pick[:, 0] - radius, pick[:, 1] + radius)
            y = rng.uniform(pick[:, 2] - radius, pick[:, 3] + radius)
        else:
            x, y = rng.uniform(ws[0], ws[1], n), rng.uniform(ws[2], ws[3], n)
        return np.stack([np.clip(x, ws[0], ws[1]), np.clip(y, ws[2], ws[3]),
                         rng.uniform(-math.pi, math.pi, n)], axis=1)


_WARM: set = set()


def true_checker(scene: Scene, kernel_cfg: KernelConfig, template: KernelChecker | None = None):
    """A checker on the true scene (no clearance), same shape as ``template``."""
    arrays = SceneArrays.from_scene(scene)
    if template is None:
        return KernelChecker(scene, arrays, kernel_cfg)
    return KernelChecker(scene, arrays, kernel_cfg, row_states=template.row_states,
                         rows_per_call=template.rows_per_call, pad_verts=template.pad_verts,
                         pad_obstacles=template.pad_obstacles,
                         dtype="float32" if template.dtype == np.float32 else "float64")

