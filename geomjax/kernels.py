"""JAX kernels of the geometric verifier: checks C1-C4, first failure, cost and reward.

Semantics are fixed by docs/design.md ("Verifier semantics", "Violation cost and reward"); the
plain NumPy loop reference in ``tests/reference.py`` implements the same text and the
property tests hold the two together.

Algorithm, chosen by measurement (``make bench``):

1. Dense stage, one pass over the states: the polygon's world AABB at each state and,
   per grid column (state h and the S substeps from h-1), a box that provably holds the
   polygon at every pose of the column (the end boxes grown by the rotation sagitta);
   and the C4 step checks.
2. Gather: fixed-capacity lists (the jax-md neighbour-list pattern: sentinels past the
   count, an overflow count, a retry with a bigger bucket) of the columns whose box
   leaves the workspace and of the (column, obstacle) pairs whose box meets the closed
   rectangle. On realistic plans that is well under 1% of the B*T*M pairs.
3. Pair programs on the lists only: C1 and C_b per pose; vertex in rectangle (both
   modes); in ``exact`` mode edge clipping (Liang-Barsky) and rectangle corners in the
   polygon. 4. Scatter to per-state flags and per-trajectory sums; first failure, cost
   and reward.

Layout: poses or list entries live on the trailing (vector) axis and the small vertex
and obstacle axes are Python loops written out over whole arrays (structure of arrays);
a plain ``vmap`` over per-pose functions, or broadcasting over (obstacle, vertex, pose)
axes, was 13-16x slower on the 2-core CPU. Each trajectory is one ``vmap`` lane of the
dense stage, so scene arrays are per-lane values, never constants: a new scene does not
recompile, only a new bucketed shape (or list capacity) does.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Literal

import jax
import jax.numpy as jnp

from geomjax.batch import BATCH_BUCKETS, VerifyBatch, bucket_pow2
from geomjax.violations import VIOLATIONS  # noqa: F401 - re-exported: the verdict's names

CollisionMode = Literal["exact", "vertex"]

# Violation codes: VIOLATIONS[code] names one (0 = feasible; geomjax/violations.py).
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

    ``states`` and ``prev`` are (..., 3); the pose (or entry) axis stays minor, the one
    XLA vectorises ((K, S+1) would put the 9 substeps there and run several times
    slower). Every pair program and :func:`substep_poses` get their poses here.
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


def _lane_terms(states, state_mask, verts, vert_mask, limits, *, cfg: KernelConfig):
    """Dense stage of one trajectory (a vmap lane): a box per grid column, and C4.

    The box bounds the polygon at every pose of column h (state h and the substeps from
    h-1): C1 can only fail where it leaves the workspace, an obstacle test can only
    succeed where it meets the closed rectangle, so the pair programs run on just those
    columns and pairs. It is built from the two end states alone, not the S substeps:
    a body point moves on the chord between its end positions plus an arc whose
    deviation from its chord (the sagitta) is at most r * dphi^2 / 8 for a point at
    distance <= r from the body origin. So the union of the end boxes grown by that
    sagitta holds every substep, with a rounding margin on top, at 1/(S+1) of the work
    of boxing every pose.
    """
    states, verts = _canonical_padding(states, state_mask, verts, vert_mask)
    prev = _previous(states)
    x, y, phi = states[:, 0], states[:, 1], states[:, 2]
    dx, dy, dphi = x - prev[:, 0], y - prev[:, 1], wrap(phi - prev[:, 2])
    cos, sin = jnp.cos(phi), jnp.sin(phi)
    px, py = _world_vertices(x, y, cos, sin, verts[:, 0], verts[:, 1])
    box = [_stack_min(px), _stack_max(px), _stack_min(py), _stack_max(py)]
    if cfg.substeps > 0:
        radius = jnp.sqrt(jnp.max(jnp.sum(verts * verts, axis=1)))
        eps = jnp.finfo(states.dtype).eps
        margin = (radius * dphi * dphi * 0.125
                  + 64 * eps * (1.0 + radius + jnp.maximum(jnp.abs(x), jnp.abs(y))))
        before = [jnp.concatenate([b[:1], b[:-1]]) for b in box]
        box = [jnp.minimum(box[0], before[0]) - margin, jnp.maximum(box[1], before[1]) + margin,
               jnp.minimum(box[2], before[2]) - margin, jnp.maximum(box[3], before[3]) + margin]
    dlin = jnp.sqrt(dx * dx + dy * dy)
    step_cost = _relu(dlin - limits[0]) ** 2 + _relu(jnp.abs(dphi) - limits[1]) ** 2
    step_fail = (dlin > limits[0]) | (jnp.abs(dphi) > limits[1])
    return jnp.stack(box, axis=-1), step_fail, step_cost


def _edge_data(verts):
    """Per-pair body-frame edge data: edge vectors, lengths, 1/length^2, crossing slopes."""
    vx, vy = verts[0], verts[1]  # row 2 (the vertex mask) is not needed for edges
    n_verts = vx.shape[0]
    nxt = [(n + 1) % n_verts for n in range(n_verts)]
    ex = [vx[nxt[n]] - vx[n] for n in range(n_verts)]
    ey = [vy[nxt[n]] - vy[n] for n in range(n_verts)]
    elen = [jnp.sqrt(ex[n] * ex[n] + ey[n] * ey[n]) for n in range(n_verts)]
    return vx, vy, nxt, ex, ey, elen


# ----------------------------------------------------------------------------------------
# Pair programs. Each works on K compacted entries with the entry as the last (vector)
# axis everywhere: poses (S+1, K), verts (3, N, K) as (x, y, mask), a rectangle (4, K).
# Per-entry values strided along K measured 4x slower.


@jax.jit
def _boundary_pair_terms(gx, gy, gphi, verts, rect):
    """C1 and C_b at every pose of a column whose box leaves the workspace ``rect``.

    C_b: per vertex, (its distance outside the workspace along each axis, summed)^2, the
    paper's boundary penalty; padded vertices are weighted 0.
    """
    vx, vy, vmask = verts[0], verts[1], verts[2]
    x0, x1, y0, y1 = rect[0], rect[1], rect[2], rect[3]
    cos, sin = jnp.cos(gphi), jnp.sin(gphi)
    out = jnp.zeros(gx.shape, bool)
    cost = jnp.zeros_like(gx)
    for n in range(vx.shape[0]):
        px = cos * vx[n] - sin * vy[n] + gx
        py = sin * vx[n] + cos * vy[n] + gy
        out = out | (px < x0) | (px > x1) | (py < y0) | (py > y1)
        delta = _relu(x0 - px) + _relu(px - x1) + _relu(y0 - py) + _relu(py - y1)
        cost = cost + vmask[n] * delta * delta
    return out, cost


@jax.jit
def _vertex_pair_terms(gx, gy, gphi, verts, rect):
    """Polygon vertices in the closed rectangle, and their C_o cost, one pair per lane.

    Layout as :func:`_edge_terms`. Cost: per vertex inside, (distance to the nearest face)^2,
    our reading of the paper's swapped d_s (docs/design.md#the-papers-sign-slip). Padded vertices are copies of the last
    real one, so they are weighted 0 by the per-pair vertex mask (row 2 of ``verts``).
    """
    vx, vy, vmask = verts[0], verts[1], verts[2]
    a0, a1, b0, b1 = rect[0], rect[1], rect[2], rect[3]
    cos, sin = jnp.cos(gphi), jnp.sin(gphi)
    hit = jnp.zeros(gx.shape, bool)
    cost = jnp.zeros_like(gx)
    for n in range(vx.shape[0]):
        px = cos * vx[n] - sin * vy[n] + gx
        py = sin * vx[n] + cos * vy[n] + gy
        inside = (px >= a0) & (px <= a1) & (py >= b0) & (py <= b1)
        hit = hit | inside
        depth = jnp.minimum(jnp.minimum(px - a0, a1 - px), jnp.minimum(py - b0, b1 - py))
        cost = cost + jnp.where(inside, vmask[n] * depth * depth, 0.0)
    return hit, cost


@jax.jit
def _edge_terms(gx, gy, gphi, verts, rect):
    """Polygon edges against the rectangle (Liang-Barsky, closed), one pair per lane.

    Layout as every pair program (see above). Returns (hit, cost) of shape (S+1, K): an
    edge meets the rectangle; sum of (edge length inside)^2.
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


def _compact(mask, capacity: int):
    """Indices of the first ``capacity`` True entries of ``mask`` (flat), the sentinel
    ``mask.size`` after them, and the true count (the caller retries when it overflows)."""
    sentinel = mask.size
    (flat,) = jnp.nonzero(mask.reshape(-1), size=capacity, fill_value=sentinel)
    return flat, jnp.sum(mask, dtype=jnp.int32)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class _Entries:
    """K compacted (trajectory, state) entries with their rectangles and pose columns.

    ``b`` is ``B`` (out of range: dropped by every scatter) on the sentinel slots.
    """

    b: jax.Array
    h: jax.Array
    poses: tuple
    verts: jax.Array
    rect: jax.Array


def _entries(states, vert_rows, flat_bh, rect_of, n_b: int, n_t: int, substeps: int):
    valid = flat_bh < n_b * n_t
    safe = jnp.where(valid, flat_bh, 0)
    b, h = safe // n_t, safe % n_t
    gx, gy, gphi, _ = _pose_grid(states[b, h], states[b, jnp.maximum(h - 1, 0)], substeps)
    return _Entries(b=jnp.where(valid, b, n_b), h=h, poses=(gx, gy, gphi),
                    verts=jnp.transpose(vert_rows[b], (2, 1, 0)), rect=rect_of(b, safe).T)


@partial(jax.jit, static_argnames=("capacity", "substeps"))
def _gather(batch: VerifyBatch, box, *, capacity: tuple[int, int, int], substeps: int):
    """Select the work of the pair programs with the jax-md neighbour-list pattern.

    Fixed-size lists of active entries with sentinel slots past the count and an
    overflow count the caller checks, retrying with larger buckets. Three lists:
    columns whose box leaves the workspace (C1 and C_b), columns whose box meets some
    obstacle, and the (column, obstacle) pairs among those. The obstacle pairs are found
    in two steps (columns, then their M obstacles) because one nonzero over all B*T*M
    pairs cost more than the whole dense stage.
    """
    n_b, n_t, _, n_m = batch.shape
    cap_out, cap_col, cap_pair = capacity
    states, verts = jax.vmap(_canonical_padding)(
        batch.states, batch.state_mask, batch.verts, batch.vert_mask)
    vert_rows = jnp.concatenate(
        [verts, batch.vert_mask[:, :, None].astype(verts.dtype)], axis=2)  # (B, N, 3)
    real = batch.state_mask & batch.traj_mask[:, None]
    ws = batch.workspace[:, None, :]
    leaves = ((box[..., 0] < ws[..., 0]) | (box[..., 1] > ws[..., 1])
              | (box[..., 2] < ws[..., 2]) | (box[..., 3] > ws[..., 3])) & real
    flat_out, n_out = _compact(leaves, cap_out)
    out_entries = _entries(states, vert_rows, flat_out, lambda b, _: batch.workspace[b],
                           n_b, n_t, substeps)

    obs = batch.obstacles
    meets = [((box[..., 0] <= obs[:, None, m, 1]) & (box[..., 1] >= obs[:, None, m, 0])
              & (box[..., 2] <= obs[:, None, m, 3]) & (box[..., 3] >= obs[:, None, m, 2])
              & batch.obstacle_mask[:, None, m] & real) for m in range(n_m)]
    any_meets = meets[0] if n_m else jnp.zeros_like(real)
    for extra in meets[1:]:
        any_meets = any_meets | extra
    flat_col, n_col = _compact(any_meets, cap_col)
    col_ok = flat_col < n_b * n_t
    col = jnp.where(col_ok, flat_col, 0)
    col_meets = jnp.stack(meets, axis=-1).reshape(n_b * n_t, n_m)[col] & col_ok[:, None]
    flat_pair, n_pair = _compact(col_meets, cap_pair)
    pair_ok = flat_pair < cap_col * n_m
    pair_safe = jnp.where(pair_ok, flat_pair, 0)
    flat_bh = jnp.where(pair_ok, col[pair_safe // n_m], n_b * n_t)
    pair_m = pair_safe % n_m
    pair_entries = _entries(states, vert_rows, flat_bh,
                            lambda b, safe: obs[b, pair_m], n_b, n_t, substeps)
    return out_entries, pair_entries, jnp.stack([n_out, n_col, n_pair])


def _fold(entries: _Entries, hit, cost, cost_substeps: bool):
    """Per-entry reductions of (S+1, K) results: hit at the state, hit on a substep, and
    the entry's cost (substeps included per ``cost_substeps``; none at h = 0)."""
    rows = hit.shape[0]
    at_state = hit[0]
    on_sub = jnp.zeros_like(at_state)
    for r in range(1, rows):
        on_sub = on_sub | hit[r]
    sub_cost = jnp.zeros_like(cost[0])
    for r in range(1, rows):
        sub_cost = sub_cost + cost[r]
    use_sub = (entries.h >= 1) & cost_substeps
    return at_state, on_sub & (entries.h >= 1), cost[0] + jnp.where(use_sub, sub_cost, 0.0)


@partial(jax.jit, static_argnames=("cost_substeps",))
def _scatter(out_entries, out_terms, pair_entries, pair_hits, pair_costs, n_states, *,
             cost_substeps: bool):
    """Fold the pair programs' results into per-state flags (B, T) and per-trajectory sums.

    Returns (c1, c2, swept (C3 from C1 or C2 on a substep), cost_b (B,), cost_o (B,)).
    """
    n_b = n_states.shape[0]
    n_t = n_states.shape[1]
    zeros_bt = jnp.zeros((n_b, n_t), bool)
    out_state, out_sub, cost_b = _fold(out_entries, out_terms[0], out_terms[1], cost_substeps)
    hit = pair_hits[0]
    for extra in pair_hits[1:]:
        hit = hit | extra
    cost = pair_costs[0]
    for extra in pair_costs[1:]:
        cost = cost + extra
    hit_state, hit_sub, cost_o = _fold(pair_entries, hit, cost, cost_substeps)
    ob, oh = out_entries.b, out_entries.h
    pb, ph = pair_entries.b, pair_entries.h
    c1 = zeros_bt.at[ob, oh].max(out_state, mode="drop")
    c2 = zeros_bt.at[pb, ph].max(hit_state, mode="drop")
    swept = (zeros_bt.at[ob, oh].max(out_sub, mode="drop")
             | zeros_bt.at[pb, ph].max(hit_sub, mode="drop"))
    dtype = cost_b.dtype
    sum_b = jnp.zeros(n_b, dtype).at[ob].add(cost_b, mode="drop")
    sum_o = jnp.zeros(n_b, dtype).at[pb].add(cost_o, mode="drop")
    return c1, c2, swept, sum_b, sum_o


# The stages are separate jitted programs on purpose. Inside one program XLA fuses the
# dense per-pose work into the reductions that consume it, and XLA's CPU backend emits
# reductions as scalar loops: measured 3x slower than materialising the per-column
# boxes between programs (``optimization_barrier`` did not stop that fusion). Likewise
# the edge test and each corner test fuse well alone but fall off a cliff together (10x),
# so each is its own program over the compacted pairs.


@partial(jax.jit, static_argnames=("cfg",))
def _dense_stage(batch: VerifyBatch, cfg: KernelConfig):
    return jax.vmap(partial(_lane_terms, cfg=cfg))(
        batch.states, batch.state_mask, batch.verts, batch.vert_mask, batch.limits)


@partial(jax.jit, static_argnames=("cfg",))
def _finish_stage(batch: VerifyBatch, c1, c2, swept, sum_b, sum_o, step_fail, step_cost,
                  cfg: KernelConfig):
    """Per-state flags c1..c4 (B, T), first failure, cost and reward."""
    smask = batch.state_mask
    is_step = (jnp.arange(smask.shape[1]) >= 1)[None, :] & smask
    c1 = c1 & smask
    c2 = c2 & smask
    c3 = swept & is_step
    c4 = step_fail & is_step
    cost = (cfg.w_b * sum_b + cfg.w_o * sum_o
            + cfg.w_s * jnp.sum(jnp.where(is_step, step_cost, 0.0), axis=1))
    first, code = _first_failure(c1, c2, c3, c4)
    return (c1, c2, c3, c4), VerifyResult(first, code, cost, reward(cost, cfg.alpha))


def _initial_capacity(n_entries: int) -> int:
    """First guess of a list's size: realistic plans select well under 1/64 of entries."""
    return bucket_pow2(max(n_entries // 64, 256))


def _run(batch: VerifyBatch, cfg: KernelConfig, corners: int):
    """All stages, with each list's capacity grown (and remembered) on overflow.

    The overflow check comes after every program is queued, so the host does not stall
    the pipeline in the common case; an overflow reruns the pair stages with lists
    sized to the counts.
    """
    box, step_fail, step_cost = _dense_stage(batch, cfg)
    key = (batch.shape, cfg.substeps)
    b, t, _, m = batch.shape
    capacity = _CAPACITY.get(key) or (_initial_capacity(b * t), _initial_capacity(b * t),
                                      _initial_capacity(b * t * m // 4))
    while True:
        out_entries, pair_entries, counts = _gather(
            batch, box, capacity=capacity, substeps=cfg.substeps)
        out_terms = _boundary_pair_terms(*out_entries.poses, out_entries.verts,
                                         out_entries.rect)
        pair_args = (*pair_entries.poses, pair_entries.verts, pair_entries.rect)
        results = [_vertex_pair_terms(*pair_args)]
        if cfg.collision == "exact":
            results.append(_edge_terms(*pair_args))
            results += [_corner_terms(*pair_args, corner=c) for c in range(corners)]
        c1, c2, swept, sum_b, sum_o = _scatter(
            out_entries, out_terms, pair_entries, tuple(r[0] for r in results),
            tuple(r[1] for r in results), batch.state_mask, cost_substeps=cfg.cost_substeps)
        counts = [int(c) for c in counts]
        if all(c <= cap for c, cap in zip(counts, capacity, strict=True)):
            break
        capacity = tuple(cap if c <= cap else bucket_pow2(c)
                         for c, cap in zip(counts, capacity, strict=True))
    _CAPACITY[key] = capacity
    return _finish_stage(batch, c1, c2, swept, sum_b, sum_o, step_fail, step_cost, cfg)


def _first_failure(c1, c2, c3, c4):
    """First (index, code) in the check order of docs/design.md#check-order: at each h, C4, C3, C1, then C2."""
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


def selection_counts(batch: VerifyBatch, cfg: KernelConfig = KernelConfig()) -> dict:
    """How much work the broad phase leaves (diagnostics; one chunk of at most 512 rows).

    Columns whose box leaves the workspace, columns whose box meets an obstacle, the
    (column, obstacle) pairs, the totals they are drawn from, and the list capacities
    cached for the shape (None before a verify call on it).
    """
    sub = jax.tree.map(lambda a: a[: BATCH_BUCKETS[-1]], batch)
    b, t, _, m = sub.shape
    box, _, _ = _dense_stage(sub, cfg)
    full = (b * t, b * t, b * t * m)
    *_, counts = _gather(sub, box, capacity=full, substeps=cfg.substeps)
    n_out, n_col, n_pair = (int(c) for c in counts)
    return {"rows": b, "leaving_columns": n_out, "obstacle_columns": n_col,
            "pairs": n_pair, "columns": b * t, "all_pairs": b * t * m,
            "pair_fraction": n_pair / (b * t * m),
            "capacity": _CAPACITY.get((sub.shape, cfg.substeps))}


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
