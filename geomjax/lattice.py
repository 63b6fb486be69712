"""SE(2) lattice search core shared by the densifier and the expert.

One :class:`SceneLattice` per scene holds a grid of poses (x, y, phi) anchored at the
workspace's lower-left corner, motion primitives that obey C4, and what is known about
the scene on that grid: which poses are free (computed for the whole grid at once, the
first time the scene is seen) and which primitive edges are swept-free (computed lazily,
in large batches, as searches reach them). Both are pure functions of the scene and the
lattice config, so sharing one lattice between searches (the G completions of a prompt,
the expert and its densification) can change how fast a result comes, never the result.

Every collision decision comes from :func:`geomjax.kernels.state_checks`, the verifier's
own kernels, called on fixed-shape batches (few compiles, dispatch cost amortised over
thousands of poses). A NumPy pre-filter only skips kernel calls where the answer is
certain: a pose whose rotated vertex box is clear of every (grown) obstacle and inside the
(shrunk) workspace is free, and one whose vertex box leaves the shrunk workspace is out of
it (a vertex attains the box's extreme).

Lattice checks use the scene with obstacles grown and the workspace shrunk by a small
``clearance``: a lattice path then stays that far from every wall, so float32 rounding in
the kernels can never make the final verification disagree with the search. Connections
to the exact waypoints (which the user chooses and may put anywhere) are checked against
the true scene with ``connector_clearance`` (default 0) instead.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, replace

import numpy as np

from geomjax.batch import SceneArrays, bucket_size, pack_batch
from geomjax.densify_config import LatticeConfig  # noqa: F401 - its home; re-exported
from geomjax.kernels import KernelConfig, state_checks
from geomjax.scene import Scene
from geomjax.se2 import TWO_PI, wrap

UNKNOWN, FREE, BLOCKED = 0, 1, 2
# Pre-filter tolerance (m): a float64 box test decides only with this much room to spare,
# far above float32 rounding of the kernels' vertex positions.
_PREFILTER_TOL = 1e-5


class LatticeTooLarge(ValueError):
    """The scene needs more lattice nodes than ``max_nodes`` even at the coarsest cells."""


@dataclass
class SearchResult:
    """Outcome of one A* run: the node path (source first) or None with the reason."""

    path: list[int] | None
    expansions: int
    reason: str | None
    cost: float = math.inf


@dataclass
class LatticeStats:
    """Work counters (for benchmarks and tests of the cache)."""

    kernel_calls: int = 0
    kernel_rows: int = 0
    edges_checked: int = 0
    edges_prefiltered: int = 0
    states_checked: int = 0


def grown_arrays(scene: Scene, margin: float) -> SceneArrays:
    """The scene's kernel arrays with obstacles grown and the workspace shrunk by ``margin``."""
    arrays = SceneArrays.from_scene(scene)
    if margin == 0:
        return arrays
    grow = np.array([-margin, margin, -margin, margin])
    return SceneArrays(verts=arrays.verts, obstacles=arrays.obstacles + grow,
                       workspace=arrays.workspace - grow, limits=arrays.limits)


def _vertex_box(verts: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """(len(phi), 4) boxes (x0, x1, y0, y1) of the body's vertices rotated by ``phi``."""
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    px = c * verts[None, :, 0] - s * verts[None, :, 1]
    py = s * verts[None, :, 0] + c * verts[None, :, 1]
    return np.stack([px.min(1), px.max(1), py.min(1), py.max(1)], axis=1)


class SceneLattice:
    """The lattice of one scene: grid, primitives, pose occupancy, lazily checked edges."""

    def __init__(self, scene: Scene, cfg: LatticeConfig, kernel_cfg: KernelConfig):
        self.scene = scene
        self.cfg = cfg
        self.kernel_cfg = kernel_cfg
        self.stats = LatticeStats()
        self._dtype = np.float32 if cfg.dtype == "float32" else np.float64
        self.lattice_arrays = grown_arrays(scene, cfg.clearance)
        self.exact_arrays = grown_arrays(scene, cfg.connector_clearance)
        self._pad_verts = max(cfg.pad_verts, bucket_size(len(scene.object.vertices), 4))
        self._pad_obstacles = max(cfg.pad_obstacles, bucket_size(len(scene.obstacles)))
        self.lin_limit = scene.limits.max_step_lin * cfg.step_fraction
        self.ang_limit = scene.limits.max_step_ang * cfg.step_fraction
        self._build_grid()
        self._build_primitives()
        self._build_occupancy()
        n_nodes = self.nx * self.ny * self.nk
        # np.zeros maps untouched pages lazily: only the edges searches reach cost memory.
        self.edge_state = np.zeros((n_nodes, self.n_prims), dtype=np.int8)
        self.edges_done = np.zeros(n_nodes, dtype=bool)

    # ------------------------------------------------------------------------------------
    # Grid and primitives

    def _build_grid(self) -> None:
        ws = self.scene.workspace
        width, height = ws.x[1] - ws.x[0], ws.y[1] - ws.y[0]
        # Enough headings that one heading step is within the rotation limit.
        nk = max(self.cfg.headings, math.ceil(TWO_PI / self.ang_limit))
        self.nk = -(-nk // 4) * 4  # a multiple of 4: headings 0, +-pi/2, -pi exist
        self.res = min(self.cfg.xy_resolution, self.lin_limit)
        cells = lambda r: (math.floor(width / r + 1e-9) + 1) * (math.floor(height / r + 1e-9) + 1)  # noqa: E731
        if cells(self.res) * self.nk > self.cfg.max_nodes:
            # A huge workspace: coarser cells (never beyond one C4 step) keep memory bounded.
            self.res = min(self.lin_limit, max(self.res, math.sqrt(width * height * self.nk
                                                                   / self.cfg.max_nodes)))
            while cells(self.res) * self.nk > self.cfg.max_nodes and self.res < self.lin_limit:
                self.res = min(self.lin_limit, self.res * 1.05)
            if cells(self.res) * self.nk > self.cfg.max_nodes:
                raise LatticeTooLarge(
                    f"the lattice would need {cells(self.res) * self.nk} nodes "
                    f"(densify.max_nodes={self.cfg.max_nodes})")
        self.ox, self.oy = float(ws.x[0]), float(ws.y[0])
        self.nx = int(math.floor(width / self.res + 1e-9)) + 1
        self.ny = int(math.floor(height / self.res + 1e-9)) + 1
        self.dphi = TWO_PI / self.nk
        self.phases = wrap(np.arange(self.nk) * self.dphi)
        self.xs = self.ox + self.res * np.arange(self.nx)
        self.ys = self.oy + self.res * np.arange(self.ny)

    def _build_primitives(self) -> None:
        reach = self.cfg.max_cells
        max_dk = min(self.cfg.max_heading_steps, int(self.ang_limit / self.dphi + 1e-12))
        prims = []
        for di in range(-reach, reach + 1):
            for dj in range(-reach, reach + 1):
                length = self.res * math.hypot(di, dj)
                if length > self.lin_limit:
                    continue
                for dk in range(-max_dk, max_dk + 1):
                    if di == dj == dk == 0:
                        continue
                    prims.append((di, dj, dk))
        prims.sort(key=lambda p: (p[0] * p[0] + p[1] * p[1], abs(p[2]), p))
        arr = np.array(prims, dtype=np.int64)
        self.di, self.dj, self.dk = arr[:, 0], arr[:, 1], arr[:, 2]
        self.n_prims = len(prims)
        index = {p: n for n, p in enumerate(prims)}
        self.rev = np.array([index[(-a, -b, -c)] for a, b, c in prims], dtype=np.int64)
        self.prim_len = self.res * np.hypot(self.di, self.dj)
        self.prim_cost = (self.prim_len + self.cfg.rotation_weight * np.abs(self.dk) * self.dphi
                          + self.cfg.step_penalty)
        # Swept body boxes per (heading, primitive): the union of the vertex boxes at every
        # heading the verifier's substeps (and both end states) take.
        eta = np.linspace(0.0, 1.0, self.kernel_cfg.substeps + 2)
        phi = self.phases[:, None, None] + eta[None, None, :] * (self.dk * self.dphi)[None, :, None]
        boxes = _vertex_box(self.lattice_arrays.verts, phi.reshape(-1)).reshape(
            self.nk, self.n_prims, len(eta), 4)
        self.swept_box = np.stack([boxes[..., 0].min(2), boxes[..., 1].max(2),
                                   boxes[..., 2].min(2), boxes[..., 3].max(2)], axis=-1)

    def node_id(self, i, j, k):
        return (np.asarray(i) * self.ny + np.asarray(j)) * self.nk + np.asarray(k)

    def decode(self, nodes):
        nodes = np.asarray(nodes, dtype=np.int64)
        k = nodes % self.nk
        j = (nodes // self.nk) % self.ny
        i = nodes // (self.nk * self.ny)
        return i, j, k

    def poses(self, nodes) -> np.ndarray:
        """(n, 3) float64 poses of lattice nodes."""
        i, j, k = self.decode(nodes)
        return np.stack([self.xs[i], self.ys[j], self.phases[k]], axis=-1)

    # ------------------------------------------------------------------------------------
    # Kernel calls

    def _run_rows(self, rows: list[np.ndarray], arrays: SceneArrays, cfg: KernelConfig,
                  min_batch: int = 8):
        """Per-state flags (R, T, 4) = c1, c2, c3, c4 for rows of at most row_states states.

        Rows go in batches of 64 (or 8 when few): two batch shapes, one state length, fixed
        vertex and obstacle padding, so a process compiles each kernel program once.
        """
        t = self.cfg.row_states
        out = np.zeros((len(rows), t, 4), dtype=bool)
        for start in range(0, len(rows), 64):
            chunk = rows[start:start + 64]
            pad_b = 8 if len(chunk) <= 8 and min_batch <= 8 else 64
            batch = pack_batch([arrays] * len(chunk), chunk, dtype=self._dtype, pad_batch=pad_b,
                               pad_states=t, pad_verts=self._pad_verts,
                               pad_obstacles=self._pad_obstacles)
            flags = state_checks(batch, cfg)
            stacked = np.stack([np.asarray(flags[c]) for c in ("c1", "c2", "c3", "c4")], -1)
            out[start:start + len(chunk)] = stacked[: len(chunk)]
            self.stats.kernel_calls += 1
            self.stats.kernel_rows += len(chunk)
        return out

    def check_pairs(self, a: np.ndarray, b: np.ndarray, exact: bool) -> np.ndarray:
        """Steps a[e] -> b[e] (E, 3) each swept-free and within C4 (end states not tested)."""
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        per_row = self.cfg.row_states // 2
        seq = np.empty((len(a) * 2, 3))
        seq[0::2], seq[1::2] = a, b
        rows = [seq[s:s + 2 * per_row] for s in range(0, len(seq), 2 * per_row)]
        arrays = self.exact_arrays if exact else self.lattice_arrays
        flags = self._run_rows(rows, arrays, self.kernel_cfg)
        step = flags[:, 1::2, 2] | flags[:, 1::2, 3]  # c3 or c4 at every odd index
        return ~step.reshape(-1)[: len(a)]

    def check_polylines(self, lines: list[np.ndarray], exact: bool = True):
        """For each polyline (T_l, 3): (state_free (T_l,), step_free (T_l,)) flags.

        step_free[h] is C3 and C4 of the step (h-1, h) (True at h = 0). The polylines are
        laid end to end (the junk steps between two of them are ignored) and cut into rows
        that overlap by one state, so every step is checked exactly once and short lines
        share rows.
        """
        lines = [np.asarray(line, dtype=np.float64).reshape(-1, 3) for line in lines]
        if not lines:
            return []
        seq = np.concatenate(lines)
        t = self.cfg.row_states
        starts = list(range(0, max(len(seq) - 1, 1), t - 1))
        rows = [seq[s:s + t] for s in starts]
        arrays = self.exact_arrays if exact else self.lattice_arrays
        flags = self._run_rows(rows, arrays, self.kernel_cfg)
        state_hit = np.zeros(len(seq), dtype=bool)
        step_hit = np.zeros(len(seq), dtype=bool)
        for r, s in enumerate(starts):
            f = flags[r, :len(rows[r])]
            state_hit[s:s + len(rows[r])] |= f[:, 0] | f[:, 1]
            step_hit[s + 1:s + len(rows[r])] |= f[1:, 2] | f[1:, 3]
        results, offset = [], 0
        for line in lines:
            state_free = ~state_hit[offset:offset + len(line)]
            step_free = ~step_hit[offset:offset + len(line)]
            step_free[0] = True  # the step into a line's first state is a junk step
            results.append((state_free, step_free))
            offset += len(line)
        return results

    # ------------------------------------------------------------------------------------
    # Occupancy of lattice poses (whole grid, once per scene)

    def state_prefilter(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(surely free, surely out of the workspace) per node, from its vertex box.

        Free: the box is clear of every grown obstacle and inside the shrunk workspace (the
        polygon lies in the box). Out: the box pokes out of the shrunk workspace, and a box
        attains its extremes at vertices, so some vertex is out: C1 fails.
        """
        i, j, k = self.decode(nodes)
        box = self.vertex_box[k]
        x0, x1 = self.xs[i] + box[..., 0], self.xs[i] + box[..., 1]
        y0, y1 = self.ys[j] + box[..., 2], self.ys[j] + box[..., 3]
        ws, tol = self.lattice_arrays.workspace, _PREFILTER_TOL
        out = (x0 < ws[0] - tol) | (x1 > ws[1] + tol) | (y0 < ws[2] - tol) | (y1 > ws[3] + tol)
        return _box_clear(x0, x1, y0, y1, self.lattice_arrays), out

    def _build_occupancy(self) -> None:
        """Free / blocked for every lattice pose: the pre-filter decides what it can, batched
        kernel calls (no substeps) decide the rest."""
        self.vertex_box = _vertex_box(self.lattice_arrays.verts, self.phases)  # (nk, 4)
        occ = np.zeros((self.nx, self.ny, self.nk), dtype=np.int8)
        ii, jj = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        for k in range(self.nk):  # one heading at a time keeps the temporaries small
            clear, out = self.state_prefilter(self.node_id(ii, jj, k))
            layer = occ[:, :, k]
            layer[clear] = FREE
            layer[out] = BLOCKED
        unsure = np.flatnonzero((occ == UNKNOWN).reshape(-1))
        if len(unsure):
            poses = self.poses(unsure)
            t = self.cfg.row_states
            rows = [poses[s:s + t] for s in range(0, len(poses), t)]
            cfg0 = replace(self.kernel_cfg, substeps=0)
            flags = self._run_rows(rows, self.lattice_arrays, cfg0, min_batch=64)
            hit = (flags[..., 0] | flags[..., 1]).reshape(-1)[: len(unsure)]
            occ.reshape(-1)[unsure] = np.where(hit, BLOCKED, FREE)
            self.stats.states_checked += len(unsure)
        self.free = (occ == FREE).reshape(-1)
        self.free_cells = self.free.reshape(self.nx, self.ny, self.nk).any(axis=2)

    # ------------------------------------------------------------------------------------
    # Edges

    def successors(self, nodes: np.ndarray):
        """(b ids (L, P) or -1 off the grid, in-grid mask) of every primitive of ``nodes``."""
        i, j, k = self.decode(nodes)
        bi = i[:, None] + self.di[None, :]
        bj = j[:, None] + self.dj[None, :]
        bk = (k[:, None] + self.dk[None, :]) % self.nk
        ok = (bi >= 0) & (bi < self.nx) & (bj >= 0) & (bj < self.ny)
        b = np.where(ok, (bi * self.ny + bj) * self.nk + bk, -1)
        return b, ok

    def compute_edges(self, nodes: np.ndarray) -> None:
        """Decide every unknown primitive edge of ``nodes`` (and its reverse) in one batch."""
        nodes = np.unique(np.asarray(nodes, dtype=np.int64))
        b, ingrid = self.successors(nodes)
        a = np.broadcast_to(nodes[:, None], b.shape)
        p = np.broadcast_to(np.arange(self.n_prims)[None, :], b.shape)
        unknown = self.edge_state[nodes] == UNKNOWN
        b_safe = np.where(ingrid, b, 0)
        usable = ingrid & self.free[b_safe] & self.free[nodes][:, None]
        blocked = unknown & ~usable
        self._set(a[blocked], p[blocked], b[blocked], BLOCKED)
        cand = unknown & usable
        if cand.any():
            ca, cp, cb = a[cand], p[cand], b[cand]
            clear = self.edge_surely_free(ca, cp)
            self._set(ca[clear], cp[clear], cb[clear], FREE)
            self.stats.edges_prefiltered += int(clear.sum())
            ua, up, ub = ca[~clear], cp[~clear], cb[~clear]
            if len(ua):
                # Canonical direction (lower node id first): an edge's verdict does not depend
                # on which of its two nodes asked for it first.
                flip = ub < ua
                lo = np.where(flip, ub, ua)
                plo = np.where(flip, self.rev[up], up)
                key = np.unique(lo * self.n_prims + plo)
                lo, plo = key // self.n_prims, key % self.n_prims
                bi, _ = self.successors(lo)
                hi = bi[np.arange(len(lo)), plo]
                ok = self.check_pairs(self.poses(lo), self.poses(hi), exact=False)
                self._set(lo, plo, hi, np.where(ok, FREE, BLOCKED))
                self.stats.edges_checked += len(lo)
        self.edges_done[nodes] = True

    def edge_surely_free(self, a: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Pre-filter: edges (a, p) whose swept box, the union of the vertex boxes of both
        end states and every C3 substep, is clear of all grown obstacles and inside the
        shrunk workspace. Such an edge is free for the kernels too (the polygon lies in its
        vertex box); the others go to the kernels."""
        i, j, k = self.decode(a)
        xa, ya = self.xs[i], self.ys[j]
        xb, yb = xa + self.res * self.di[p], ya + self.res * self.dj[p]
        sb = self.swept_box[k, p]
        x0 = np.minimum(xa, xb) + sb[..., 0]
        x1 = np.maximum(xa, xb) + sb[..., 1]
        y0 = np.minimum(ya, yb) + sb[..., 2]
        y1 = np.maximum(ya, yb) + sb[..., 3]
        return _box_clear(x0, x1, y0, y1, self.lattice_arrays)

    def _set(self, a, p, b, value) -> None:
        self.edge_state[a, p] = value
        live = b >= 0
        self.edge_state[b[live], self.rev[p[live]]] = (
            value if np.isscalar(value) else np.asarray(value)[live])

    # ------------------------------------------------------------------------------------
    # Connections from / to exact poses

    def window(self, poses: np.ndarray, margin: float) -> tuple[int, int, int, int]:
        """Cell index box (i0, i1, j0, j1) around ``poses`` grown by ``margin`` metres."""
        poses = np.asarray(poses).reshape(-1, 3)
        i0 = max(0, int(math.floor((poses[:, 0].min() - margin - self.ox) / self.res)))
        i1 = min(self.nx - 1, int(math.ceil((poses[:, 0].max() + margin - self.ox) / self.res)))
        j0 = max(0, int(math.floor((poses[:, 1].min() - margin - self.oy) / self.res)))
        j1 = min(self.ny - 1, int(math.ceil((poses[:, 1].max() + margin - self.oy) / self.res)))
        return i0, i1, j0, j1

    def near_nodes(self, pose) -> np.ndarray:
        """Free lattice nodes one C4 step (within step_fraction) from ``pose``, sorted by id."""
        x, y, phi = (float(v) for v in pose)
        r = self.lin_limit
        i0 = max(0, math.ceil((x - r - self.ox) / self.res))
        i1 = min(self.nx - 1, math.floor((x + r - self.ox) / self.res))
        j0 = max(0, math.ceil((y - r - self.oy) / self.res))
        j1 = min(self.ny - 1, math.floor((y + r - self.oy) / self.res))
        if i0 > i1 or j0 > j1:
            return np.zeros(0, dtype=np.int64)
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        close = np.hypot(self.xs[ii] - x, self.ys[jj] - y) <= r
        ks = np.flatnonzero(np.abs(wrap(self.phases - phi)) <= self.ang_limit)
        ii, jj = ii[close], jj[close]
        nodes = self.node_id(ii[:, None], jj[:, None], ks[None, :]).reshape(-1)
        nodes = np.sort(nodes)
        return nodes[self.free[nodes]]

    def connections(self, requests: list[tuple[np.ndarray, bool]]) -> list[dict[int, float]]:
        """For each (pose, outgoing): node -> step cost of a checked exact step.

        outgoing=True: steps pose -> node (a search source); False: node -> pose (a target).
        All requests go to the kernels in one batch.
        """
        near = [self.near_nodes(pose) for pose, _ in requests]
        a_parts, b_parts = [], []
        for (pose, outgoing), nodes in zip(requests, near, strict=True):
            node_poses = self.poses(nodes)
            exact = np.broadcast_to(np.asarray(pose, dtype=np.float64), node_poses.shape)
            a_parts.append(exact if outgoing else node_poses)
            b_parts.append(node_poses if outgoing else exact)
        if sum(len(n) for n in near) == 0:
            return [{} for _ in requests]
        ok = self.check_pairs(np.concatenate(a_parts), np.concatenate(b_parts), exact=True)
        out, start = [], 0
        for (pose, _), nodes in zip(requests, near, strict=True):
            good = ok[start:start + len(nodes)]
            start += len(nodes)
            node_poses = self.poses(nodes[good])
            d = np.hypot(node_poses[:, 0] - pose[0], node_poses[:, 1] - pose[1])
            rot = np.abs(wrap(node_poses[:, 2] - pose[2]))
            cost = d + self.cfg.rotation_weight * rot + self.cfg.step_penalty
            out.append({int(n): float(c) for n, c in zip(nodes[good], cost, strict=True)})
        return out

    # ------------------------------------------------------------------------------------
    # Heuristic

    def cell_distance(self, target_pose, window) -> np.ndarray:
        """Shortest 8-connected distance (m) over cells where some heading is free, from the
        target's cell, on the window's cells; unreachable cells get a large finite value.

        The cells are the projection of the free poses onto (x, y): a good guide around walls
        and towards openings, cheap (one C Dijkstra), and it never forbids a node.
        """
        from scipy.sparse.csgraph import dijkstra

        i0, i1, j0, j1 = window
        free = self.free_cells[i0:i1 + 1, j0:j1 + 1].copy()
        wi, wj = free.shape
        ti = int(np.clip(round((target_pose[0] - self.ox) / self.res), i0, i1)) - i0
        tj = int(np.clip(round((target_pose[1] - self.oy) / self.res), j0, j1)) - j0
        free[ti, tj] = True
        graph = _grid_graph(free, self.res)
        dist = dijkstra(graph, directed=False, indices=ti * wj + tj).reshape(wi, wj)
        ii, jj = np.meshgrid(self.xs[i0:i1 + 1], self.ys[j0:j1 + 1], indexing="ij")
        euclid = np.hypot(ii - target_pose[0], jj - target_pose[1])
        return np.where(np.isfinite(dist), dist, euclid + self.cfg.unreachable_penalty)

    # ------------------------------------------------------------------------------------
    # A*

    def search(self, sources: dict[int, float], targets: dict[int, float], target_pose,
               window: tuple[int, int, int, int], max_expansions: int,
               heuristic_weight: float) -> SearchResult:
        """Weighted A* from ``sources`` (node -> start cost) to any of ``targets``.

        Ties break on (f, node id), so the result is a function of the inputs alone.
        """
        if not sources:
            return SearchResult(None, 0, "no free lattice pose one step from the segment start")
        if not targets:
            return SearchResult(None, 0, "no free lattice pose one step from the segment end")
        i0, i1, j0, j1 = window
        if i0 > i1 or j0 > j1:
            return SearchResult(None, 0, "the search window holds no lattice cell")
        hcell = self.cell_distance(target_pose, window)
        phit = float(target_pose[2])
        wr, w = self.cfg.rotation_weight, heuristic_weight
        hrot = wr * np.abs(wrap(self.phases - phit))
        nyk, nk = self.ny * self.nk, self.nk
        g: dict[int, float] = {}
        parent: dict[int, int] = {}
        closed: set[int] = set()
        heap: list[tuple[float, int]] = []
        for n, c in sorted(sources.items()):
            i, j, k = self.decode(n)
            if not (i0 <= i <= i1 and j0 <= j <= j1):
                continue
            if c < g.get(n, math.inf):
                g[n] = c
                parent[n] = -1
                heapq.heappush(heap, (c + w * (hcell[i - i0, j - j0] + hrot[k]), n))
        di, dj, dk, cost = self.di, self.dj, self.dk, self.prim_cost
        expansions = 0
        while heap:
            _, n = heapq.heappop(heap)
            if n in closed:
                continue
            closed.add(n)
            if n in targets:
                path = [n]
                while parent[path[-1]] >= 0:
                    path.append(parent[path[-1]])
                path.reverse()
                return SearchResult(path, expansions, None, g[n] + targets[n])
            expansions += 1
            if expansions > max_expansions:
                return SearchResult(None, expansions - 1, "no path within the expansion budget")
            if not self.edges_done[n]:
                self._compute_batch(n, heap, closed)
            ok = self.edge_state[n] == FREE
            i, rem = divmod(n, nyk)
            j, k = divmod(rem, nk)
            bi, bj = i + di, j + dj
            m = ok & (bi >= i0) & (bi <= i1) & (bj >= j0) & (bj <= j1)
            if not m.any():
                continue
            bi, bj = bi[m], bj[m]
            bk = (k + dk[m]) % nk
            ng = g[n] + cost[m]
            f = ng + w * (hcell[bi - i0, bj - j0] + hrot[bk])
            bids = (bi * self.ny + bj) * nk + bk
            for b, gb, fb in zip(bids.tolist(), ng.tolist(), f.tolist(), strict=True):
                if b in closed or gb >= g.get(b, math.inf):
                    continue
                g[b] = gb
                parent[b] = n
                heapq.heappush(heap, (fb, b))
        return SearchResult(None, expansions, "no path inside the search window")

    def _compute_batch(self, n: int, heap, closed) -> None:
        """Edges of ``n`` plus of the best open nodes (likely next), in one kernel batch."""
        batch = [n]
        seen = {n}
        budget = self.cfg.batch_edges - self.n_prims
        for _, m in heapq.nsmallest(self.cfg.lookahead_nodes, heap):
            if budget <= 0:
                break
            if m in seen or m in closed or self.edges_done[m]:
                continue
            seen.add(m)
            batch.append(m)
            budget -= self.n_prims
        self.compute_edges(np.array(batch, dtype=np.int64))


def _box_clear(x0, x1, y0, y1, arrays: SceneArrays) -> np.ndarray:
    """Boxes strictly inside the workspace and strictly clear of every obstacle (with the
    pre-filter tolerance to spare)."""
    ws, tol = arrays.workspace, _PREFILTER_TOL
    clear = (x0 > ws[0] + tol) & (x1 < ws[1] - tol) & (y0 > ws[2] + tol) & (y1 < ws[3] - tol)
    for o in arrays.obstacles:
        clear &= (x1 < o[0] - tol) | (x0 > o[1] + tol) | (y1 < o[2] - tol) | (y0 > o[3] + tol)
    return clear


def _grid_graph(free: np.ndarray, res: float):
    """Sparse undirected 8-connected graph over the True cells of ``free`` (wi, wj)."""
    from scipy.sparse import coo_matrix

    wi, wj = free.shape
    flat = free.reshape(-1)
    ii, jj = np.meshgrid(np.arange(wi), np.arange(wj), indexing="ij")
    rows, cols, vals = [], [], []
    diag = res * math.sqrt(2.0)
    for si, sj, c in ((1, 0, res), (0, 1, res), (1, 1, diag), (1, -1, diag)):
        ti, tj = ii + si, jj + sj
        live = (ti >= 0) & (ti < wi) & (tj >= 0) & (tj < wj)
        a = ii[live] * wj + jj[live]
        b = ti[live] * wj + tj[live]
        both = flat[a] & flat[b]
        rows.append(a[both])
        cols.append(b[both])
        vals.append(np.full(int(both.sum()), c))
    rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    return coo_matrix((vals, (rows, cols)), shape=(wi * wj, wi * wj)).tocsr()
