"""``narrowpass plot``: scene figures from a scene file (see :mod:`geomjax.plot`)."""

from __future__ import annotations

from collections.abc import Sequence

from geomjax.cli import UsageError, compose


def cmd_plot(overrides: Sequence[str]) -> None:
    """Draw scenes: scenes=FILE.jsonl out=FIG.png [n=6 columns=3]."""
    from geomjax.plot import save_scene_grid
    from geomjax.scene import iter_scenes

    cfg = compose("plot_cmd", overrides)
    scenes = []
    for scene in iter_scenes(cfg.scenes):
        if len(scenes) >= int(cfg.n):
            break
        scenes.append(scene)
    if not scenes:
        raise UsageError(f"scenes={cfg.scenes}: the file holds no scenes")
    path = save_scene_grid(scenes, cfg.out, columns=int(cfg.columns))
    print(f"wrote {path}")
