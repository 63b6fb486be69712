"""Vectorised NumPy batched verifier: the CPU baseline of the JAX-kernel benchmark.

Why this exists: the benchmark claims that the JAX kernels (``geomjax/kernels.py``) beat
NumPy by a wide margin, and that claim is only honest if the NumPy side is as fast as NumPy
allows. This module is that side. It is *not* a reference: the trusted yardstick is the
plain loop implementation in ``tests/reference.py`` (float64, shapely); this file computes
the same verdicts, costs and rewards in float32 and is only as exact as float32 is.

How it is made fast (each choice measured, see ``python bench/numpy_verify.py``):

* structure of arrays: every pose quantity is a (chunk, poses) float32 array, poses on the
  last axis; per-scene data are (chunk, 1) columns that broadcast against it;
* the small axes (vertices, edges, obstacles, rectangle corners) are Python loops written
  out over whole pose arrays, never a Python loop over poses;
* every ufunc writes into preallocated scratch (``out=``) so no temporary is allocated in
  the hot loops; scratch is reused from chunk to chunk;
* the batch is cut into chunks of whole trajectories so that a loop body's working set
  stays in cache (``chunk``; the default was the fastest measured);
* vertex and obstacle loops run only to the chunk's largest real count: obstacles are
  compacted (live ones first) and padded slots are a point rectangle placed far out of
  reach of every pose of the scene, so they never hit and contribute exactly 0;
* world vertices are computed once per pose and vertex (a 3-buffer ring, vertex 0 kept
  for the closing edge), the edge test reuses the vertex test's differences, and the
  Liang-Barsky clip needs no ``where``: the edge's reciprocal direction 1/d is +-inf for
  an axis-parallel edge (d == 0), so the slab parameters are +-inf outside the slab
  (empty) and NaN on its boundary; NaN passes through minimum/maximum and is dropped by
  ``fmax``/``fmin`` (no constraint: inside the closed slab);
* the crossing-number test runs densely (it decides collisions), but the corner-to-
  boundary distance, needed only for corners strictly inside the polygon, is computed
  just for those (gathered with ``flatnonzero``). This is less work than the JAX kernel
  does (it evaluates the distance densely); it only favours NumPy;
* with ``cost_substeps=False`` in exact mode the substep poses get a flags-only pass (no
  cost terms, one rectangle corner) and the dense states a separate cost pass; in vertex
  mode one pass with cost everywhere (substeps weighted 0) measured faster.

``prune=True`` (off by default) adds an exact, data-dependent shortcut the JAX kernel does
not take: the crossing test only runs, gathered, for (pose, corner) pairs within the
polygon's circumradius of the pose. Results are bit-identical to the dense path; the speed
then depends on the scenes, so the default keeps the kernel's dense amount of test work.

Semantics follow ``tests/reference.py`` (closed sets everywhere, scan order
h = 0: C1, C2; h >= 1: C4, C3, C1, C2; empty obstacle rows a0 > a1 or b0 > b1 never
count; padding contents never matter).
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["numpy_verify", "DEFAULT_CHUNK_POSES"]

_F32 = np.float32
_ZERO = _F32(0.0)
_ONE = _F32(1.0)
_PI = _F32(np.pi)
_TWO_PI = _F32(2.0 * np.pi)
_NEG_INF = _F32(-np.inf)

#: Default chunk, in poses (chunk * T * (S + 1)); converted to whole trajectories.
DEFAULT_CHUNK_POSES = 32768

CODE_C1, CODE_C2, CODE_C3, CODE_C4 = 1, 2, 3, 4


def _wrap(a: np.ndarray) -> np.ndarray:
    """``np.mod(a + pi, 2 pi) - pi`` in float32 (same formula as reference and kernels)."""
    r = np.add(a, _PI)
    np.mod(r, _TWO_PI, out=r)
    r -= _PI
    return r


class _Scratch:
    """Preallocated float32 / bool work arrays of shape (rows, cols); views [:bc] are contiguous."""

    def __init__(self, rows: int, cols: int):
        self.rows, self.cols = rows, cols
        self._arr: dict[tuple[str, type], np.ndarray] = {}

    def get(self, name: str, bc: int, dtype=np.float32) -> np.ndarray:
        key = (name, dtype)
        a = self._arr.get(key)
        if a is None:
            a = self._arr[key] = np.empty((self.rows, self.cols), dtype)
        return a[:bc]


class _ChunkScene:
    """Per-scene data of one chunk as (bc, 1) columns, and (bc, nv) tables for gathers."""

    def __init__(self, verts, vcount, obs, ocount, ws, exact: bool):
        self.nv = nv = int(vcount.max())
        nv_min = int(vcount.min())
        self.nm = int(ocount.max())
        v = verts[:, :nv]
        vx = np.ascontiguousarray(v[:, :, 0])
        vy = np.ascontiguousarray(v[:, :, 1])
        self.vx = [vx[:, n : n + 1] for n in range(nv)]
        self.vy = [vy[:, n : n + 1] for n in range(nv)]
        # Padded vertices are copies of the last real one: they change no flag, but the
        # per-vertex cost sums must skip them.
        self.vm = [
            None if n < nv_min else (n < vcount)[:, None].astype(_F32) for n in range(nv)
        ]
        self.ws = [np.ascontiguousarray(ws[:, j : j + 1]) for j in range(4)]
        self.obs = [
            tuple(np.ascontiguousarray(obs[:, m, j : j + 1]) for j in range(4))
            for m in range(self.nm)
        ]
        if exact:
            nxt = [(n + 1) % nv for n in range(nv)]
            ex = vx[:, nxt] - vx
            ey = vy[:, nxt] - vy
            l2 = ex * ex + ey * ey
            with np.errstate(divide="ignore", invalid="ignore"):
                invl2 = np.where(l2 > 0, 1.0 / l2, 0.0).astype(_F32)
                slope = np.where(ey != 0, ex / ey, 0.0).astype(_F32)
            elen = np.sqrt(l2).astype(_F32)
            self.elen = [elen[:, n : n + 1] for n in range(nv)]
            self.slope = [slope[:, n : n + 1] for n in range(nv)]
            # (bc, nv) tables, gathered per row for the sparse corner work
            self.vx_t, self.vy_t, self.ex_t, self.ey_t = vx, vy, ex, ey
            self.invl2_t, self.slope_t = invl2, slope
            r = np.sqrt((vx.astype(np.float64) ** 2 + vy.astype(np.float64) ** 2).max(axis=1))
            self.r2 = ((r * 1.001 + 1e-30) ** 2).astype(_F32)[:, None]


def _pose_terms(x, y, c, s, sc: _ChunkScene, sp: _Scratch, *, exact: bool,
                want_flags: bool, want_cost: bool, prune: bool, boundary: bool = True,
                want_box: bool = False):
    """Flags (C1 fail, C2 fail) and costs (C_b, C_o) of every pose; all arrays (bc, P).

    Returns (out, hit, cost_b, cost_o), plus the polygon's world AABB per pose
    (xmin, xmax, ymin, ymax) when ``want_box``; entries not asked for are None.
    ``boundary=False`` skips the workspace test (the pair pass needs only obstacles).
    """
    bc, P = x.shape
    nv, nm = sc.nv, sc.nm
    x0, x1, y0, y1 = sc.ws
    F = lambda name: sp.get(name, bc)  # noqa: E731
    Bo = lambda name: sp.get(name, bc, np.bool_)  # noqa: E731
    t1, t2 = F("t1"), F("t2")

    def world(n, px, py):
        np.multiply(c, sc.vx[n], out=t1)
        np.multiply(s, sc.vy[n], out=px)
        np.subtract(t1, px, out=px)
        px += x
        np.multiply(s, sc.vx[n], out=t1)
        np.multiply(c, sc.vy[n], out=py)
        np.add(t1, py, out=py)
        py += y

    if want_cost:
        cb, co = F("cb"), F("co")
        cb.fill(0)
        co.fill(0)
    if want_flags:
        hmax = F("hmax")
        hmax.fill(_NEG_INF)
        if want_cost:
            wmax = F("wmax")
            wmax.fill(0)
    if want_box or (want_flags and not want_cost):
        xmin, xmax, ymin, ymax = F("xmin"), F("xmax"), F("ymin"), F("ymax")

    # Ring of vertex buffers: vertex 0 is kept for the closing edge.
    ring = [(F("px0"), F("py0")), (F("pxa"), F("pya")), (F("pxb"), F("pyb"))]
    world(0, *ring[0])
    pa, qa, pb, qb = F("pa"), F("qa"), F("pb"), F("qb")
    if exact:
        inx, ninx, iny, niny = F("inx"), F("ninx"), F("iny"), F("niny")
    cur = 0
    for n in range(nv):
        px, py = ring[cur]
        if n + 1 < nv:
            nxt = 1 if cur != 1 else 2
            world(n + 1, *ring[nxt])
        else:
            nxt = 0
        qx, qy = ring[nxt]

        # --- workspace (C1, C_b) of vertex n
        if not boundary:
            pass
        elif want_cost:
            np.subtract(x0, px, out=t1)
            np.maximum(t1, _ZERO, out=t1)
            np.subtract(px, x1, out=t2)
            np.maximum(t2, _ZERO, out=t2)
            t1 += t2
            np.subtract(y0, py, out=t2)
            np.maximum(t2, _ZERO, out=t2)
            t1 += t2
            np.subtract(py, y1, out=t2)
            np.maximum(t2, _ZERO, out=t2)
            t1 += t2  # delta >= 0, and > 0 iff the vertex is outside
            if want_flags:
                np.maximum(wmax, t1, out=wmax)
            np.multiply(t1, t1, out=t1)
            if sc.vm[n] is not None:
                t1 *= sc.vm[n]
            cb += t1
        if want_box or (boundary and want_flags and not want_cost):
            if n == 0:
                np.copyto(xmin, px)
                np.copyto(xmax, px)
                np.copyto(ymin, py)
                np.copyto(ymax, py)
            else:
                np.minimum(xmin, px, out=xmin)
                np.maximum(xmax, px, out=xmax)
                np.minimum(ymin, py, out=ymin)
                np.maximum(ymax, py, out=ymax)

        # --- edge n -> n+1: reciprocal direction components (+-inf when axis-parallel)
        if exact:
            np.subtract(qx, px, out=t1)
            np.divide(_ONE, t1, out=inx)
            np.negative(inx, out=ninx)
            np.subtract(qy, py, out=t1)
            np.divide(_ONE, t1, out=iny)
            np.negative(iny, out=niny)
            elen = sc.elen[n]
        vm = sc.vm[n]

        # --- obstacles: vertex-in-rectangle depth, and Liang-Barsky clip of edge n
        for m in range(nm):
            a0, a1, b0, b1 = sc.obs[m]
            np.subtract(px, a0, out=pa)  # >= 0 inside, all four
            np.subtract(a1, px, out=qa)
            np.subtract(py, b0, out=pb)
            np.subtract(b1, py, out=qb)
            if want_cost or not exact:
                np.minimum(pa, qa, out=t1)
                np.minimum(pb, qb, out=t2)
                np.minimum(t1, t2, out=t1)  # depth; >= 0 iff inside the closed rectangle
                if want_flags and not exact:
                    np.maximum(hmax, t1, out=hmax)
                if want_cost:
                    np.maximum(t1, _ZERO, out=t1)
                    np.multiply(t1, t1, out=t1)
                    if vm is not None:
                        t1 *= vm
                    co += t1
            if exact:
                # t for x = a0 is (a0 - px)/dx = pa * (-1/dx); for x = a1 it is qa * (1/dx).
                # dx == 0: +-inf (outside the slab: empty) or NaN (on its boundary),
                # and NaN propagates through minimum/maximum and is dropped by fmax/fmin.
                pa *= ninx
                qa *= inx
                np.minimum(pa, qa, out=t1)
                np.maximum(pa, qa, out=pa)
                pb *= niny
                qb *= iny
                np.minimum(pb, qb, out=t2)
                np.maximum(pb, qb, out=pb)
                np.fmax(t1, t2, out=t1)
                np.fmax(t1, _ZERO, out=t1)  # t0
                np.fmin(pa, pb, out=pa)
                np.fmin(pa, _ONE, out=pa)  # t1
                pa -= t1  # >= 0 iff the closed segment meets the closed rectangle
                if want_flags:
                    np.maximum(hmax, pa, out=hmax)
                if want_cost:
                    np.maximum(pa, _ZERO, out=pa)
                    pa *= elen
                    pa *= pa
                    co += pa
        cur = nxt

    # --- rectangle corners inside the polygon (exact mode): crossing number, body frame
    corner_hit = None
    if exact and nm:
        if want_flags:
            corner_hit = Bo("chit")
            corner_hit.fill(False)
        # (a0,b0), (a1,b1), (a1,b0), (a0,b1); once the edge test has run one corner decides
        # the verdict (no edge meets the rectangle => it lies wholly inside or outside),
        # all four are needed for the cost.
        corners = ((0, 0), (1, 1), (1, 0), (0, 1)) if want_cost else ((0, 0),)
        n_ax = 2 if want_cost else 1
        rx = [F("rx0"), F("rx1")]
        ry = [F("ry0"), F("ry1")]
        found = []  # (flat pose index, u, v) of corners strictly inside the polygon
        if prune:
            # Exact prefilter: a point of the polygon is a convex combination of vertices,
            # so it is within max_n |v_n| of the body origin; only those (pose, corner)
            # pairs get the crossing test, gathered.
            rx2 = [F("rx20"), F("rx21")]
            ry2 = [F("ry20"), F("ry21")]
            cand = Bo("cand")
            cf, sf = c.reshape(-1), s.reshape(-1)
            gathered = []
            for m in range(nm):
                a0, a1, b0, b1 = sc.obs[m]
                for i, a in enumerate((a0, a1)[:n_ax]):
                    np.subtract(a, x, out=rx[i])
                    np.multiply(rx[i], rx[i], out=rx2[i])
                for j, b in enumerate((b0, b1)[:n_ax]):
                    np.subtract(b, y, out=ry[j])
                    np.multiply(ry[j], ry[j], out=ry2[j])
                for i, j in corners:
                    np.add(rx2[i], ry2[j], out=t1)
                    np.less_equal(t1, sc.r2, out=cand)
                    if cand.any():
                        idx = np.flatnonzero(cand)
                        cg, sg = cf[idx], sf[idx]
                        rxg, ryg = rx[i].reshape(-1)[idx], ry[j].reshape(-1)[idx]
                        gathered.append((idx, cg * rxg + sg * ryg, cg * ryg - sg * rxg))
            if gathered:
                idx = np.concatenate([g[0] for g in gathered])
                U = np.concatenate([g[1] for g in gathered])
                V = np.concatenate([g[2] for g in gathered])
                rows = idx // P
                ins = _crossing(U, V, sc.vx_t[rows], sc.vy_t[rows], sc.slope_t[rows])
                if ins.any():
                    idx, U, V = idx[ins], U[ins], V[ins]
                    if want_flags:
                        corner_hit.reshape(-1)[idx] = True
                    found.append((idx, U, V))
        else:
            gts = [sp.get(f"gt{n}", bc, np.bool_) for n in range(nv)]
            b1_, b2_, acc = Bo("b1"), Bo("b2"), Bo("acc")
            u, v = F("u"), F("v")
            crx = [F("crx0"), F("crx1")]
            srx = [F("srx0"), F("srx1")]
            cry = [F("cry0"), F("cry1")]
            sry = [F("sry0"), F("sry1")]
            for m in range(nm):
                a0, a1, b0, b1 = sc.obs[m]
                for i, a in enumerate((a0, a1)[:n_ax]):
                    np.subtract(a, x, out=rx[i])
                    np.multiply(c, rx[i], out=crx[i])
                    np.multiply(s, rx[i], out=srx[i])
                for j, b in enumerate((b0, b1)[:n_ax]):
                    np.subtract(b, y, out=ry[j])
                    np.multiply(c, ry[j], out=cry[j])
                    np.multiply(s, ry[j], out=sry[j])
                for i, j in corners:
                    np.add(crx[i], sry[j], out=u)  # (u, v) = R^T (corner - t)
                    np.subtract(cry[j], srx[i], out=v)
                    for n in range(nv):
                        np.greater(sc.vy[n], v, out=gts[n])
                    for n in range(nv):
                        k = (n + 1) % nv
                        np.not_equal(gts[n], gts[k], out=b1_)
                        np.subtract(v, sc.vy[n], out=t1)
                        t1 *= sc.slope[n]
                        t1 += sc.vx[n]
                        np.less(u, t1, out=b2_)
                        if n == 0:
                            np.logical_and(b1_, b2_, out=acc)
                        else:
                            b1_ &= b2_
                            acc ^= b1_
                    if want_flags:
                        corner_hit |= acc
                    if want_cost and acc.any():
                        idx = np.flatnonzero(acc)
                        found.append((idx, u.reshape(-1)[idx], v.reshape(-1)[idx]))
        if want_cost and found:
            _corner_distance_cost(found, sc, co, P)

    out = hit = None
    if want_flags:
        if not boundary:
            out = None
        elif want_cost:
            out = wmax > 0
        else:
            out = (xmin < x0) | (xmax > x1) | (ymin < y0) | (ymax > y1)
        hit = hmax >= 0
        if corner_hit is not None:
            hit |= corner_hit
    box = (xmin, xmax, ymin, ymax) if want_box else None
    if want_cost:
        return out, hit, cb, co, box
    return out, hit, None, None, box


def _broad_phase_chunk(x, y, phi, prev, dphi, vs, vcount, ob, live, ws, valid, is_step, *,
                       exact: bool, S: int, cost_substeps: bool):
    """The JAX kernels' algorithm in NumPy (see ``geomjax/kernels.py``, ``_lane_terms``).

    A box per grid column from the two end states only (their vertex boxes, united and
    grown by the rotation sagitta r * dphi^2 / 8 plus a rounding margin); then C1 / C_b
    on the columns whose box leaves the workspace and the obstacle tests on the
    (column, obstacle) pairs whose box meets the closed rectangle, each on gathered
    substep poses; results go straight to per-state flags and per-trajectory sums.
    Inputs are the chunk's (bc, T) state arrays. Returns (c1, c2, c3, sum_b, sum_o).
    """
    bc, T = x.shape
    cols = S + 1
    c, s = np.cos(phi), np.sin(phi)
    state_sc = _ChunkScene(vs, vcount, np.zeros((bc, 0, 4), _F32), np.zeros(bc, int), ws,
                           exact=False)
    *_, box = _pose_terms(x, y, c, s, state_sc, _Scratch(bc, T), exact=False,
                          want_flags=False, want_cost=False, prune=False, boundary=False,
                          want_box=True)
    xmin, xmax, ymin, ymax = (b.copy() for b in box)
    if S > 0:
        radius = np.sqrt((vs.astype(np.float64) ** 2).sum(axis=2).max(axis=1)).astype(_F32)
        margin = (radius[:, None] * dphi * dphi * _F32(0.125)
                  + _F32(64 * np.finfo(_F32).eps) * (1 + radius[:, None]
                                                     + np.maximum(np.abs(x), np.abs(y))))
        for arr, grow in ((xmin, -1), (xmax, 1), (ymin, -1), (ymax, 1)):
            before = np.concatenate([arr[:, :1], arr[:, :-1]], axis=1)
            (np.minimum if grow < 0 else np.maximum)(arr, before, out=arr)
            arr += grow * margin
    eta = np.concatenate([[1.0], np.arange(1, S + 1) / (S + 1)]).astype(_F32)[None, :]
    d = (x - prev[:, :, 0], y - prev[:, :, 1], dphi)
    cur = (x, y, phi)

    def poses(rows, hs):
        """(K, S+1) poses of the gathered columns: the state, then its substeps."""
        out = []
        for k in range(3):
            g = prev[rows, hs, k][:, None] + eta * d[k][rows, hs][:, None]
            g[:, 0] = cur[k][rows, hs]  # the state itself, exactly
            out.append(g)
        return out[0], out[1], np.cos(out[2]), np.sin(out[2])

    def fold(rows, hs, hit, cost):
        """Per-entry hit at the state, hit on a substep, cost (weights as the kernels)."""
        sub = hs >= 1
        w_sub = sub & bool(cost_substeps)
        total = cost[:, 0].astype(np.float64) + np.where(
            w_sub, cost[:, 1:].sum(axis=1, dtype=np.float64), 0.0)
        return hit[:, 0], hit[:, 1:].any(axis=1) & sub, total

    c1 = np.zeros((bc, T), bool)
    c2 = np.zeros((bc, T), bool)
    c3 = np.zeros((bc, T), bool)
    sum_b = np.zeros(bc, np.float64)
    sum_o = np.zeros(bc, np.float64)
    x0, x1, y0, y1 = (ws[:, j:j + 1] for j in range(4))
    leaves = ((xmin < x0) | (xmax > x1) | (ymin < y0) | (ymax > y1)) & valid
    lb, lh = np.nonzero(leaves)
    if lb.size:
        K = lb.size
        sc = _ChunkScene(vs[lb], vcount[lb], np.zeros((K, 0, 4), _F32), np.zeros(K, int),
                         ws[lb], exact=False)
        lout, _, lcb, _, _ = _pose_terms(*poses(lb, lh), sc, _Scratch(K, cols), exact=False,
                                         want_flags=True, want_cost=True, prune=False)
        at, sub, total = fold(lb, lh, lout, lcb)
        c1[lb[at], lh[at]] = True
        c3[lb[sub], lh[sub]] = True
        sum_b += np.bincount(lb, weights=total, minlength=bc)
    a0, a1, b0, b1 = (ob[:, None, :, j] for j in range(4))
    active = ((xmin[:, :, None] <= a1) & (xmax[:, :, None] >= a0)
              & (ymin[:, :, None] <= b1) & (ymax[:, :, None] >= b0)
              & live[:, None, :] & valid[:, :, None])
    pb, ph, pm = np.nonzero(active)
    if pb.size:
        K = pb.size
        sc = _ChunkScene(vs[pb], vcount[pb], ob[pb, pm][:, None, :], np.ones(K, int),
                         ws[pb], exact)
        _, phit, _, pco, _ = _pose_terms(*poses(pb, ph), sc, _Scratch(K, cols), exact=exact,
                                         want_flags=True, want_cost=True, prune=False,
                                         boundary=False)
        at, sub, total = fold(pb, ph, phit, pco)
        c2[pb[at], ph[at]] = True
        c3[pb[sub], ph[sub]] = True
        sum_o += np.bincount(pb, weights=total, minlength=bc)
    return c1 & valid, c2 & valid, c3 & is_step, sum_b, sum_o


def _dense_chunk(grid, lo, hi, x, y, phi, dx, dy, dphi, prev, eta, sc, sp_all, sp_st, cs_buf,
                 vld, stp, sum_b, sum_o, *, exact, two_pass, prune, cost_substeps, S):
    """The dense path (``broad_phase=False``): every test on every pose of the chunk."""
    bc = hi - lo
    T = x.shape[1]
    P = T * (S + 1)
    g = grid[:, :bc]
    for k, (cur, d) in enumerate(((x, dx), (y, dy), (phi, dphi))):
        gk = g[k]
        gk[:, :, 0] = cur[lo:hi]
        if S:  # prev + eta * delta (delta of phi wrapped)
            np.multiply(eta, d[lo:hi, :, None], out=gk[:, :, 1:])
            gk[:, :, 1:] += prev[lo:hi, :, k : k + 1]
    gx = g[0].reshape(bc, P)
    gy = g[1].reshape(bc, P)
    c = np.cos(g[2].reshape(bc, P), out=cs_buf[0, :bc])
    s = np.sin(g[2].reshape(bc, P), out=cs_buf[1, :bc])
    out, hit, cb, co, _ = _pose_terms(gx, gy, c, s, sc, sp_all, exact=exact,
                                      want_flags=True, want_cost=not two_pass, prune=prune)
    out = out.reshape(bc, T, S + 1)
    hit = hit.reshape(bc, T, S + 1)
    c1 = out[:, :, 0] & vld
    c2 = hit[:, :, 0] & vld
    c3 = (out[:, :, 1:] | hit[:, :, 1:]).any(axis=2) & stp
    if not two_pass:
        wgt = np.empty((bc, T, S + 1), _F32)
        wgt[:, :, 0] = vld
        wgt[:, :, 1:] = (stp & bool(cost_substeps))[:, :, None]
        wgt = wgt.reshape(bc, P)
        sum_b[lo:hi] = np.einsum("ij,ij->i", cb, wgt, dtype=np.float64)
        sum_o[lo:hi] = np.einsum("ij,ij->i", co, wgt, dtype=np.float64)
    else:
        # dense states only: a cost pass over column 0 of the grid
        _, _, cb, co, _ = _pose_terms(
            np.ascontiguousarray(x[lo:hi]), np.ascontiguousarray(y[lo:hi]),
            np.ascontiguousarray(c.reshape(bc, T, S + 1)[:, :, 0]),
            np.ascontiguousarray(s.reshape(bc, T, S + 1)[:, :, 0]),
            sc, sp_st, exact=exact, want_flags=False, want_cost=True, prune=prune)
        w = vld.astype(_F32)
        sum_b[lo:hi] = np.einsum("ij,ij->i", cb, w, dtype=np.float64)
        sum_o[lo:hi] = np.einsum("ij,ij->i", co, w, dtype=np.float64)
    return c1, c2, c3


def _crossing(U, V, vx, vy, slope):
    """Crossing-number test of gathered points (K,) against gathered polygons (K, nv).

    The same operations as the dense path, so both give bit-identical answers.
    """
    nv = vx.shape[1]
    gt = vy > V[:, None]
    acc = np.zeros(U.shape, bool)
    for n in range(nv):
        k = (n + 1) % nv
        xc = V - vy[:, n]
        xc *= slope[:, n]
        xc += vx[:, n]
        acc ^= (gt[:, n] != gt[:, k]) & (U < xc)
    return acc


def _corner_distance_cost(found, sc: _ChunkScene, co: np.ndarray, P: int) -> None:
    """co += (distance to the polygon boundary)^2 for the gathered strictly-inside corners."""
    idx = np.concatenate([f[0] for f in found])
    U = np.concatenate([f[1] for f in found])
    V = np.concatenate([f[2] for f in found])
    rows = idx // P
    vx, vy, ex, ey, invl2 = (tab[rows] for tab in (sc.vx_t, sc.vy_t, sc.ex_t, sc.ey_t,
                                                   sc.invl2_t))
    best = None
    for n in range(sc.nv):
        exn, eyn = ex[:, n], ey[:, n]
        wx = U - vx[:, n]
        wy = V - vy[:, n]
        t = wx * exn
        t += wy * eyn
        t *= invl2[:, n]
        np.clip(t, _ZERO, _ONE, out=t)
        wx -= t * exn
        wy -= t * eyn
        wx *= wx
        wy *= wy
        wx += wy
        best = wx if best is None else np.minimum(best, wx, out=best)
    np.add.at(co.reshape(-1), idx, best)


def numpy_verify(states, state_mask, verts, vert_mask, obstacles, obstacle_mask, workspace,
                 limits, *, collision="exact", substeps=8, cost_substeps=True, w_b=1.0,
                 w_o=1.0, w_s=1.0, alpha=1.0, chunk=None, prune=False, broad_phase=True):
    """Verify B padded trajectories; vectorised NumPy, float32.

    Shapes: states (B, T, 3) rows (x, y, phi); state_mask (B, T) bool prefix (>= 1 True);
    verts (B, N, 2) body-frame polygon in boundary order; vert_mask (B, N) bool prefix
    (>= 3 True); obstacles (B, M, 4) rows [a0, a1, b0, b1]; obstacle_mask (B, M) any
    pattern; workspace (B, 4) [x0, x1, y0, y1]; limits (B, 2) [max_step_lin,
    max_step_ang]. Padding contents (even NaN) never matter. ``chunk`` is the number of
    trajectories per chunk (default: about ``DEFAULT_CHUNK_POSES`` poses). ``prune``
    prefilters the corner-in-polygon test by the polygon's circumradius (exact, same
    results, scene-dependent speed; see the module docstring). ``broad_phase`` (default,
    the JAX kernels' algorithm) runs the obstacle tests only on (state, obstacle) pairs
    whose polygon AABB over the state's grid column meets the rectangle; ``False`` runs
    them densely on every pose.

    Returns (first_fail_state int32 (B,) (-1 if feasible), code int8 (B,) (0 feasible,
    1 C1 out_of_workspace, 2 C2 collision, 3 C3 swept_collision, 4 C4 step_size),
    cost float64 (B,), reward float64 (B,)).
    """
    if collision not in ("exact", "vertex"):
        raise ValueError(f"collision must be 'exact' or 'vertex', got {collision!r}")
    exact = collision == "exact"
    S = int(substeps)
    if S < 0 or S != substeps:
        raise ValueError(f"substeps must be a non-negative integer, got {substeps!r}")
    st = np.asarray(states, dtype=_F32)
    sm = np.asarray(state_mask, dtype=bool)
    B, T, _ = st.shape
    vs = np.asarray(verts, dtype=_F32)
    vmk = np.asarray(vert_mask, dtype=bool)
    ob = np.asarray(obstacles, dtype=_F32)
    omk = np.asarray(obstacle_mask, dtype=bool)
    ws = np.ascontiguousarray(np.asarray(workspace, dtype=_F32).reshape(B, 4))
    lim = np.asarray(limits, dtype=_F32).reshape(B, 2)
    N = vs.shape[1]
    if B == 0:
        return (np.zeros(0, np.int32), np.zeros(0, np.int8), np.zeros(0), np.zeros(0))

    # --- canonical padding: padded states / vertices become the last real one
    length = sm.sum(axis=1)
    hidx = np.minimum(np.arange(T)[None, :], np.maximum(length - 1, 0)[:, None])
    st = np.take_along_axis(st, hidx[:, :, None], axis=1)
    st[length == 0] = 0
    vcount = vmk.sum(axis=1)
    nidx = np.minimum(np.arange(N)[None, :], np.maximum(vcount - 1, 0)[:, None])
    vs = np.take_along_axis(vs, nidx[:, :, None], axis=1)
    vs[vcount == 0] = 0
    valid = np.arange(T)[None, :] < length[:, None]
    is_step = valid & (np.arange(T)[None, :] >= 1)

    # --- obstacles: live ones first; dead slots become a far-away point rectangle
    live = omk & (ob[:, :, 0] <= ob[:, :, 1]) & (ob[:, :, 2] <= ob[:, :, 3])
    order = np.argsort(~live, axis=1, kind="stable")
    ob = np.take_along_axis(ob, order[:, :, None], axis=1)
    live = np.take_along_axis(live, order, axis=1)
    ocount = live.sum(axis=1)
    reach = (np.abs(st[:, :, :2].astype(np.float64)).max(axis=(1, 2))
             + np.sqrt((vs.astype(np.float64) ** 2).sum(axis=2)).max(axis=1))
    far = (4.0 * reach + 1.0).astype(_F32)
    ob = np.where(live[:, :, None], ob, far[:, None, None])

    # --- steps (C4, C_s), whole batch
    x, y, phi = st[:, :, 0], st[:, :, 1], st[:, :, 2]
    prev = np.concatenate([st[:, :1], st[:, :-1]], axis=1)
    dx = x - prev[:, :, 0]
    dy = y - prev[:, :, 1]
    dphi = _wrap(phi - prev[:, :, 2])
    dlin = np.sqrt(dx * dx + dy * dy)
    adphi = np.abs(dphi)
    c4 = ((dlin > lim[:, :1]) | (adphi > lim[:, 1:])) & is_step
    e_lin = np.maximum(dlin - lim[:, :1], _ZERO)
    e_ang = np.maximum(adphi - lim[:, 1:], _ZERO)
    step_cost = np.where(is_step, e_lin * e_lin + e_ang * e_ang, 0).sum(axis=1, dtype=np.float64)

    # --- pose grid (B, T, S+1): column 0 the state, 1..S the substeps ending at h
    eta = (np.arange(1, S + 1, dtype=_F32) / _F32(S + 1))[None, None, :]
    P = T * (S + 1)
    if chunk is None:  # the broad phase works on states, the dense path on every pose
        chunk = max(1, DEFAULT_CHUNK_POSES // (T if broad_phase else P))
    chunk = int(min(max(1, chunk), B))
    sp_all = _Scratch(chunk, P)
    # Separate flags pass (all poses) + cost pass (dense states) only where it pays.
    two_pass = exact and not cost_substeps and not broad_phase
    sp_st = _Scratch(chunk, T) if two_pass else None
    grid = np.empty((3, chunk, T, S + 1), _F32)
    cs_buf = np.empty((2, chunk, P), _F32)

    first = np.full(B, -1, np.int32)
    code = np.zeros(B, np.int8)
    sum_b = np.zeros(B, np.float64)
    sum_o = np.zeros(B, np.float64)

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for lo in range(0, B, chunk):
            hi = min(B, lo + chunk)
            bc = hi - lo
            sc = None if broad_phase else _ChunkScene(
                vs[lo:hi], vcount[lo:hi], ob[lo:hi], ocount[lo:hi], ws[lo:hi], exact)
            vld, stp = valid[lo:hi], is_step[lo:hi]
            if broad_phase:
                c1, c2, c3, sum_b[lo:hi], sum_o[lo:hi] = _broad_phase_chunk(
                    x[lo:hi], y[lo:hi], phi[lo:hi], prev[lo:hi], dphi[lo:hi], vs[lo:hi],
                    vcount[lo:hi], ob[lo:hi], live[lo:hi], ws[lo:hi], vld, stp,
                    exact=exact, S=S, cost_substeps=cost_substeps)
            else:
                c1, c2, c3 = _dense_chunk(grid, lo, hi, x, y, phi, dx, dy, dphi, prev, eta,
                                          sc, sp_all, sp_st, cs_buf, vld, stp, sum_b, sum_o,
                                          exact=exact, two_pass=two_pass, prune=prune,
                                          cost_substeps=cost_substeps, S=S)

            cd = np.where(c4[lo:hi], CODE_C4, np.where(c3, CODE_C3, np.where(
                c1, CODE_C1, np.where(c2, CODE_C2, 0)))).astype(np.int8)
            failed = cd > 0
            anyf = failed.any(axis=1)
            fi = failed.argmax(axis=1)
            first[lo:hi] = np.where(anyf, fi, -1)
            code[lo:hi] = np.where(anyf, cd[np.arange(bc), fi], 0)

    cost = w_b * sum_b + w_o * sum_o + w_s * step_cost
    reward = 1.0 / (1.0 + alpha * cost)
    return first, code, cost, reward


# ----------------------------------------------------------------------------------------
# Timing harness: python bench/numpy_verify.py [--B 1024 --T 256 --N 12 --M 8]


def _random_batch(rng, B, T, N, M):
    """Random scenes in a 20 x 20 workspace: star polygons, rectangles, random walks."""
    ang = np.sort(rng.uniform(0, 2 * np.pi, (B, N)), axis=1)
    rad = rng.uniform(0.3, 1.0, (B, N))
    verts = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=2)
    lo = rng.uniform(0, 18, (B, M, 2))
    size = rng.uniform(0.3, 2.5, (B, M, 2))
    obstacles = np.stack([lo[..., 0], lo[..., 0] + size[..., 0],
                          lo[..., 1], lo[..., 1] + size[..., 1]], axis=2)
    start = rng.uniform(2, 18, (B, 1, 3))
    steps = rng.normal(0, 0.08, (B, T, 3)) * np.array([1, 1, 1.5])
    states = start + np.cumsum(steps, axis=1)
    workspace = np.tile([0.0, 20.0, 0.0, 20.0], (B, 1))
    limits = np.tile([0.3, 0.3], (B, 1))
    ones = lambda *s: np.ones(s, bool)  # noqa: E731
    return (states.astype(_F32), ones(B, T), verts.astype(_F32), ones(B, N),
            obstacles.astype(_F32), ones(B, M), workspace.astype(_F32),
            limits.astype(_F32))


def main(argv=None) -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--B", type=int, default=1024)
    ap.add_argument("--T", type=int, default=256)
    ap.add_argument("--N", type=int, default=12)
    ap.add_argument("--M", type=int, default=8)
    ap.add_argument("--S", type=int, default=8)
    ap.add_argument("--modes", default="vertex,exact")
    ap.add_argument("--chunks", default="", help="comma list of trajectories per chunk")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--prune", action="store_true")
    ap.add_argument("--no-cost-substeps", action="store_true")
    a = ap.parse_args(argv)
    batch = _random_batch(np.random.default_rng(0), a.B, a.T, a.N, a.M)
    chunks = [int(c) for c in a.chunks.split(",") if c] or [None]
    for mode in a.modes.split(","):
        for ch in chunks:
            best = np.inf
            for _ in range(a.repeats):
                t = time.perf_counter()
                numpy_verify(*batch, collision=mode, substeps=a.S, chunk=ch, prune=a.prune,
                             cost_substeps=not a.no_cost_substeps)
                best = min(best, time.perf_counter() - t)
            print(f"{mode:6s} prune={a.prune!s:5} chunk={ch!s:>5} {best:8.3f} s  "
                  f"{a.B * a.T / best:12.0f} dense states/s", flush=True)


if __name__ == "__main__":
    main()
