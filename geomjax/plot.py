"""Scene figures: workspace, obstacles in grey, openings, object footprints.

Matplotlib with the Agg backend unless a GUI asked for another, so figures render on a
headless machine (CI, the demo) the same as on a desktop.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

if matplotlib.get_backend().lower() not in ("agg",) and not matplotlib.is_interactive():
    matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon as PolygonPatch  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from geomjax.scene import Scene, footprint  # noqa: E402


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
    if states is not None:
        for q in states[::max(1, every)]:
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


def save_scene_grid(scenes: Sequence[Scene], path: str | Path, columns: int = 3,
                    trajectories: Sequence[np.ndarray | None] | None = None) -> Path:
    """A grid of scenes in one PNG (or PDF, by suffix); returns the path written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = max(1, -(-len(scenes) // columns))
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 2.9 * rows), squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k < len(scenes):
            draw_scene(ax, scenes[k], None if trajectories is None else trajectories[k])
        else:
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
