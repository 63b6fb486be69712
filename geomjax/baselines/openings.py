"""Opening heuristics: waypoint answers that read the openings but not their sequence.

These measure the difficulty of a scene distribution (issue 9): a distribution on which
they succeed asks a model only to copy corridor centres from the prompt.

* :func:`opening_centres_waypoints`: K waypoints across each opening's x-interval, at
  the corridor's y-centre, one fixed heading (0 by default).
* :func:`opening_best_heading_waypoints`: per opening, independently, the heading that
  fits it best (the centre of the widest heading run in which the object can pass this
  wall alone, :mod:`geomjax.difficulty`), and K waypoints along a passage of the wall at
  that heading: locally feasible, globally blind (the turns between openings are the
  densifier's problem).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from geomjax.scene import Scene


def _xs(rect, k: int) -> np.ndarray:
    return np.linspace(rect.x[0], rect.x[1], k) if k > 1 else np.array([(rect.x[0] + rect.x[1]) / 2])


def opening_centres_waypoints(scene: Scene, heading: float = 0.0) -> np.ndarray:
    """K x openings waypoints: across each corridor at its y-centre, heading fixed."""
    k = scene.waypoints_per_opening
    rows = []
    for rect in scene.openings:
        yc = (rect.y[0] + rect.y[1]) / 2
        rows += [[float(x), yc, float(heading)] for x in _xs(rect, k)]
    return np.asarray(rows, dtype=np.float64)


def passage_path(verts: np.ndarray, rect, phi: float, resolution: float = 0.025):
    """A shortest raster path (M, 2) of the object's reference point across the wall of
    ``rect`` at fixed heading ``phi`` (None if there is none)."""
    from scipy.ndimage import label
    from scipy.signal import fftconvolve
    from scipy.sparse.csgraph import dijkstra

    from geomjax.difficulty import _rasterize_polygon
    from geomjax.lattice import _grid_graph

    r = float(np.sqrt((verts ** 2).sum(1)).max())
    wx0, wx1, cy0, cy1 = rect.x[0], rect.x[1], rect.y[0], rect.y[1]
    pad = r + 3 * resolution
    xs = np.arange(wx0 - pad, wx1 + pad + resolution, resolution)
    ys = np.arange(cy0 - pad, cy1 + pad + resolution, resolution)
    xx, yy = np.meshgrid(xs, ys, indexing="ij")
    in_wall = (xx >= wx0) & (xx <= wx1)
    if not in_wall.any():
        in_wall = np.abs(xx - (wx0 + wx1) / 2) <= resolution / 2
    wall = in_wall & ((yy <= cy0) | (yy >= cy1))
    c, s = math.cos(phi), math.sin(phi)
    body, _, _ = _rasterize_polygon(verts @ np.array([[c, s], [-s, c]]), resolution)
    free = ~(fftconvolve(wall.astype(np.float32), body[::-1, ::-1].astype(np.float32),
                         mode="same") > 0.5)
    labels, _ = label(free)
    common = set(labels[0][free[0]].tolist()) & set(labels[-1][free[-1]].tolist())
    if not common:
        return None
    wi, wj = free.shape
    graph = _grid_graph(free, resolution)
    yc = (cy0 + cy1) / 2
    src = int(np.argmin(np.where(free[0], np.abs(ys - yc), np.inf)))
    dist, pred = dijkstra(graph, directed=False, indices=src, return_predecessors=True)
    last = dist.reshape(wi, wj)[-1]
    if not np.isfinite(last).any():
        return None
    dst = int(np.argmin(np.where(np.isfinite(last), np.abs(ys - yc) * 10 + last, np.inf)))
    node = (wi - 1) * wj + dst
    path = []
    while node >= 0:
        path.append(divmod(node, wj))
        node = pred[node]
        if node == -9999:
            break
    path.reverse()
    return np.array([[xs[i], ys[j]] for i, j in path])


def opening_best_heading_waypoints(scene: Scene, step: float = math.radians(5.0),
                                   resolution: float = 0.025) -> np.ndarray:
    """K x openings waypoints: per opening its best-fitting heading, on a passage of it."""
    from geomjax.difficulty import best_heading, heading_grid, passage_headings

    verts = np.asarray(scene.object.vertices, dtype=np.float64)
    grid = heading_grid(step)
    k = scene.waypoints_per_opening
    rows = []
    for rect in scene.openings:
        mask = passage_headings(verts, (rect.x[0], rect.x[1]), (rect.y[0], rect.y[1]), step, resolution)
        phi = best_heading(mask, grid)
        yc = (rect.y[0] + rect.y[1]) / 2
        path = None if phi is None else passage_path(verts, rect, phi, resolution)
        phi = 0.0 if phi is None else phi
        for x in _xs(rect, k):
            if path is None:
                rows.append([float(x), yc, phi])
                continue
            i = int(np.argmin(np.abs(path[:, 0] - x)))
            rows.append([float(path[i, 0]), float(path[i, 1]), phi])
    return np.asarray(rows, dtype=np.float64)


@functools.lru_cache(maxsize=4096)
def passage_fit(verts: tuple, wall_x: tuple, slot_y: tuple, step: float = math.radians(5.0),
                resolution: float = 0.025) -> tuple[list, float | None, float | None]:
    """(heading intervals, best heading, the y of its passage at the wall's centre) of one
    opening, alone: what ``compact_fit`` prompts show and canonical demonstrations copy.
    Hashable arguments (tuples) and cached: SFT renders every prompt again each epoch, and
    the raster behind it costs ~50 ms an opening."""
    from geomjax.difficulty import best_heading, heading_grid, intervals, passage_headings
    from geomjax.scene import Rect

    v = np.asarray(verts, dtype=np.float64)
    mask = passage_headings(v, wall_x, slot_y, step, resolution)
    grid = heading_grid(step)
    spans = intervals(mask, grid)
    phi = best_heading(mask, grid) if spans else None
    path = None if phi is None else passage_path(v, Rect(x=wall_x, y=slot_y), phi, resolution)
    y = None
    if path is not None:
        y = float(path[int(np.argmin(np.abs(path[:, 0] - (wall_x[0] + wall_x[1]) / 2))), 1])
    return spans, phi, y


def passage_pose(scene: Scene, index: int) -> tuple[float, float] | None:
    """(y, phi) of opening ``index``'s best-heading passage at the wall's centre (the pose a
    ``compact_anchor`` prompt prints and canonical demonstrations copy), or None where the
    object passes this wall at no fixed heading."""
    rect = scene.openings[index]
    verts = tuple(tuple(float(c) for c in v) for v in scene.object.vertices)
    _, phi, y = passage_fit(verts, (float(rect.x[0]), float(rect.x[1])), (float(rect.y[0]), float(rect.y[1])))
    return None if phi is None or y is None else (float(y), float(phi))


ANCHOR_DISTANCE = 0.5
"""Entry/exit distance from the wall (m) of canonical rows at their first try, and of the
anchors a ``compact_rows`` prompt prints."""


def anchor_xs(scene: Scene, distance: float) -> list[list[float]]:
    """Per opening, the K x targets, left to right: the entry ``distance`` before the wall, the
    wall's centre (odd K), the exit ``distance`` after it, the others evenly between them
    (the x of canonical rows, narrowpass/data/canonical.py, and of a ``compact_rows``
    prompt's ``rows x``); entry and exit stop short of the middle of a gap."""
    walls = [(float(o.x[0]), float(o.x[1])) for o in scene.openings]
    k = scene.waypoints_per_opening
    out = []
    for i, (x0, x1) in enumerate(walls):
        prev_hi = walls[i - 1][1] if i else -np.inf
        next_lo = walls[i + 1][0] if i + 1 < len(walls) else np.inf
        entry = max(x0 - distance, (prev_hi + x0) / 2 + 1e-3)
        exit_ = min(x1 + distance, (x1 + next_lo) / 2 - 1e-3)
        centre = (x0 + x1) / 2
        if k == 1:
            out.append([centre])
            continue
        if k % 2 == 1:  # the middle row at the centre, the others evenly on either side of it
            half = k // 2 + 1
            xs = [*np.linspace(entry, centre, half), *np.linspace(centre, exit_, half)[1:]]
        else:
            xs = list(np.linspace(entry, exit_, k))
        out.append([float(x) for x in xs])
    return out
