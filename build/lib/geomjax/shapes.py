"""Object models: body-frame polygons in boundary order (counter-clockwise).

The body frame puts the object's long axis on x, so heading 0 carries it lengthwise in
the world's +x direction, the direction of travel through the openings. Sizes come from
config (conf/objects/default.yaml) so ID and OOD scenes share the same models.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

Polygon = list[tuple[float, float]]


def bar(length: float, width: float) -> Polygon:
    """A plain rectangle, long axis on x."""
    hx, hy = length / 2, width / 2
    return [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]


def i_shape(stem_length: float, stem_width: float, long_bar: float, short_bar: float,
            bar_width: float) -> Polygon:
    """The paper's motivating I: a stem on x, a long cross bar at +x, a short one at -x.

    The asymmetry is the point: which end goes first through a corridor matters once the
    corridor is narrower than the long bar's diagonal clearance.
    """
    hs, w = stem_length / 2, stem_width / 2
    hl, hsh = long_bar / 2, short_bar / 2
    return [
        (-hs, -hsh), (-hs + bar_width, -hsh), (-hs + bar_width, -w),
        (hs - bar_width, -w), (hs - bar_width, -hl), (hs, -hl),
        (hs, hl), (hs - bar_width, hl), (hs - bar_width, w),
        (-hs + bar_width, w), (-hs + bar_width, hsh), (-hs, hsh),
    ]


def t_shape(top_length: float, top_width: float, stem_length: float, stem_width: float) -> Polygon:
    """A T lying on its side: the cross bar at +x (spanning y), the stem towards -x."""
    total = top_width + stem_length
    x_back, x_joint, x_front = -total / 2, -total / 2 + stem_length, total / 2
    ht, hs = top_length / 2, stem_width / 2
    return [
        (x_back, -hs), (x_joint, -hs), (x_joint, -ht), (x_front, -ht),
        (x_front, ht), (x_joint, ht), (x_joint, hs), (x_back, hs),
    ]


def l_shape(long_leg: float, short_leg: float, width: float) -> Polygon:
    """An L: the long leg on x, the short leg rising in +y at the -x end."""
    x0, x1 = -long_leg / 2, long_leg / 2
    y0, y1 = -short_leg / 2, short_leg / 2
    return [(x0, y0), (x1, y0), (x1, y0 + width), (x0 + width, y0 + width),
            (x0 + width, y1), (x0, y1)]


BUILDERS: dict[str, Callable[..., Polygon]] = {
    "bar": bar,
    "I": i_shape,
    "T": t_shape,
    "L": l_shape,
}


def build_shape(name: str, sizes: Mapping[str, float]) -> Polygon:
    """Polygon of object ``name`` with the given size parameters (a config mapping)."""
    if name not in BUILDERS:
        raise ValueError(f"unknown object shape {name!r}; known: {sorted(BUILDERS)}")
    try:
        return [(round(float(x), 4), round(float(y), 4)) for x, y in BUILDERS[name](**sizes)]
    except TypeError as err:
        raise ValueError(f"objects.{name}: bad size parameters: {err}") from None


def extents(polygon: Polygon) -> tuple[float, float]:
    """(narrowest, longest) width of the polygon over all directions.

    The narrowest width is what must fit through a corridor; the longest (the diameter)
    is the room needed to turn freely. Found by sampling directions finely: exact enough
    for drawing ranges.
    """
    pts = np.asarray(polygon)
    angles = np.linspace(0.0, np.pi, 720, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    proj = pts @ dirs.T
    widths = proj.max(axis=0) - proj.min(axis=0)
    return float(widths.min()), float(widths.max())
