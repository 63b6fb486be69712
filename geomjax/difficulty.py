"""Difficulty measures of a scene: what its openings ask of the object.

Per opening (a wall of two rectangles leaving a corridor in y):

- ``slot_ratio``: corridor width / the object's heading-0 cross-section (its y extent at
  heading 0). Below 1 the object cannot pass at heading 0: it must pass tilted (a thin
  wall allows it, a thick one may not) or threaded.
- ``gap_ratio``: free x gap to the next wall / the object's longest extent. Below 1 there
  is no room to turn freely between the two openings.
- ``offset_ratio``: |y shift| of the next corridor's centre / this corridor's width.
- ``headings``: the heading range that fits the opening: the headings (sampled every
  ``step`` radians over [-pi, pi)) at which the object, holding that heading, can be
  translated from one side of the wall to the other without touching it (this wall
  alone; translation in any direction, so a thin wall can be threaded diagonally).
  Reported as intervals [lo, hi] (radians) and as the fitting fraction of the circle.

Per scene: ``constant_heading``: whether one heading fits every opening.

The passage test is a raster computation (C-space obstacle = wall bitmap dilated by the
reflected polygon bitmap, then connectivity left to right) at ``resolution`` metres: a
measure for reports and for the ``opening_best_heading`` baseline, not a verifier.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from geomjax.scene import Scene
from geomjax.shapes import extents


def heading0_cross_section(verts) -> float:
    """The object's y extent at heading 0 (what an x-translation at heading 0 needs)."""
    v = np.asarray(verts, dtype=np.float64)
    return float(v[:, 1].max() - v[:, 1].min())


def _rasterize_polygon(verts: np.ndarray, res: float) -> tuple[np.ndarray, int, int]:
    """Body-frame bitmap of the polygon on a grid of cell size ``res`` centred at the origin
    (a cell is set when its centre is inside the polygon). Returns (bitmap, ci, cj) with the origin's cell index."""
    from matplotlib.path import Path as MplPath

    r = float(np.sqrt((verts ** 2).sum(1)).max())
    n = int(math.ceil(r / res)) + 2
    g = (np.arange(-n, n + 1)) * res
    xx, yy = np.meshgrid(g, g, indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel()], 1)
    bitmap = MplPath(verts).contains_points(pts, radius=0.0).reshape(xx.shape)
    return bitmap, n, n


def passage_headings(verts, wall_x: tuple[float, float], slot_y: tuple[float, float],
                     step: float = math.radians(5.0), resolution: float = 0.025) -> np.ndarray:
    """Boolean per heading of ``heading_grid(step)``: can the object pass this wall at it?"""
    from scipy.ndimage import label
    from scipy.signal import fftconvolve

    verts = np.asarray(verts, dtype=np.float64)
    r = float(np.sqrt((verts ** 2).sum(1)).max())
    wx0, wx1 = wall_x
    cy0, cy1 = slot_y
    pad = r + 3 * resolution
    xs = np.arange(wx0 - pad, wx1 + pad + resolution, resolution)
    ys = np.arange(cy0 - pad, cy1 + pad + resolution, resolution)
    xx, yy = np.meshgrid(xs, ys, indexing="ij")
    in_wall = (xx >= wx0) & (xx <= wx1)
    if not in_wall.any():  # a wall thinner than a cell still blocks
        in_wall = np.abs(xx - (wx0 + wx1) / 2) <= resolution / 2
    wall = in_wall & ((yy <= cy0) | (yy >= cy1))
    out = []
    for phi in heading_grid(step):
        c, s = math.cos(phi), math.sin(phi)
        rot = verts @ np.array([[c, s], [-s, c]])
        body, ci, cj = _rasterize_polygon(rot, resolution)
        # Reference cell (i, j) is blocked iff the body placed there meets the wall:
        # correlation of the wall with the body bitmap.
        conv = fftconvolve(wall.astype(np.float32), body[::-1, ::-1].astype(np.float32), mode="same")
        blocked = conv > 0.5
        free = ~blocked
        labels, _ = label(free)
        left, right = set(labels[0][free[0]].tolist()), set(labels[-1][free[-1]].tolist())
        out.append(bool(left & right))
    return np.asarray(out, dtype=bool)


def heading_grid(step: float = math.radians(5.0)) -> np.ndarray:
    """Headings -pi, -pi + step, ... < pi."""
    n = int(round(2 * math.pi / step))
    return -math.pi + np.arange(n) * (2 * math.pi / n)


def intervals(mask: np.ndarray, grid: np.ndarray) -> list[list[float]]:
    """Runs of True in a circular heading mask as [lo, hi] intervals (radians, lo may be
    > hi for the run that wraps through -pi)."""
    n = len(mask)
    if mask.all():
        return [[float(grid[0]), float(grid[-1])]]
    if not mask.any():
        return []
    start = int(np.flatnonzero(~mask)[0])
    runs, cur = [], None
    for t in range(1, n + 1):
        k = (start + t) % n
        if mask[k] and cur is None:
            cur = k
        if not mask[k] and cur is not None:
            runs.append([float(grid[cur]), float(grid[(k - 1) % n])])
            cur = None
    if cur is not None:
        runs.append([float(grid[cur]), float(grid[(start - 1) % n])])
    return runs


def best_heading(mask: np.ndarray, grid: np.ndarray) -> float | None:
    """The centre of the widest fitting run (ties: the one nearest heading 0)."""
    if not mask.any():
        return None
    if mask.all():
        return 0.0
    n = len(mask)
    best, key = None, None
    step = 2 * math.pi / n
    start = int(np.flatnonzero(~mask)[0])
    t = 1
    while t <= n:
        k = (start + t) % n
        if mask[k]:
            length = 0
            while mask[(start + t + length) % n] and length < n:
                length += 1
            centre = grid[k] + (length - 1) * step / 2
            centre = (centre + math.pi) % (2 * math.pi) - math.pi
            cand = (-length, abs(centre))
            if key is None or cand < key:
                best, key = float(centre), cand
            t += length
        else:
            t += 1
    return best


def scene_difficulty(scene: Scene, step: float = math.radians(5.0),
                     resolution: float = 0.025, decimals: int = 4) -> dict:
    """The difficulty measures of one scene (see the module doc), JSON-ready."""
    verts = np.asarray(scene.object.vertices, dtype=np.float64)
    h0 = heading0_cross_section(verts)
    _, longest = extents([tuple(v) for v in verts])
    grid = heading_grid(step)
    q = lambda v: None if v is None else round(float(v), decimals)  # noqa: E731
    ops, masks = [], []
    openings = list(scene.openings)
    for k, rect in enumerate(openings):
        wall_x, slot_y = (rect.x[0], rect.x[1]), (rect.y[0], rect.y[1])
        width = slot_y[1] - slot_y[0]
        mask = passage_headings(verts, wall_x, slot_y, step, resolution)
        masks.append(mask)
        entry = {
            "slot_width": q(width),
            "wall_thickness": q(wall_x[1] - wall_x[0]),
            "slot_ratio": q(width / h0),
            "headings": [[q(a), q(b)] for a, b in intervals(mask, grid)],
            "heading_fraction": q(mask.mean()),
            "best_heading": q(best_heading(mask, grid)),
        }
        if k + 1 < len(openings):
            nxt = openings[k + 1]
            gap = nxt.x[0] - rect.x[1]
            shift = abs((nxt.y[0] + nxt.y[1]) / 2 - (slot_y[0] + slot_y[1]) / 2)
            entry["gap"] = q(gap)
            entry["gap_ratio"] = q(gap / longest)
            entry["offset_ratio"] = q(shift / width)
        ops.append(entry)
    common = np.logical_and.reduce(masks) if masks else np.zeros(len(grid), bool)
    return {
        "heading0_cross_section": q(h0),
        "longest_extent": q(longest),
        "openings": ops,
        "constant_heading": bool(common.any()),
        "min_slot_ratio": q(min(o["slot_ratio"] for o in ops)),
        "min_gap_ratio": q(min((o["gap_ratio"] for o in ops if "gap_ratio" in o), default=None)),
    }


def opening_masks(scene: Scene, step: float = math.radians(5.0),
                  resolution: float = 0.025) -> tuple[np.ndarray, Sequence[np.ndarray]]:
    """(heading grid, per-opening fit masks) for plotting and baselines."""
    verts = np.asarray(scene.object.vertices, dtype=np.float64)
    masks = [passage_headings(verts, (r.x[0], r.x[1]), (r.y[0], r.y[1]), step, resolution)
             for r in scene.openings]
    return heading_grid(step), masks
