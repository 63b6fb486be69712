"""The difficulty figure (issue 9): per scene, the heading range that fits each opening,
and the policies' plans side by side.

``save_difficulty_figure(scenes, plans, out_path)``: one row per scene; column 0 shows,
for each opening (x axis, in travel order), the headings (degrees, y axis) at which the
object can pass that wall alone (geomjax.difficulty), with the heading-0 line and, where
one heading fits every opening, that common band; the other columns are the plans
(narrowpass.viz.plot.Plan, completed: dense states and verdicts) grouped by scene id and label,
as in ``narrowpass plot``'s comparison figure. Plans of scenes not in ``scenes`` are
ignored; a scene without plans gets only its heading panel.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from geomjax.scene import Scene
from narrowpass.viz.plot import Plan, PlotError, _grid, _save, comparison_table, draw_plan


def draw_heading_ranges(ax, scene: Scene, step: float = math.radians(5.0)) -> None:
    """Fitting headings per opening as vertical bars (one tick per sampled heading)."""
    from geomjax.difficulty import opening_masks

    grid, masks = opening_masks(scene, step)
    deg = np.degrees(grid)
    for k, mask in enumerate(masks):
        ax.bar(np.full(mask.sum(), k + 1), np.full(mask.sum(), math.degrees(step)),
               bottom=deg[mask] - math.degrees(step) / 2, width=0.6, color="tab:blue", alpha=0.7)
    common = np.logical_and.reduce(masks) if masks else np.zeros(len(grid), bool)
    if common.any():
        for d in deg[common]:
            ax.axhspan(d - math.degrees(step) / 2, d + math.degrees(step) / 2, color="tab:green",
                       alpha=0.15, lw=0)
    ax.axhline(0.0, color="0.4", lw=0.8, ls="--")
    ax.set_xlim(0.4, len(masks) + 0.6)
    ax.set_ylim(-180, 180)
    ax.set_xticks(range(1, len(masks) + 1))
    ax.set_yticks([-180, -90, 0, 90, 180])
    ax.set_xlabel("opening", fontsize=7)
    ax.set_ylabel("heading that fits (deg)", fontsize=7)
    ax.tick_params(labelsize=7)
    ax.set_title(f"{scene.id} ({scene.object.name}): "
                 f"{'one heading fits all' if common.any() else 'no common heading'}", fontsize=8)


def save_difficulty_figure(scenes: Sequence[Scene], plans: Sequence[Plan], out_path: str | Path,
                           dpi: int = 110, every: int = 4) -> Path:
    """Write the figure (suffix .png or .pdf) and return its path."""
    if not scenes:
        raise PlotError("no scenes to draw")
    by_id = {s.id: s for s in scenes}
    plans = [p for p in plans if p.key in by_id]
    ids, labels, table = comparison_table(plans) if plans else ([], [], [])
    rows = {sid: row for sid, row in zip(ids, table, strict=True)}
    fig, axes = _grid(len(scenes), 1 + len(labels))
    for r, scene in enumerate(scenes):
        draw_heading_ranges(axes[r, 0], scene)
        row = rows.get(scene.id, [None] * len(labels))
        for c, plan in enumerate(row):
            ax = axes[r, c + 1]
            if plan is None:
                ax.axis("off")
                ax.text(0.5, 0.5, f"{labels[c]}: no plan", transform=ax.transAxes, ha="center",
                        fontsize=7, color="0.4")
            else:
                draw_plan(ax, plan, every=every, title=labels[c])
    return _save(fig, out_path, dpi)
