"""Scene generator: door-like openings in sequence, ID and OOD distributions.

Each opening is a wall of two rectangles sharing an x-interval, leaving a corridor in y.
Corridor widths and inter-wall gaps are drawn relative to the object's narrowest and
longest extents, so that "tight" means the same for every object: a gap below the
longest extent leaves no room to turn freely between two openings, which is what makes
the exit pose of one opening matter for the next. All ranges live in conf/scenes/*.yaml.

Determinism: scene i of seed s draws from ``default_rng([s, i])`` alone, so the same seed
gives the same scenes byte for byte, and scene i does not depend on how many were asked.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from geomjax.errors import UserError
from geomjax.geometry import polygon_meets_rect
from geomjax.scene import Scene, format_validation_error
from geomjax.se2 import footprint
from geomjax.shapes import BUILDERS, build_shape, extents

Interval = tuple[float, float]


class GeneratorConfigError(UserError, ValueError):
    """The scene ranges cannot be used; the message names the field."""


class SceneRanges(BaseModel):
    """conf/scenes/<split>.yaml, validated (field comments live in the YAML)."""

    model_config = ConfigDict(extra="forbid")

    split: str
    id_prefix: str = Field(min_length=1)
    objects: list[str] = Field(min_length=1)
    num_openings: tuple[int, int]
    workspace_width: list[Interval] = Field(min_length=1)
    workspace_height: list[Interval] = Field(min_length=1)
    wall_thickness: list[Interval] = Field(min_length=1)
    corridor_frac: list[Interval] = Field(min_length=1)
    corridor_frac_thin: list[Interval] | None = None
    thin_wall: float = Field(default=0.0, ge=0)
    corridor_reference: Literal["extents", "heading0"] = "extents"
    corridor_min_slack: float = Field(default=0.0, ge=0)
    shift_alternate: bool = False
    gap_frac: list[Interval] = Field(min_length=1)
    corridor_shift_frac: list[Interval] = Field(min_length=1)
    corridor_margin: float = Field(ge=0)
    lead_frac: list[Interval] = Field(min_length=1)
    start_y_frac: list[Interval] = Field(min_length=1)
    start_phi: list[Interval] = Field(min_length=1)
    goal_y_frac: list[Interval] = Field(min_length=1)
    goal_phi: list[Interval] = Field(min_length=1)
    max_step_lin: float = Field(gt=0)
    max_step_ang: float = Field(gt=0)
    waypoints_per_opening: int = Field(ge=1)
    max_attempts: int = Field(ge=1)
    max_certify_attempts: int = Field(default=20, ge=1)
    decimals: int = Field(ge=1, le=12)

    @field_validator("*", mode="after")
    @classmethod
    def _intervals_ordered(cls, value, info):
        if isinstance(value, list) and value and isinstance(value[0], tuple):
            for lo, hi in value:
                if not (np.isfinite(lo) and np.isfinite(hi)):
                    raise ValueError("interval bounds must be finite")
                if lo > hi:
                    raise ValueError(f"interval [{lo}, {hi}] is inverted")
        return value

    @field_validator("wall_thickness", "workspace_width", "workspace_height", "lead_frac")
    @classmethod
    def _positive(cls, value):
        if any(lo <= 0 for lo, _ in value):
            raise ValueError("must be > 0")
        return value

    @field_validator("start_y_frac", "goal_y_frac")
    @classmethod
    def _fraction(cls, value):
        if any(lo < 0 or hi > 1 for lo, hi in value):
            raise ValueError("fractions must lie in [0, 1]")
        return value

    @field_validator("corridor_frac", "corridor_frac_thin")
    @classmethod
    def _corridor_fraction(cls, value):
        if value is not None and any(lo < 0 or hi > 2 for lo, hi in value):
            raise ValueError("fractions must lie in [0, 2]")
        return value

    @field_validator("gap_frac", "corridor_shift_frac")
    @classmethod
    def _non_negative(cls, value):
        if any(lo < 0 for lo, _ in value):
            raise ValueError("must be >= 0")
        return value

    @field_validator("objects")
    @classmethod
    def _known_objects(cls, value):
        unknown = sorted(set(value) - set(BUILDERS))
        if unknown:
            raise ValueError(f"unknown object(s) {unknown}; known: {sorted(BUILDERS)}")
        return value

    @model_validator(mode="after")
    def _openings(self) -> SceneRanges:
        lo, hi = self.num_openings
        if not 1 <= lo <= hi:
            raise ValueError(f"num_openings must be [lo, hi] with 1 <= lo <= hi, got {lo, hi}")
        return self


def load_ranges(cfg: Mapping) -> SceneRanges:
    """Validate a scene-range mapping, raising GeneratorConfigError naming the field."""
    try:
        return SceneRanges.model_validate(dict(cfg))
    except ValidationError as err:
        raise GeneratorConfigError(f"scene config: {format_validation_error(err, 'scenes.')}") from None


def draw(rng: np.random.Generator, intervals: Sequence[Interval]) -> float:
    """Uniform over the union of intervals (each weighted by its length)."""
    lengths = np.array([hi - lo for lo, hi in intervals], dtype=np.float64)
    if lengths.sum() <= 0:
        k = int(rng.integers(len(intervals)))
        return float(intervals[k][0])
    k = int(rng.choice(len(intervals), p=lengths / lengths.sum()))
    lo, hi = intervals[k]
    return float(rng.uniform(lo, hi))


Certifier = Callable[[Scene], tuple[dict | None, str | None]]


def generate_scene(ranges: SceneRanges, objects: Mapping[str, Mapping[str, float]],
                   seed: int, index: int, certify: Certifier | None = None) -> Scene:
    """Scene ``index`` of ``seed``: redraws until a valid (and, with ``certify``, certified)
    layout appears, or raises."""
    scene, _ = generate_scene_detailed(ranges, objects, seed, index, certify)
    return scene


def generate_scene_detailed(ranges: SceneRanges, objects: Mapping[str, Mapping[str, float]],
                            seed: int, index: int, certify: Certifier | None = None
                            ) -> tuple[Scene, dict[str, int]]:
    """(scene, rejections by reason) for scene ``index`` of ``seed``.

    ``certify(scene)`` returns (certificate, None) or (None, reason): a layout it rejects
    is redrawn from the same per-scene RNG, so the result depends on (seed, index) alone,
    never on worker counts. The certificate is stored in the scene's ``certificate``.
    """
    rng = np.random.default_rng([seed, index])
    reasons: dict[str, int] = {}
    certified = 0
    for _ in range(ranges.max_attempts):
        scene, reason = _attempt(ranges, objects, rng, index)
        if scene is not None and certify is not None:
            if certified >= ranges.max_certify_attempts:
                raise GeneratorConfigError(
                    f"scene config: no certified {ranges.split} scene {index} in "
                    f"{ranges.max_certify_attempts} layouts (scenes.max_certify_attempts); "
                    f"rejections: {dict(sorted(reasons.items()))}")
            certified += 1
            certificate, reason = certify(scene)
            if certificate is not None:
                scene = scene.model_copy(update={"certificate": certificate})
            else:
                scene, reason = None, f"certificate: {reason}"
        if scene is not None:
            return scene, reasons
        reasons[reason] = reasons.get(reason, 0) + 1
    worst = max(reasons, key=reasons.get)
    raise GeneratorConfigError(
        f"scene config: no valid {ranges.split} scene in {ranges.max_attempts} draws "
        f"(most common reason: {worst}); widen workspace_width or shrink gap_frac/lead_frac")


def generate_scenes(ranges: SceneRanges, objects: Mapping[str, Mapping[str, float]],
                    n: int, seed: int, certify: Certifier | None = None) -> Iterator[Scene]:
    """Scenes 0..n-1 of ``seed``, streamed."""
    for index in range(n):
        yield generate_scene(ranges, objects, seed, index, certify)


def _is_convex(polygon) -> bool:
    pts = np.asarray(polygon, dtype=np.float64)
    d1 = np.roll(pts, -1, axis=0) - pts
    d2 = np.roll(d1, -1, axis=0)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    return bool((cross >= -1e-12).all() or (cross <= 1e-12).all())


def _attempt(r: SceneRanges, objects, rng: np.random.Generator, index: int):
    name = r.objects[int(rng.integers(len(r.objects)))]
    if name not in objects:
        raise GeneratorConfigError(f"objects.{name}: no sizes given for object {name!r}")
    polygon = build_shape(name, objects[name])
    narrow, longest = extents(polygon)
    ys = [v[1] for v in polygon]
    heading0 = max(ys) - min(ys)  # the y extent at heading 0
    q = lambda v: round(float(v), r.decimals)  # noqa: E731

    width, height = draw(rng, r.workspace_width), draw(rng, r.workspace_height)
    n_open = int(rng.integers(r.num_openings[0], r.num_openings[1] + 1))
    lead_in, lead_out = draw(rng, r.lead_frac) * longest, draw(rng, r.lead_frac) * longest

    convex = _is_convex(polygon)
    walls, x = [], lead_in
    for k in range(n_open):
        thick = draw(rng, r.wall_thickness)
        walls.append((x, x + thick))
        if k < n_open - 1:
            x = x + thick + draw(rng, r.gap_frac) * longest
    if walls[-1][1] + lead_out > width:
        return None, "openings do not fit in the workspace width"

    corridors, centre, sign = [], None, 1.0 if rng.random() < 0.5 else -1.0
    for wx0, wx1 in walls:
        thin = r.corridor_frac_thin is not None and wx1 - wx0 < r.thin_wall
        frac = draw(rng, r.corridor_frac_thin if thin else r.corridor_frac)
        if r.corridor_reference == "heading0":
            corridor = frac * heading0
            if convex:  # a convex body cannot thread: never below its narrowest width
                corridor = max(corridor, narrow + r.corridor_min_slack)
        else:
            corridor = max(narrow + frac * (longest - narrow), narrow + r.corridor_min_slack)
        lo_c = r.corridor_margin + corridor / 2
        hi_c = height - r.corridor_margin - corridor / 2
        if lo_c > hi_c:
            return None, "corridor does not fit in the workspace height"
        if centre is None:
            centre = float(rng.uniform(lo_c, hi_c))
        else:
            if r.shift_alternate:
                sign = -sign
                shift = draw(rng, r.corridor_shift_frac) * corridor * sign
                if not lo_c <= centre + shift <= hi_c:  # no room that way: go the other
                    shift, sign = -shift, -sign
            else:
                shift = draw(rng, r.corridor_shift_frac) * corridor * (1 if rng.random() < 0.5 else -1)
            centre = float(np.clip(centre + shift, lo_c, hi_c))
        corridors.append((centre - corridor / 2, centre + corridor / 2))

    obstacles, openings = [], []
    for (wx0, wx1), (cy0, cy1) in zip(walls, corridors, strict=True):
        wx0, wx1, cy0, cy1 = q(wx0), q(wx1), q(cy0), q(cy1)
        obstacles.append({"x": [wx0, wx1], "y": [0.0, cy0]})
        obstacles.append({"x": [wx0, wx1], "y": [cy1, q(height)]})
        openings.append({"x": [wx0, wx1], "y": [cy0, cy1]})

    start = [q(lead_in / 2), q(draw(rng, r.start_y_frac) * height), q(draw(rng, r.start_phi))]
    goal_x = walls[-1][1] + (width - walls[-1][1]) / 2
    goal = [q(goal_x), q(draw(rng, r.goal_y_frac) * height), q(draw(rng, r.goal_phi))]
    data = {
        "id": f"{r.id_prefix}-{index:06d}",
        "split": r.split,
        "workspace": {"x": [0.0, q(width)], "y": [0.0, q(height)]},
        "obstacles": obstacles,
        "openings": openings,
        "object": {"name": name, "vertices": [list(v) for v in polygon]},
        "start": start,
        "goal": goal,
        "limits": {"max_step_lin": r.max_step_lin, "max_step_ang": r.max_step_ang},
        "waypoints_per_opening": r.waypoints_per_opening,
    }
    verts = np.asarray(polygon)
    rects = [(o["x"][0], o["x"][1], o["y"][0], o["y"][1]) for o in obstacles]
    for pose_name, pose in (("start", start), ("goal", goal)):
        pts = footprint(pose, verts)
        if (pts[:, 0].min() < 0 or pts[:, 0].max() > width
                or pts[:, 1].min() < 0 or pts[:, 1].max() > height):
            return None, f"{pose_name} pose leaves the workspace"
        if any(polygon_meets_rect(pts, rect) for rect in rects):
            return None, f"{pose_name} pose collides with a wall"
    try:
        return Scene.model_validate(data), ""
    except ValidationError as err:  # rounding pushed something over an edge
        return None, format_validation_error(err)
