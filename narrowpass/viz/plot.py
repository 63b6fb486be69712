"""Scene and plan figures: obstacles in grey, openings, waypoints, footprints, failures.

Figures are built on :class:`matplotlib.figure.Figure` objects, never through pyplot, so
that drawing a file needs no backend choice and leaves no global state behind: the same
code renders on a headless machine (CI, the demo) and inside the recording GUI, which
owns the only pyplot window (:mod:`narrowpass.gui.record`).

A *plan* is what one panel shows: a scene, optionally the waypoints a policy wrote, the
dense trajectory they became, and its verdict. :func:`complete_plans` fills in what a
plan lacks (densify waypoints, verify states) so a figure can be drawn from any of the
JSONL records the tools write.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch
from matplotlib.patches import Rectangle

from geomjax.errors import UserError
from geomjax.scene import Scene, footprint

FIGURE_SUFFIXES = (".png", ".pdf")
FAILURE_COLOR = "tab:red"
FAILURE_GID = "first_failure"  # gid of the failure footprint(s) and its label: tests find them by it
# Steps whose failure lies between two states: both ends are marked.
STEP_VIOLATIONS = ("swept_collision", "step_size")


class PlotError(UserError):
    """A figure cannot be made from the given input (bad path, missing densifier, ...)."""


@dataclass(frozen=True)
class Plan:
    """One panel of a plan figure.

    ``segment`` (T,) maps each dense state to the index in P = [start, w1..wn, goal] of
    the waypoint that ends its segment, and ``fallback`` (len(P)-1,) marks segments the
    densifier could only interpolate; both are known only when the densifier made
    ``states`` here. ``where`` (file:line) names the input record in error messages.
    """

    scene: Scene
    waypoints: np.ndarray | None = None
    states: np.ndarray | None = None
    verdict: dict | None = None
    label: str | None = None
    scene_id: str | None = None
    segment: np.ndarray | None = None
    fallback: np.ndarray | None = None
    where: str = "<plan>"

    @property
    def key(self) -> str:
        """The scene id plans are grouped by: the record's ``scene_id``, else the scene's."""
        return self.scene_id or self.scene.id


# ----------------------------------------------------------------------------------------
# Completing plans: densify, verify


def complete_plans(plans: Sequence[Plan], scorer=None) -> list[Plan]:
    """Densify plans that have waypoints but no states; verify those without a verdict.

    Everything goes through the shared pipeline (:class:`geomjax.scoring.PlanScorer`, a
    default one when ``scorer`` is None): plans of one scene are densified together and all
    of them verified in one kernel call, so a figure shows exactly the verdict that
    ``narrowpass verify`` and evaluation give. A verdict already in the record is kept.
    """
    from geomjax.scoring import PlanInput, PlanScorer

    out = list(plans)
    todo = [k for k, p in enumerate(out)
            if (p.states is None and p.waypoints is not None)
            or (p.verdict is None and p.states is not None)]
    if not todo:
        return out
    if scorer is None:
        scorer = PlanScorer()
    groups: dict[str, list[int]] = {}
    for k in todo:
        groups.setdefault(out[k].scene.to_json(), []).append(k)
    order = list(groups.values())
    inputs = []
    for index in order:
        row = []
        for k in index:
            plan = out[k]
            row.append(PlanInput(states=plan.states) if plan.states is not None
                       else PlanInput(waypoints=np.asarray(plan.waypoints, np.float64).reshape(-1, 3)))
        inputs.append((out[index[0]].scene, row))
    try:
        scored = scorer.score_groups(inputs)
    except ImportError as err:  # a trimmed build without the densifier
        raise PlotError(f"the densifier is not available ({err})") from None
    for index, group in zip(order, scored, strict=True):
        for k, score in zip(index, group, strict=True):
            plan = out[k]
            if score.dense is not None:
                plan = replace(plan, states=np.asarray(score.dense.states, np.float64),
                               segment=np.asarray(score.dense.segment),
                               fallback=np.asarray(score.dense.fallback, dtype=bool))
            out[k] = replace(plan, verdict=plan.verdict if plan.verdict is not None else score.verdict)
    return out


# ----------------------------------------------------------------------------------------
# Drawing


def draw_scene(ax, scene: Scene, states: np.ndarray | None = None, every: int = 4) -> None:
    """Draw ``scene`` on ``ax``; with ``states``, also the footprint every ``every`` states."""
    ws = scene.workspace
    ax.add_patch(Rectangle((ws.x[0], ws.y[0]), ws.x[1] - ws.x[0], ws.y[1] - ws.y[0],
                           fill=False, edgecolor="black", linewidth=1.2))
    for o in scene.obstacles:
        ax.add_patch(Rectangle((o.x[0], o.y[0]), o.x[1] - o.x[0], o.y[1] - o.y[0],
                               facecolor="0.55", edgecolor="0.3"))
    for k, o in enumerate(scene.openings):
        ax.add_patch(Rectangle((o.x[0], o.y[0]), o.x[1] - o.x[0], o.y[1] - o.y[0],
                               facecolor="tab:green", alpha=0.25, edgecolor="tab:green"))
        ax.text((o.x[0] + o.x[1]) / 2, o.y[1] + 0.1, f"O{k + 1}", ha="center", fontsize=7)
    verts = np.asarray(scene.object.vertices)
    if states is not None and len(states):
        shown = list(range(0, len(states), max(1, every)))
        if shown[-1] != len(states) - 1:
            shown.append(len(states) - 1)
        for q in states[shown]:
            ax.add_patch(PolygonPatch(footprint(q, verts), closed=True, fill=False,
                                      edgecolor="tab:blue", alpha=0.35, linewidth=0.6))
        ax.plot(states[:, 0], states[:, 1], color="tab:blue", linewidth=0.8)
    for pose, color, label in ((scene.start, "tab:orange", "start"), (scene.goal, "tab:purple", "goal")):
        ax.add_patch(PolygonPatch(footprint(pose, verts), closed=True, facecolor=color,
                                  alpha=0.7, edgecolor="black", linewidth=0.6, label=label))
    ax.set_xlim(ws.x[0] - 0.3, ws.x[1] + 0.3)
    ax.set_ylim(ws.y[0] - 0.3, ws.y[1] + 0.3)
    ax.set_aspect("equal")
    ax.set_title(f"{scene.id} ({scene.object.name}, {len(scene.openings)} openings)", fontsize=8)
    ax.tick_params(labelsize=6)


def draw_waypoints(ax, scene: Scene, waypoints: np.ndarray, color: str = "black",
                   outline: bool = False) -> None:
    """Waypoints as numbered dots with a heading tick; ``outline`` adds dashed footprints."""
    waypoints = np.asarray(waypoints, dtype=np.float64).reshape(-1, 3)
    if not len(waypoints):
        return
    verts = np.asarray(scene.object.vertices)
    size = 0.25 * float(np.max(np.linalg.norm(verts, axis=1)))
    for k, q in enumerate(waypoints):
        if outline:
            ax.add_patch(PolygonPatch(footprint(q, verts), closed=True, fill=False,
                                      edgecolor=color, linestyle="--", linewidth=0.7))
        ax.plot([q[0], q[0] + size * np.cos(q[2])], [q[1], q[1] + size * np.sin(q[2])],
                color=color, linewidth=0.9)
        ax.annotate(f"w{k + 1}", (q[0], q[1]), xytext=(3, 3), textcoords="offset points",
                    fontsize=6, color=color)
    ax.plot(waypoints[:, 0], waypoints[:, 1], "o", markersize=3.5, markerfacecolor="white",
            markeredgecolor=color, linestyle="none", label="waypoints")


def verdict_text(verdict: dict | None) -> str:
    """One-line summary: 'feasible, R=1.000' or 'collision @ state 41 (w3), R=0.93'."""
    if verdict is None:
        return "not verified"
    if verdict.get("feasible"):
        text = "feasible"
    elif verdict.get("violation"):
        text = str(verdict["violation"])
        if verdict.get("first_fail_state") is not None:
            text += f" @ state {verdict['first_fail_state']}"
        if verdict.get("first_fail_waypoint") is not None:
            text += f" (w{verdict['first_fail_waypoint']})"
    else:
        reason = verdict.get("parse_error") or verdict.get("error") or verdict.get("reason")
        text = f"infeasible ({reason})" if reason else "infeasible"
    if verdict.get("reward") is not None:
        text += f", R={float(verdict['reward']):.3g}"
    return text


def failure_states(verdict: dict | None, n_states: int) -> list[int]:
    """Dense indices to mark red: the failing state, and its predecessor for a step failure."""
    if not verdict or verdict.get("feasible") or verdict.get("first_fail_state") is None:
        return []
    h = int(verdict["first_fail_state"])
    if not 0 <= h < n_states:
        return []
    if verdict.get("violation") in STEP_VIOLATIONS and h >= 1:
        return [h - 1, h]
    return [h]


def draw_failure(ax, scene: Scene, states: np.ndarray, verdict: dict | None) -> bool:
    """Mark the first failure in red with its violation type; False if there is none."""
    marked = failure_states(verdict, len(states))
    if not marked:
        return False
    verts = np.asarray(scene.object.vertices)
    violation = verdict.get("violation") or "failure"
    for h in marked:
        ax.add_patch(PolygonPatch(footprint(states[h], verts), closed=True,
                                  facecolor=FAILURE_COLOR, alpha=0.55, edgecolor="darkred",
                                  linewidth=1.0, gid=FAILURE_GID, zorder=5,
                                  label=f"first failure: {violation}"))
    q = states[marked[-1]]
    ws = scene.workspace
    dy = 0.12 * (ws.y[1] - ws.y[0])
    below = q[1] - dy > ws.y[0] + 0.3 * dy
    ax.annotate(violation, xy=(q[0], q[1]), xytext=(q[0], q[1] - dy if below else q[1] + dy),
                ha="center", va="top" if below else "bottom", color=FAILURE_COLOR, fontsize=7,
                fontweight="bold", gid=FAILURE_GID, zorder=6,
                arrowprops={"arrowstyle": "->", "color": FAILURE_COLOR, "linewidth": 0.8})
    return True


def draw_plan(ax, plan: Plan, every: int = 4, title: str | None = None) -> None:
    """A plan panel: scene, dense footprints, waypoints, first failure, verdict in the title.

    Segments the densifier could not plan (straight fallbacks) are drawn dashed orange so
    that a reader sees where the planner, not the waypoints, gave up.
    """
    states = plan.states
    draw_scene(ax, plan.scene, states, every=every)
    if states is not None and plan.segment is not None and plan.fallback is not None:
        for seg in np.flatnonzero(plan.fallback):
            # Segment j runs P[j] -> P[j+1]; its states carry segment index j+1. Prepend
            # the state before the first one so that the dashed line starts at P[j].
            index = np.flatnonzero(plan.segment == seg + 1)
            if len(index):
                index = np.concatenate([[max(0, index[0] - 1)], index])
                ax.plot(states[index, 0], states[index, 1], color="tab:orange", linestyle="--",
                        linewidth=1.0, label="fallback segment")
    if plan.waypoints is not None:
        draw_waypoints(ax, plan.scene, plan.waypoints)
    if states is not None:
        draw_failure(ax, plan.scene, states, plan.verdict)
    elif plan.verdict is None:
        ax.text(0.5, 0.5, "no plan", transform=ax.transAxes, ha="center", color=FAILURE_COLOR)
    head = title if title is not None else (plan.label or "")
    lines = [f"{head}  {plan.key}".strip(), verdict_text(plan.verdict)]
    ok = bool(plan.verdict and plan.verdict.get("feasible"))
    ax.set_title("\n".join(lines), fontsize=8, color="darkgreen" if ok else
                 ("black" if plan.verdict is None else "darkred"))


# ----------------------------------------------------------------------------------------
# Figures


def check_figure_path(path: str | Path) -> Path:
    """``path`` as a Path if its suffix names a supported format; PlotError otherwise."""
    path = Path(path)
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise PlotError(f"out={path}: the figure format comes from the suffix; use "
                        f"{' or '.join(FIGURE_SUFFIXES)}")
    return path


def _save(fig: Figure, path: str | Path, dpi: int) -> Path:
    """Write ``fig`` atomically (a temp file renamed into place): no half-written figure."""
    path = check_figure_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lower()[1:])
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _grid(rows: int, columns: int, width: float = 4.2, height: float = 2.9):
    fig = Figure(figsize=(width * columns, height * rows), layout="constrained")
    return fig, fig.subplots(rows, columns, squeeze=False)


def save_scene_grid(scenes: Sequence[Scene], path: str | Path, columns: int = 3,
                    trajectories: Sequence[np.ndarray | None] | None = None,
                    dpi: int = 110, every: int = 4) -> Path:
    """A grid of scenes in one PNG (or PDF, by suffix); returns the path written."""
    columns = max(1, min(int(columns), max(1, len(scenes))))
    rows = max(1, -(-len(scenes) // columns))
    fig, axes = _grid(rows, columns)
    for k, ax in enumerate(axes.flat):
        if k < len(scenes):
            draw_scene(ax, scenes[k], None if trajectories is None else trajectories[k], every=every)
        else:
            ax.axis("off")
    return _save(fig, path, dpi)


def save_plan_grid(plans: Sequence[Plan], path: str | Path, columns: int = 3,
                   dpi: int = 110, every: int = 4) -> Path:
    """Plans in a grid, one panel each, read row by row; returns the path written."""
    if not plans:
        raise PlotError("no plans to draw")
    columns = max(1, min(int(columns), len(plans)))
    rows = -(-len(plans) // columns)
    fig, axes = _grid(rows, columns)
    for k, ax in enumerate(axes.flat):
        if k < len(plans):
            draw_plan(ax, plans[k], every=every)
        else:
            ax.axis("off")
    return _save(fig, path, dpi)


def comparison_table(plans: Sequence[Plan]) -> tuple[list[str], list[str], list[list[Plan | None]]]:
    """Group plans by scene id: (scene ids, column labels, rows of plans or None).

    Scenes and labels keep the order of their first appearance. A plan without a label
    takes "plan j" from its position within its scene; a label repeated within one scene
    gets " (2)", " (3)", ... so that no plan is silently dropped.
    """
    ids: list[str] = []
    labels: list[str] = []
    cells: dict[tuple[str, str], Plan] = {}
    seen: dict[str, int] = {}
    for plan in plans:
        if plan.key not in seen:
            seen[plan.key] = 0
            ids.append(plan.key)
        seen[plan.key] += 1
        label = plan.label or f"plan {seen[plan.key]}"
        base, dup = label, 1
        while (plan.key, label) in cells:
            dup += 1
            label = f"{base} ({dup})"
        cells[(plan.key, label)] = plan
        if label not in labels:
            labels.append(label)
    table = [[cells.get((sid, label)) for label in labels] for sid in ids]
    return ids, labels, table


def save_comparison(plans: Sequence[Plan], path: str | Path, dpi: int = 110,
                    every: int = 4) -> Path:
    """The qualitative figure: one row per scene, one column per policy (label).

    Every panel is titled with its label, so a column stays readable when cropped; a
    policy without a plan for some scene leaves that cell blank with a note.
    """
    if not plans:
        raise PlotError("no plans to draw")
    ids, labels, table = comparison_table(plans)
    fig, axes = _grid(len(ids), len(labels))
    for r, row in enumerate(table):
        for c, plan in enumerate(row):
            ax = axes[r, c]
            if plan is None:
                ax.axis("off")
                ax.text(0.5, 0.5, f"{labels[c]}: no plan for {ids[r]}", transform=ax.transAxes,
                        ha="center", fontsize=7, color="0.4")
            else:
                draw_plan(ax, plan, every=every, title=labels[c])
    return _save(fig, path, dpi)
