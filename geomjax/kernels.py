"""JAX kernels of the geometric verifier: checks C1-C4, first failure, cost and reward.

Semantics are fixed by DESIGN.md ("Verifier semantics", "Violation cost and reward"); the
plain NumPy loop reference in ``tests/reference.py`` implements the same text and the
property tests hold the two together.

Layout, chosen by measurement (``make bench``): poses live on the trailing array axes and
the small vertex and obstacle axes are Python loops written out over whole pose arrays
(structure of arrays). XLA then fuses everything into one pass over the poses. A plain
``vmap`` over per-pose functions, or broadcasting over (obstacle, vertex, pose) axes, was
13-16x slower on the 2-core CPU; the unrolled form is also what a GPU wants. Each
trajectory is one ``vmap`` lane, so scene arrays are per-lane values, never constants:
a new scene does not recompile, only a new bucketed shape does.

Every pose of a dense state h is laid out as column h of an (S+1, T) grid: row 0 is the
state itself, rows 1..S are the swept substeps between states h-1 and h.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Literal

import jax
import jax.numpy as jnp

from geomjax.batch import BATCH_BUCKETS, VerifyBatch, bucket_pow2

CollisionMode = Literal["exact", "vertex"]

# Violation codes, in the order of DESIGN.md's verdict strings (0 = feasible).
VIOLATIONS: tuple[str | None, ...] = (
    None,
    "out_of_workspace",
    "collision",
    "swept_collision",
    "step_size",
)
CODE_C1, CODE_C2, CODE_C3, CODE_C4 = 1, 2, 3, 4


@dataclass(frozen=True)
class KernelConfig:
    """Static options of the kernels (hashable: a jit static argument).

    Mirrors the ``verifier`` and ``reward`` config groups; see conf/verifier/*.yaml.
    """

    collision: CollisionMode = "exact"
    substeps: int = 8
    cost_substeps: bool = True
    w_b: float = 1.0
    w_o: float = 1.0
    w_s: float = 1.0
    alpha: float = 1.0

    def __post_init__(self) -> None:
        if self.collision not in ("exact", "vertex"):
            raise ValueError(f"verifier.collision must be 'exact' or 'vertex', got {self.collision!r}")
        if int(self.substeps) != self.substeps or self.substeps < 0:
            raise ValueError(f"verifier.substeps must be a non-negative integer, got {self.substeps!r}")
        for name in ("w_b", "w_o", "w_s", "alpha"):
            value = getattr(self, name)
            if not (value >= 0.0) or value == float("inf"):
                raise ValueError(f"reward.{name} must be a finite number >= 0, got {value!r}")

    @classmethod
    def paper(cls, **overrides) -> KernelConfig:
        """The paper's literal choice: vertex collision test, cost on dense states only."""
        return cls(collision="vertex", cost_substeps=False, **overrides)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class VerifyResult:
    """Per-trajectory verdicts: first failing dense index (-1 if feasible), code, cost, reward."""

    first_fail_state: jax.Array
    code: jax.Array
    cost: jax.Array
    reward: jax.Array


def wrap(angle: jax.Array) -> jax.Array:
    """Map angles to [-pi, pi); the same formula as the reference, so ties agree."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


# ----------------------------------------------------------------------------------------
# Per-trajectory building blocks (one vmap lane; scene arrays are per-lane values).


def _canonical_padding(states, state_mask, verts, vert_mask):
    """Overwrite padding with harmless copies so that padding contents never matter.

    A padded state becomes the last real state (zero-length steps, no NaNs); a padded
    vertex becomes the last real vertex, so edge (n, n+1 mod N_pad) runs over the true
    edges plus zero-length ones and the closing edge stays last-real -> first.
    """
    last_state = states[jnp.maximum(jnp.sum(state_mask) - 1, 0)]
    states = jnp.where(state_mask[:, None], states, last_state)
    last_vert = verts[jnp.maximum(jnp.sum(vert_mask) - 1, 0)]
    verts = jnp.where(vert_mask[:, None], verts, last_vert)
    return states, verts


def _pose_grid(states: jax.Array, prev: jax.Array, substeps: int):
    """(x, y, phi) grids of shape (S+1, ...): poses in row 0, the substeps from prev after.

    ``states`` and ``prev`` are (..., 3); the pose axis stays minor, the one XLA
    vectorises ((T, S+1) would put the 9 substeps there and run several times slower).
    The dense stage and the exact stage both build their poses here, so they agree.
    """
    x, y, phi = states[..., 0], states[..., 1], states[..., 2]
    xp, yp, php = prev[..., 0], prev[..., 1], prev[..., 2]
    dphi = wrap(phi - php)
    eta = jnp.arange(1, substeps + 1, dtype=states.dtype) / (substeps + 1)
    eta = eta.reshape((substeps,) + (1,) * x.ndim)
    gx = jnp.concatenate([x[None], xp[None] + eta * (x - xp)[None]], axis=0)
    gy = jnp.concatenate([y[None], yp[None] + eta * (y - yp)[None]], axis=0)
    gphi = jnp.concatenate([phi[None], php[None] + eta * dphi[None]], axis=0)
    return gx, gy, gphi, (x - xp, y - yp, dphi)


def _previous(states: jax.Array) -> jax.Array:
    """State h-1 for every h (state 0 for h = 0, which makes its substeps degenerate)."""
    return jnp.concatenate([states[:1], states[:-1]], axis=0)


def _relu(v):
    return jnp.maximum(v, 0.0)


def _world_vertices(gx, gy, cos, sin, vx, vy):
    n_verts = vx.shape[0]
    px = [cos * vx[n] - sin * vy[n] + gx for n in range(n_verts)]
    py = [sin * vx[n] + cos * vy[n] + gy for n in range(n_verts)]
    return px, py


def _vertex_terms(gx, gy, gphi, verts, vert_mask, obstacles, obstacle_mask, workspace, w_b, w_o):
    """Dense per-pose work: C1, the vertex test of C2, and the C_b + vertex C_o cost.

    Returns (flags, cost): flags bit 0 = outside the workspace, bit 1 = a vertex in an
    obstacle.
    """
    cos, sin = jnp.cos(gphi), jnp.sin(gphi)
    px, py = _world_vertices(gx, gy, cos, sin, verts[:, 0], verts[:, 1])
    x0, x1, y0, y1 = workspace[0], workspace[1], workspace[2], workspace[3]
    vmask = vert_mask.astype(gx.dtype)
    out = jnp.zeros(gx.shape, bool)
    cost_b = jnp.zeros_like(gx)
    for n in range(len(px)):
        out = out | (px[n] < x0) | (px[n] > x1) | (py[n] < y0) | (py[n] > y1)
        delta = _relu(x0 - px[n]) + _relu(px[n] - x1) + _relu(y0 - py[n]) + _relu(py[n] - y1)
        cost_b = cost_b + vmask[n] * delta * delta
    hit = jnp.zeros(gx.shape, bool)
    cost_o = jnp.zeros_like(gx)
    for m in range(obstacles.shape[0]):
        a0, a1, b0, b1 = obstacles[m, 0], obstacles[m, 1], obstacles[m, 2], obstacles[m, 3]
        live = obstacle_mask[m]
        for n in range(len(px)):
            inside = (px[n] >= a0) & (px[n] <= a1) & (py[n] >= b0) & (py[n] <= b1) & live
            hit = hit | inside
            depth = jnp.minimum(jnp.minimum(px[n] - a0, a1 - px[n]),
                                jnp.minimum(py[n] - b0, b1 - py[n]))
            cost_o = cost_o + jnp.where(inside, vmask[n] * depth * depth, 0.0)
    flags = out.astype(jnp.int8) + 2 * hit.astype(jnp.int8)
    return flags, w_b * cost_b + w_o * cost_o


def _stack_min(arrays):
    acc = arrays[0]
    for a in arrays[1:]:
        acc = jnp.minimum(acc, a)
    return acc


def _stack_max(arrays):
    acc = arrays[0]
    for a in arrays[1:]:
        acc = jnp.maximum(acc, a)
    return acc


def _lane_terms(states, state_mask, verts, vert_mask, obstacles, obstacle_mask, workspace,
                limits, *, cfg: KernelConfig):
    """Dense stage of one trajectory (a vmap lane): vertex-level flags and cost per pose.

    Also returns, per state, the box swept by the pose centres over its grid column,
    grown by the object's radius: a cheap, conservative broad phase for the exact test.
    """
    states, verts = _canonical_padding(states, state_mask, verts, vert_mask)
    gx, gy, gphi, (dx, dy, dphi) = _pose_grid(states, _previous(states), cfg.substeps)
    flags, pose_cost = _vertex_terms(
        gx, gy, gphi, verts, vert_mask, obstacles, obstacle_mask, workspace, cfg.w_b, cfg.w_o)
    dlin = jnp.sqrt(dx * dx + dy * dy)
    step_cost = _relu(dlin - limits[0]) ** 2 + _relu(jnp.abs(dphi) - limits[1]) ** 2
    step_fail = (dlin > limits[0]) | (jnp.abs(dphi) > limits[1])
    radius = jnp.sqrt(jnp.max(jnp.sum(verts * verts, axis=1)))
    rows = range(gx.shape[0])
    # Elementwise over the rows, not a reduce op: XLA's CPU reductions run scalar code.
    centre_box = jnp.stack([
        _stack_min([gx[r] for r in rows]) - radius, _stack_max([gx[r] for r in rows]) + radius,
        _stack_min([gy[r] for r in rows]) - radius, _stack_max([gy[r] for r in rows]) + radius,
    ], axis=1)
    return flags, pose_cost, centre_box, step_fail, step_cost


def _broad_phase(row_box, obstacles, obstacle_mask, state_mask):
    """(B, T, M): the object's box over grid column h meets obstacle m (closed test).

    Where it does not, the polygon cannot meet the rectangle at any pose of that column,
    so the exact edge/corner work is skipped for the pair.
    """
    box = row_box[:, :, None, :]
    rect = obstacles[:, None, :, :]
    return ((box[..., 0] <= rect[..., 1]) & (box[..., 1] >= rect[..., 0])
            & (box[..., 2] <= rect[..., 3]) & (box[..., 3] >= rect[..., 2])
            & obstacle_mask[:, None, :] & state_mask[:, :, None])


def _edge_data(verts):
    """Per-pair body-frame edge data: edge vectors, lengths, 1/length^2, crossing slopes."""
    vx, vy = verts[0], verts[1]
    n_verts = vx.shape[0]
    nxt = [(n + 1) % n_verts for n in range(n_verts)]
    ex = [vx[nxt[n]] - vx[n] for n in range(n_verts)]
    ey = [vy[nxt[n]] - vy[n] for n in range(n_verts)]
    elen = [jnp.sqrt(ex[n] * ex[n] + ey[n] * ey[n]) for n in range(n_verts)]
    return vx, vy, nxt, ex, ey, elen


@jax.jit
def _edge_terms(gx, gy, gphi, verts, rect):
    """Polygon edges against the rectangle (Liang-Barsky, closed), one pair per lane.

    Layout: the K pairs are the last (vector) axis everywhere: poses (S+1, K), verts
    (2, N, K), rect (4, K). Per-pair values strided along K measured 4x slower. Returns (hit, cost) of shape (S+1, K):
    an edge meets the rectangle; sum of (edge length inside)^2.
    """
    vx, vy, _, ex, ey, elen = _edge_data(verts)
    a0, a1, b0, b1 = rect[0], rect[1], rect[2], rect[3]
    cos, sin = jnp.cos(gphi), jnp.sin(gphi)
    tiny = jnp.asarray(jnp.finfo(gx.dtype).tiny, gx.dtype)
    hit = jnp.zeros(gx.shape, bool)
    cost = jnp.zeros_like(gx)
    for n in range(len(ex)):
        px = cos * vx[n] - sin * vy[n] + gx
        py = sin * vx[n] + cos * vy[n] + gy
        # An axis-parallel world edge gets a tiny stand-in direction: its slab parameters
        # then go to +-huge, which reads as "inside the whole slab" or "nowhere", exactly
        # the parallel case of the closed slab test.
        wdx = cos * ex[n] - sin * ey[n]
        wdy = sin * ex[n] + cos * ey[n]
        inv_dx = 1.0 / jnp.where(wdx == 0, tiny, wdx)
        inv_dy = 1.0 / jnp.where(wdy == 0, tiny, wdy)
        ta, tb = (a0 - px) * inv_dx, (a1 - px) * inv_dx
        sa, sb = (b0 - py) * inv_dy, (b1 - py) * inv_dy
        lo = jnp.maximum(jnp.maximum(jnp.minimum(ta, tb), jnp.minimum(sa, sb)), 0.0)
        hi = jnp.minimum(jnp.minimum(jnp.maximum(ta, tb), jnp.maximum(sa, sb)), 1.0)
        hit = hit | (lo <= hi)
        inside_len = _relu(hi - lo) * elen[n]
        cost = cost + inside_len * inside_len
    return hit, cost


@partial(jax.jit, static_argnames=("corner",))
def _corner_terms(gx, gy, gphi, verts, rect, *, corner: int):
    """One rectangle corner against the polygon: inside (crossing number) and its cost.

    Works in the body frame (the corner moves, the polygon's edge data is per pair), with
    the layout of :func:`_edge_terms`. Cost: (distance to the polygon boundary)^2 where
    the corner is inside.
    """
    vx, vy, nxt, ex, ey, elen = _edge_data(verts)
    cx = rect[0] if corner in (0, 3) else rect[1]
    cy = rect[2] if corner in (0, 2) else rect[3]
    cos, sin = jnp.cos(gphi), jnp.sin(gphi)
    rx, ry = cx - gx, cy - gy
    ux = cos * rx + sin * ry
    uy = cos * ry - sin * rx
    crossing = jnp.zeros(gx.shape, bool)
    dist2 = jnp.full(gx.shape, jnp.inf, gx.dtype)
    for n in range(len(ex)):
        inv_l2 = jnp.where(elen[n] > 0, 1.0 / jnp.where(elen[n] > 0, elen[n] ** 2, 1.0), 0.0)
        # Crossing-number slope dx/dy; unused (0) where the edge is horizontal.
        slope = jnp.where(ey[n] != 0, ex[n] / jnp.where(ey[n] != 0, ey[n], 1.0), 0.0)
        straddles = (vy[n] > uy) != (vy[nxt[n]] > uy)
        crossing = crossing ^ (straddles & (ux < vx[n] + (uy - vy[n]) * slope))
        wx, wy = ux - vx[n], uy - vy[n]
        t = jnp.clip((wx * ex[n] + wy * ey[n]) * inv_l2, 0.0, 1.0)
        qx, qy = wx - t * ex[n], wy - t * ey[n]
        dist2 = jnp.minimum(dist2, qx * qx + qy * qy)
    return crossing, jnp.where(crossing, dist2, 0.0)


@partial(jax.jit, static_argnames=("capacity", "substeps"))
def _gather_pairs(batch: VerifyBatch, centre_box, *, capacity: int, substeps: int):
    """Compact the active (state, obstacle) pairs into ``capacity`` slots and their poses.

    The jax-md neighbour-list pattern: a fixed-size list of active pairs with sentinel
    slots past the count, an overflow flag when the list is too short, and a caller that
    retries with a larger bucket. Typical trajectories touch a few per cent of the pairs,
    so the exact test does a few per cent of the dense work.
    """
    states, verts = jax.vmap(_canonical_padding)(
        batch.states, batch.state_mask, batch.verts, batch.vert_mask)
    active = _broad_phase(centre_box, batch.obstacles, batch.obstacle_mask, batch.state_mask)
    n_b, n_t, n_m = active.shape
    count = jnp.sum(active, dtype=jnp.int32)
    sentinel = n_b * n_t * n_m
    (flat,) = jnp.nonzero(active.reshape(-1), size=capacity, fill_value=sentinel)
    valid = flat < sentinel
    safe = jnp.where(valid, flat, 0)
    b, h, m = safe // (n_t * n_m), (safe // n_m) % n_t, safe % n_m
    gx, gy, gphi, _ = _pose_grid(states[b, h], states[b, jnp.maximum(h - 1, 0)], substeps)
    b_out = jnp.where(valid, b, n_b)  # out of range: dropped by the scatter
    pair_verts = jnp.transpose(verts[b], (2, 1, 0))  # (2, N, K)
    pair_rect = batch.obstacles[b, m].T  # (4, K)
    return (gx, gy, gphi, pair_verts, pair_rect), (b_out, h), count > capacity, count


@partial(jax.jit, static_argnames=("w_o",))
def _scatter_pairs(flags, pose_cost, where, hits, costs, *, w_o: float):
    """Fold the pairs' exact hits and costs back onto the (B, S+1, T) grids."""
    b_out, h = where
    hit = hits[0]
    for extra in hits[1:]:
        hit = hit | extra
    cost = costs[0]
    for extra in costs[1:]:
        cost = cost + extra
    # Scatter into a fresh array and OR afterwards: a scatter-max onto ``flags`` itself
    # would turn "outside the workspace" (1) plus "hit" (2) into 2 and lose the C1 bit.
    exact_hit = jnp.zeros_like(flags).at[b_out, :, h].max(hit.T.astype(jnp.int8), mode="drop")
    flags = flags | (2 * exact_hit)
    pose_cost = pose_cost.at[b_out, :, h].add(w_o * cost.T, mode="drop")
    return flags, pose_cost


# The stages are separate jitted programs on purpose. Inside one program XLA fuses the
# dense per-pose work into the reductions that consume it (the sums over states, the any
# over substeps, the min for the first failure), and XLA's CPU backend emits reductions as
# scalar loops: measured 3x slower than materialising the (B, S+1, T) grids between
# programs (``optimization_barrier`` did not stop that fusion). Likewise the edge test and
# each corner test fuse well alone but fall off a cliff together (10x), so each is its own
# program over the compacted pairs.


@partial(jax.jit, static_argnames=("cfg",))
def _dense_stage(batch: VerifyBatch, cfg: KernelConfig):
    return jax.vmap(partial(_lane_terms, cfg=cfg))(*_lanes(batch))


@partial(jax.jit, static_argnames=("cfg",))
def _finish_stage(batch: VerifyBatch, flags, pose_cost, step_fail, step_cost, cfg: KernelConfig):
    """Per-state flags c1..c4 (B, T), first failure, cost and reward from the grids."""
    smask = batch.state_mask
    is_step = (jnp.arange(smask.shape[1]) >= 1)[None, :] & smask
    c1 = (flags[:, 0, :] & 1).astype(bool) & smask
    c2 = (flags[:, 0, :] & 2).astype(bool) & smask
    c3 = jnp.any(flags[:, 1:, :] > 0, axis=1) & is_step
    c4 = step_fail & is_step
    state_w = smask.astype(pose_cost.dtype)
    sub_w = (is_step & cfg.cost_substeps).astype(pose_cost.dtype)
    cost = (jnp.sum(pose_cost[:, 0, :] * state_w, axis=1)
            + jnp.sum(pose_cost[:, 1:, :] * sub_w[:, None, :], axis=(1, 2))
            + cfg.w_s * jnp.sum(jnp.where(is_step, step_cost, 0.0), axis=1))
    first, code = _first_failure(c1, c2, c3, c4)
    return (c1, c2, c3, c4), VerifyResult(first, code, cost, reward(cost, cfg.alpha))


def _run(batch: VerifyBatch, cfg: KernelConfig, corners: int):
    """All three stages, with the exact stage's pair capacity grown on overflow."""
    flags, pose_cost, centre_box, step_fail, step_cost = _dense_stage(batch, cfg)
    if cfg.collision == "exact":
        key = (batch.shape, cfg.substeps, corners)
        b, t, _, m = batch.shape
        capacity = _CAPACITY.get(key, bucket_pow2(max(b * t * m // 16, 256)))
        while True:
            pairs, where, overflow, count = _gather_pairs(
                batch, centre_box, capacity=capacity, substeps=cfg.substeps)
            if not bool(overflow):
                break
            capacity = bucket_pow2(int(count))
        _CAPACITY[key] = capacity
        edge_hit, edge_cost = _edge_terms(*pairs)
        corner_terms = [_corner_terms(*pairs, corner=c) for c in range(corners)]
        flags, pose_cost = _scatter_pairs(
            flags, pose_cost, where, (edge_hit, *[c[0] for c in corner_terms]),
            (edge_cost, *[c[1] for c in corner_terms]), w_o=cfg.w_o)
    return _finish_stage(batch, flags, pose_cost, step_fail, step_cost, cfg)


def _first_failure(c1, c2, c3, c4):
    """First (index, code) in DESIGN.md order: at each h, C4, C3, C1, then C2."""
    code = jnp.where(c4, CODE_C4, jnp.where(c3, CODE_C3, jnp.where(c1, CODE_C1,
                     jnp.where(c2, CODE_C2, 0)))).astype(jnp.int32)
    # One min-reduction over a key that orders by index and carries the code: cheaper on
    # the CPU than argmax (a variadic reduce) followed by a gather.
    n_states = code.shape[-1]
    index = jnp.arange(n_states, dtype=jnp.int32)
    key = jnp.where(code > 0, index * 8 + code, n_states * 8)
    first_key = jnp.min(key, axis=-1)
    failed = first_key < n_states * 8
    return jnp.where(failed, first_key // 8, -1), jnp.where(failed, first_key % 8, 0)


def _lanes(batch: VerifyBatch):
    return (batch.states, batch.state_mask, batch.verts, batch.vert_mask, batch.obstacles,
            batch.obstacle_mask, batch.workspace, batch.limits)


# ----------------------------------------------------------------------------------------
# Public batched kernels. The exact stage's pair capacity is a static shape; a per-shape
# cache remembers the last one that fitted, so a steady stream of batches compiles once
# per bucket and runs each program once per batch.

_CAPACITY: dict[tuple, int] = {}


def _chunked(batch: VerifyBatch, cfg: KernelConfig, corners: int):
    """Run :func:`_run` over batch-axis chunks of the largest bucket, then concatenate.

    A batch of any multiple of the bucket reuses the one compiled shape.
    """
    size = BATCH_BUCKETS[-1]
    n = batch.states.shape[0]
    if n <= size or n % size:
        return _run(batch, cfg, corners)
    parts = [_run(jax.tree.map(lambda a, i=i: a[i:i + size], batch), cfg, corners)
             for i in range(0, n, size)]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *parts)


def verify(batch: VerifyBatch, cfg: KernelConfig = KernelConfig()) -> VerifyResult:
    """First failure, cost and reward of every trajectory (B,)."""
    return _chunked(batch, cfg, corners=4)[1]


def first_failure(batch: VerifyBatch, cfg: KernelConfig = KernelConfig()):
    """(first failing dense index or -1, violation code) per trajectory, no cost work."""
    result = _chunked(batch, cfg, corners=1)[1]
    return result.first_fail_state, result.code


def state_checks(batch: VerifyBatch, cfg: KernelConfig = KernelConfig()) -> dict[str, jax.Array]:
    """Per-state flags (B, T): c1 boundary, c2 collision, c3 swept, c4 step size.

    c3 and c4 of state h describe the step (h-1, h); both are False at h = 0 and on padding.
    """
    c1, c2, c3, c4 = _chunked(batch, cfg, corners=1)[0]
    return {"c1": c1, "c2": c2, "c3": c3, "c4": c4}


def trajectory_cost(batch: VerifyBatch, cfg: KernelConfig = KernelConfig()) -> jax.Array:
    """Violation cost C(tau) of every trajectory (B,)."""
    return verify(batch, cfg).cost


def reward(cost: jax.Array, alpha: float) -> jax.Array:
    """R = 1 / (1 + alpha C): 1 exactly at zero cost, towards 0 as the cost grows."""
    return 1.0 / (1.0 + alpha * cost)


@jax.jit
def world_vertices(poses: jax.Array, verts: jax.Array) -> jax.Array:
    """World-frame vertices p_n = R(phi) v_n + t: poses (..., 3), verts (N, 2) -> (..., N, 2)."""
    cos = jnp.cos(poses[..., 2])[..., None]
    sin = jnp.sin(poses[..., 2])[..., None]
    px = cos * verts[:, 0] - sin * verts[:, 1] + poses[..., 0:1]
    py = sin * verts[:, 0] + cos * verts[:, 1] + poses[..., 1:2]
    return jnp.stack([px, py], axis=-1)


@partial(jax.jit, static_argnames=("substeps",))
def substep_poses(states: jax.Array, substeps: int) -> jax.Array:
    """C3 substeps (..., T, S, 3): row h holds the S poses between states h-1 and h.

    Row 0 repeats state 0 (it has no predecessor and is never checked).
    """

    def one(traj):
        gx, gy, gphi, _ = _pose_grid(traj, _previous(traj), substeps)
        return jnp.stack([gx[1:].T, gy[1:].T, gphi[1:].T], axis=-1)

    flat = states.reshape((-1,) + states.shape[-2:])
    return jax.vmap(one)(flat).reshape(states.shape[:-1] + (substeps, 3))
