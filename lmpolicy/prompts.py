"""The prompt: one Jinja2 template (conf/prompt/) turns a scene into chat messages.

The same builder serves failure-driven SFT, GRPO and evaluation, so a policy is always
asked exactly the way it was trained (the paper's "Prompt Construction"). The template
gets preformatted pieces (numbers rounded to ``prompt.decimals``) and the scene itself;
a user swaps the wording with ``prompt.template=/path/to/mine.jinja`` without touching
code. Rendering is a pure function of (scene, note, config): same input, same bytes.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2
import numpy as np

from geomjax.config import conf_dir, config_from_mapping, setting
from geomjax.errors import UserError
from geomjax.scene import Scene, parse_scene
from geomjax.shapes import extents
from geomjax.violations import VIOLATION_NAMES
from lmpolicy.parsing import HEADER, ParseReason, format_number, format_waypoints

VIOLATIONS = VIOLATION_NAMES  # the verifier's names (geomjax/violations.py)

DEFAULT_NOTES = {
    "failed": "Note: your last attempt failed first at waypoint {waypoint} ({where}), "
              "violation {violation}.",
    "feasible": "Note: the last attempt was feasible.",
    "unparsed": "Note: your last attempt could not be parsed ({reason}). "
                "Follow the output format exactly.",
}


class PromptError(UserError):
    """The prompt configuration or template is unusable; the message names the setting."""


@dataclass(frozen=True)
class PromptConfig:
    """The prompt (lmpolicy/prompts.py), the ``prompt`` group. One template serves SFT, GRPO and
    evaluation, so a policy is always asked the same way it was trained."""

    template: str = setting("default.jinja",
                            "Jinja2 file: relative to conf/prompt/, or an absolute path")
    decimals: int = setting(3, "decimal places of every number in the prompt (rounded)")
    strip_zeros: bool = setting(True, "print 1.5 not 1.500 (one token per digit: shorter prompts)")
    answer_decimals: int = setting(3,
                                   "decimals the model is asked for; demonstrations (SFT targets) "
                                   "are written with them")
    answer_strip_zeros: bool = setting(True,
                                       "demonstrations drop trailing zeros (1.5); false writes "
                                       "1.500, so every row is the same token count")
    system: str | None = setting("You are a motion planner. You answer with CSV only.",
                                 "system message; null: the tokenizer's default")
    notes: Mapping[str, str] | None = setting(DEFAULT_NOTES,
                                              "failure-note texts (str.format fields in braces)")

    def __post_init__(self) -> None:
        for key in ("decimals", "answer_decimals"):
            if not 0 <= getattr(self, key) <= 12:
                raise PromptError(f"prompt.{key}={getattr(self, key)!r}: must be an integer in [0, 12]")
        notes = dict(DEFAULT_NOTES)
        for key, text in dict(self.notes or {}).items():
            if key not in DEFAULT_NOTES:
                raise PromptError(f"prompt.notes.{key}: unknown note (known: {', '.join(DEFAULT_NOTES)})")
            notes[key] = str(text)
        object.__setattr__(self, "notes", notes)

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> PromptConfig:
        return config_from_mapping(cls, cfg, "prompt", PromptError)


class _Lazy:
    """Template text computed only when a template prints it (``{{ o.fits }}``): the geometry
    behind it costs ~50 ms an opening, which prompts that do not show it should not pay."""

    def __init__(self, compute):
        self._compute, self._text = compute, None

    def __str__(self) -> str:
        if self._text is None:
            self._text = self._compute()
        return self._text


def _fit_numbers(verts: tuple, wall_x: tuple, slot_y: tuple) -> tuple[list, float | None, float | None]:
    """(heading intervals, best heading, its passage y at the wall centre) of one opening
    (:func:`geomjax.baselines.openings.passage_fit`, cached there)."""
    from geomjax.baselines.openings import passage_fit

    return passage_fit(verts, wall_x, slot_y)


def opening_pass(scene: Scene, index: int, num) -> str:
    """The pose ``x,y,phi`` at which opening ``index``'s best-heading passage crosses the
    wall's centre (the row canonical demonstrations put there: narrowpass/data/canonical.py),
    or "none" where the object passes at no fixed heading."""
    from geomjax.baselines.openings import passage_pose

    pose = passage_pose(scene, index)
    if pose is None:
        return "none"
    rect = scene.openings[index]
    return f"{num((rect.x[0] + rect.x[1]) / 2)},{num(pose[0])},{num(pose[1])}"


def opening_rows(scene: Scene, index: int, num) -> str:
    """The x of opening ``index``'s K rows as canonical demonstrations anchor them
    (``augment canonical=true canonical_x=exact``): the entry, the wall's centre, the exit."""
    from geomjax.baselines.openings import ANCHOR_DISTANCE, anchor_xs

    return ",".join(num(x) for x in anchor_xs(scene, ANCHOR_DISTANCE)[index])


def opening_fit(scene: Scene, index: int, num) -> str:
    """What fits through opening ``index``: the heading intervals (radians) at which the object
    passes the wall at a fixed heading, and the best one with the y of its passage at the
    wall's centre (geomjax.difficulty, the numbers ``opening_best_heading`` uses)."""
    rect = scene.openings[index]
    verts = tuple(tuple(float(c) for c in v) for v in scene.object.vertices)
    spans, phi, y = _fit_numbers(verts, (float(rect.x[0]), float(rect.x[1])), (float(rect.y[0]), float(rect.y[1])))
    if not spans:
        return "fits no fixed heading"
    text = "fits phi " + " or ".join(f"[{num(a)},{num(b)}]" for a, b in spans)
    if phi is not None and y is not None:
        text += f"; best phi {num(phi)} at y {num(y)}"
    return text


def resolve_template(name: str) -> Path:
    """A template name from the config as a file: absolute, cwd-relative, or under conf/prompt/."""
    path = Path(name).expanduser()
    candidates = [path] if path.is_absolute() else [Path.cwd() / path, conf_dir() / "prompt" / path]
    for cand in candidates:
        if cand.is_file():
            return cand
    raise PromptError(f"prompt.template={name}: no such file (looked in "
                      f"{', '.join(str(c.parent) for c in candidates)})")


class PromptBuilder:
    """Scene -> chat messages with the configured template.

    ``messages(scene, note)`` is what a policy receives; ``render`` is the user message
    alone; ``expected_rows`` is what the parser requires; ``failure_note`` writes the note
    of failure-driven SFT; ``answer`` writes a demonstration in the accepted form.
    """

    def __init__(self, cfg: Mapping[str, Any] | PromptConfig | None = None) -> None:
        self.cfg = cfg if isinstance(cfg, PromptConfig) else PromptConfig.from_cfg(cfg)
        path = resolve_template(self.cfg.template)
        env = jinja2.Environment(
            loader=jinja2.FileSystemLoader(str(path.parent)),
            undefined=jinja2.StrictUndefined,  # a typo in a template fails loudly
            trim_blocks=True,
            lstrip_blocks=True,
            keep_trailing_newline=False,
            autoescape=False,  # plain text for a model, not HTML
        )
        env.filters["num"] = self.num
        try:
            self._template = env.get_template(path.name)
        except jinja2.TemplateSyntaxError as err:
            raise PromptError(f"{path}:{err.lineno}: template syntax error: {err.message}") from None
        self.template_path = path

    # -- numbers ---------------------------------------------------------------------

    def num(self, value: float) -> str:
        """One number at the configured precision (also the template filter ``num``)."""
        return format_number(value, self.cfg.decimals, self.cfg.strip_zeros)

    def _interval(self, lo: float, hi: float) -> str:
        return f"[{self.num(lo)},{self.num(hi)}]"

    def scene_json(self, scene: Scene) -> str:
        """Compact JSON of what the verifier uses: workspace, obstacles, object, start, goal."""
        data = {
            "workspace": {"x": list(scene.workspace.x), "y": list(scene.workspace.y)},
            "obstacles": [{"x": list(o.x), "y": list(o.y)} for o in scene.obstacles],
            "object": {"name": scene.object.name,
                       "vertices": [list(v) for v in scene.object.vertices]},
            "start": list(scene.start),
            "goal": list(scene.goal),
        }
        return self._json(data)

    def _json(self, value: Any) -> str:
        if isinstance(value, Mapping):
            return "{" + ",".join(f"{self._json(str(k))}:{self._json(v)}" for k, v in value.items()) + "}"
        if isinstance(value, (list, tuple)):
            return "[" + ",".join(self._json(v) for v in value) + "]"
        if isinstance(value, str):
            return json.dumps(value)
        return self.num(float(value))

    # -- the prompt ------------------------------------------------------------------

    @staticmethod
    def expected_rows(scene: Scene | Mapping[str, Any]) -> int:
        """Rows the answer must have: K x number of openings."""
        scene = _as_scene(scene)
        return scene.waypoints_per_opening * len(scene.openings)

    def context(self, scene: Scene, note: str | None) -> dict[str, Any]:
        """The template's variables (documented at the top of conf/prompt/default.jinja)."""
        openings = [
            {"x": self._interval(*o.x), "y": self._interval(*o.y), "width": self.num(o.y[1] - o.y[0]),
             "thickness": self.num(o.x[1] - o.x[0]), "centre_y": self.num((o.y[0] + o.y[1]) / 2),
             "centre_x": self.num((o.x[0] + o.x[1]) / 2),
             "fits": _Lazy(lambda i=i: opening_fit(scene, i, self.num)),
             "passage": _Lazy(lambda i=i: opening_pass(scene, i, self.num)),
             "rows_x": _Lazy(lambda i=i: opening_rows(scene, i, self.num))}
            for i, o in enumerate(scene.openings)
        ]
        gaps = [
            {"a": i + 1, "b": i + 2, "x": self._interval(a.x[1], b.x[0]),
             "length": self.num(b.x[0] - a.x[1]),
             "shift": self.num((b.y[0] + b.y[1]) / 2 - (a.y[0] + a.y[1]) / 2)}
            for i, (a, b) in enumerate(zip(scene.openings[:-1], scene.openings[1:], strict=True))
        ]
        verts = np.asarray(scene.object.vertices, dtype=np.float64)
        _, longest = extents([tuple(v) for v in verts])
        obj = {"cross_section": self.num(verts[:, 1].max() - verts[:, 1].min()),
               "length": self.num(verts[:, 0].max() - verts[:, 0].min()),
               "longest": self.num(longest)}
        return {
            "scene": scene,
            "header": HEADER,
            "rows": self.expected_rows(scene),
            "k": scene.waypoints_per_opening,
            "n_openings": len(scene.openings),
            "object_name": scene.object.name,
            "answer_decimals": self.cfg.answer_decimals,
            "ws": {"x": self._interval(*scene.workspace.x), "y": self._interval(*scene.workspace.y)},
            "lin": self.num(scene.limits.max_step_lin),
            "ang": self.num(scene.limits.max_step_ang),
            "scene_json": self.scene_json(scene),
            "openings": openings,
            "gaps": gaps,
            "obj": obj,
            "note": note or None,
        }

    def render(self, scene: Scene | Mapping[str, Any], note: str | None = None) -> str:
        """The user message for ``scene`` (with the failure note in its slot, if any)."""
        scene = _as_scene(scene)
        try:
            text = self._template.render(**self.context(scene, note))
        except jinja2.UndefinedError as err:
            raise PromptError(f"{self.template_path}: {err.message}") from None
        return "\n".join(line.rstrip() for line in text.strip().splitlines())

    def messages(self, scene: Scene | Mapping[str, Any], note: str | None = None) -> list[dict[str, str]]:
        """Chat messages: the configured system message (if any), then the user message."""
        msgs = [{"role": "system", "content": self.cfg.system}] if self.cfg.system else []
        msgs.append({"role": "user", "content": self.render(scene, note)})
        return msgs

    def answer(self, waypoints) -> str:
        """A demonstration as the answer text the strict parser accepts (SFT target)."""
        return format_waypoints(waypoints, self.cfg.answer_decimals, self.cfg.answer_strip_zeros)

    def failure_note(self, verdict: Mapping[str, Any] | None = None, **kwargs: Any) -> str:
        """:func:`failure_note` with this config's note texts."""
        return failure_note(verdict, templates=self.cfg.notes, **kwargs)


def _as_scene(scene: Scene | Mapping[str, Any]) -> Scene:
    return scene if isinstance(scene, Scene) else parse_scene(scene)


def failure_note(verdict: Mapping[str, Any] | None = None, *, waypoint_index: int | None = None,
                 violation: str | None = None, n_waypoints: int | None = None,
                 parse_reason: ParseReason | str | None = None,
                 templates: Mapping[str, str] | None = None) -> str:
    """The failure note (docs/design.md#prompt-and-failure-notes): first failing waypoint and violation, or "feasible".

    Pass a verdict dict (``feasible``, ``violation``, ``first_fail_waypoint``) or the two
    fields directly; ``parse_reason`` (the last answer did not parse) takes precedence.
    ``waypoint_index`` indexes P = [start, w1..wn, goal]: 1..n is row i of the answer,
    n + 1 the goal (``n_waypoints`` = n lets the note say so), 0 the start.
    """
    texts = {**DEFAULT_NOTES, **(templates or {})}
    if parse_reason is not None:
        reason = parse_reason.value if isinstance(parse_reason, ParseReason) else str(parse_reason)
        return texts["unparsed"].format(reason=reason)
    if verdict is not None:
        if verdict.get("feasible"):
            return texts["feasible"]
        violation = verdict.get("violation") if violation is None else violation
        if waypoint_index is None:
            waypoint_index = verdict.get("first_fail_waypoint")
    elif violation is None:
        return texts["feasible"]
    if violation not in VIOLATIONS:
        raise ValueError(f"violation={violation!r}: expected one of {', '.join(VIOLATIONS)}")
    if waypoint_index is None or isinstance(waypoint_index, bool) or int(waypoint_index) < 0:
        raise ValueError(f"waypoint_index={waypoint_index!r}: a failed verdict needs an index >= 0")
    i = int(waypoint_index)
    if i == 0:
        where = "the start"
    elif n_waypoints is not None and i == n_waypoints + 1:
        where = "the segment to the goal"
    elif n_waypoints is not None and i > n_waypoints + 1:
        raise ValueError(f"waypoint_index={i} > n_waypoints + 1 = {n_waypoints + 1}")
    else:
        where = f"the segment to row {i}"
    return texts["failed"].format(waypoint=i, where=where, violation=violation)


def note_for(result: Any, verdict: Mapping[str, Any] | None, n_waypoints: int,
             templates: Mapping[str, str] | None = None) -> str:
    """The note for one attempt given its ParseResult and (when it parsed) its verdict."""
    if not getattr(result, "ok", False):
        return failure_note(parse_reason=getattr(result, "reason", None) or "unparsed",
                            templates=templates)
    return failure_note(verdict, n_waypoints=n_waypoints, templates=templates)


__all__ = ["PromptBuilder", "PromptConfig", "PromptError", "failure_note", "note_for",
           "resolve_template"]
