"""The scene contract (docs/design.md#scene-contract) as validated pydantic models, with JSON / JSONL I/O.

A scene is user input (hand-written, generated, or produced by another tool), so every
rule the verifier relies on is checked here once: finite numbers, ordered intervals, a
simple polygon with area, start and goal footprints inside the workspace. A violation
raises :class:`SceneError` whose message names the file, the line (JSONL) and the field.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

from geomjax.errors import UserError
from geomjax.geometry import segments_intersect
from geomjax.se2 import footprint  # noqa: F401  (re-exported: scene users draw footprints)

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class SceneError(UserError, ValueError):
    """A scene (or scene file) breaks the contract; the message says where and why."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Rect(_Strict):
    """Closed axis-aligned rectangle [x0, x1] x [y0, y1]."""

    x: tuple[FiniteFloat, FiniteFloat]
    y: tuple[FiniteFloat, FiniteFloat]

    @field_validator("x", "y", mode="before")
    @classmethod
    def _ordered(cls, value, info):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{info.field_name} must be [lo, hi]")
        if len(value) != 2:
            raise ValueError(f"{info.field_name} must be [lo, hi], got {len(value)} numbers")
        return value

    @model_validator(mode="after")
    def _not_inverted(self) -> Rect:
        for name in ("x", "y"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name} interval is inverted: lo={lo} > hi={hi}")
        return self

    def contains(self, px: float, py: float) -> bool:
        return self.x[0] <= px <= self.x[1] and self.y[0] <= py <= self.y[1]


class Workspace(Rect):
    """The workspace must have area: a degenerate one admits no object."""

    @model_validator(mode="after")
    def _has_area(self) -> Workspace:
        if not (self.x[0] < self.x[1] and self.y[0] < self.y[1]):
            raise ValueError("workspace must have positive width and height")
        return self


class RigidObject(_Strict):
    """Body-frame polygon, vertices in boundary order (either orientation)."""

    name: str
    vertices: list[tuple[FiniteFloat, FiniteFloat]]

    @field_validator("vertices")
    @classmethod
    def _simple_polygon(cls, verts):
        if len(verts) < 3:
            raise ValueError(f"a polygon needs at least 3 vertices, got {len(verts)}")
        problem = polygon_problem(np.asarray(verts, dtype=np.float64))
        if problem:
            raise ValueError(problem)
        return verts


class Limits(_Strict):
    """Per-step motion limits of constraint C4 (metres, radians)."""

    max_step_lin: FiniteFloat = Field(gt=0)
    max_step_ang: FiniteFloat = Field(gt=0)


Pose = tuple[FiniteFloat, FiniteFloat, FiniteFloat]


class Scene(_Strict):
    """One planning problem; field names and meaning are docs/design.md#scene-contract."""

    id: str = Field(min_length=1)
    split: Annotated[str, StringConstraints(min_length=1, max_length=64, pattern=r"^\S+$")]  # a free label: id, ood, val, lab-2026 ...
    workspace: Workspace
    obstacles: list[Rect]
    openings: list[Rect] = Field(min_length=1)
    object: RigidObject
    start: Pose
    goal: Pose
    limits: Limits
    waypoints_per_opening: int = Field(ge=1)
    # Optional: the expert's certificate that the scene is solvable ({"waypoints":
    # [[x, y, phi], ...] (K per opening), "plan_length", "expert_seconds", "difficulty", ...}).
    # Absent (not written) when None.
    certificate: dict[str, Any] | None = None

    @model_serializer(mode="wrap")
    def _drop_absent_certificate(self, handler):
        data = handler(self)
        if isinstance(data, dict) and data.get("certificate", 0) is None:
            data.pop("certificate")
        return data

    @model_validator(mode="after")
    def _poses_in_workspace(self) -> Scene:
        verts = np.asarray(self.object.vertices, dtype=np.float64)
        for name in ("start", "goal"):
            pts = footprint(getattr(self, name), verts)
            ws = self.workspace
            outside = ~(
                (pts[:, 0] >= ws.x[0]) & (pts[:, 0] <= ws.x[1])
                & (pts[:, 1] >= ws.y[0]) & (pts[:, 1] <= ws.y[1])
            )
            if outside.any():
                k = int(np.argmax(outside))
                raise ValueError(
                    f"{name}: the object at this pose leaves the workspace "
                    f"(vertex {k} at ({pts[k, 0]:.4g}, {pts[k, 1]:.4g}))"
                )
        return self

    @property
    def n_waypoints(self) -> int:
        """Rows the model must write: K per opening."""
        return self.waypoints_per_opening * len(self.openings)

    def to_json(self) -> str:
        """Compact, key-ordered JSON: the same scene always gives the same bytes."""
        return json.dumps(self.model_dump(mode="json"), separators=(",", ":"))


def polygon_problem(verts: np.ndarray) -> str | None:
    """Why ``verts`` is not a simple polygon with area, or None if it is."""
    n = len(verts)
    x, y = verts[:, 0], verts[:, 1]
    for i in range(n):
        if np.allclose(verts[i], verts[(i + 1) % n]):
            return f"polygon has a repeated vertex at index {i}"
    for i in range(n):
        a, b = verts[i], verts[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or j == (i + 1) % n:
                continue  # adjacent edges share a vertex by construction
            c, d = verts[j], verts[(j + 1) % n]
            if segments_intersect(a, b, c, d):
                return f"polygon is self-intersecting (edges {i} and {j} cross)"
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if abs(area) <= 1e-12:
        return "polygon has zero area"
    return None


# ----------------------------------------------------------------------------------------
# I/O


def format_validation_error(err: ValidationError, prefix: str = "") -> str:
    """One line per problem: 'field a.b.c: message' (pydantic's own text, minus noise)."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "<scene>"
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "missing":
            msg = "missing required field"
        elif e["type"] == "extra_forbidden":
            msg = "unknown field"
        lines.append(f"field '{prefix}{loc}': {msg}")
    return "; ".join(lines)


def parse_scene(data: object, where: str = "<scene>", prefix: str = "") -> Scene:
    """Validate one decoded JSON value as a scene, or raise SceneError naming ``where``."""
    if not isinstance(data, dict):
        raise SceneError(f"{where}: a scene must be a JSON object, got {type(data).__name__}")
    try:
        return Scene.model_validate(data)
    except ValidationError as err:
        raise SceneError(f"{where}: {format_validation_error(err, prefix)}") from None


def load_scene(path: str | Path) -> Scene:
    """Read one scene from a .json file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise SceneError(f"{path}: cannot read scene file: {err.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise SceneError(f"{path}:{err.lineno}: invalid JSON: {err.msg}") from None
    return parse_scene(data, str(path))


def iter_jsonl(path: str | Path) -> Iterator[tuple[int, object]]:
    """(line number, decoded JSON) for every non-blank line; streams, never loads the file."""
    path = Path(path)
    try:
        handle = path.open()
    except OSError as err:
        raise SceneError(f"{path}: cannot open: {err.strerror}") from None
    with handle:
        for lineno, line in enumerate(handle, start=1):
            if not line.strip():
                continue
            try:
                yield lineno, json.loads(line)
            except json.JSONDecodeError as err:
                raise SceneError(f"{path}:{lineno}: invalid JSON: {err.msg}") from None


def iter_scenes(path: str | Path) -> Iterator[Scene]:
    """Stream the scenes of a JSONL data set, one validated scene per line.

    A line may also be a record holding its scene under ``"scene"`` (what
    ``narrowpass demos`` and ``eval`` write), so those files serve as scene files too.
    """
    for lineno, data in iter_jsonl(path):
        if isinstance(data, dict) and isinstance(data.get("scene"), dict) and "workspace" not in data:
            yield parse_scene(data["scene"], f"{path}:{lineno}", "scene.")
        else:
            yield parse_scene(data, f"{path}:{lineno}")


def load_scenes(path: str | Path) -> list[Scene]:
    """All scenes of a .jsonl file (or the single scene of a .json file)."""
    if str(path).endswith(".json"):
        return [load_scene(path)]
    return list(iter_scenes(path))


def save_scenes(scenes: Iterable[Scene], path: str | Path) -> int:
    """Write scenes as JSONL (atomically: a temp file renamed into place); returns the count."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    count = 0
    with tmp.open("w") as handle:
        for scene in scenes:
            handle.write(scene.to_json() + "\n")
            count += 1
    tmp.replace(path)
    return count


def save_scene(scene: Scene, path: str | Path) -> None:
    """Write one scene as an indented .json file."""
    Path(path).write_text(json.dumps(scene.model_dump(mode="json"), indent=2) + "\n")


def load_eval_scenes(path: str | os.PathLike, limit: int | None, *, key: str = "scenes",
                     error: type[Exception] = SceneError) -> list[Scene]:
    """Scenes of an evaluation (or training) file: scene lines, or demos records
    ``{"scene": ...}``; ``key`` is the setting that named the file, for the errors."""
    scenes = []
    for scene in iter_scenes(path):
        if limit is not None and len(scenes) >= limit:
            break
        scenes.append(scene)
    if not scenes:
        raise error(f"{key}={path}: the file holds no scenes")
    ids = [s.id for s in scenes]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise error(f"{key}={path}: scene id {dup!r} appears twice (ids key the records)")
    return scenes
