"""``narrowpass record scenes=FILE.jsonl``: the keyboard GUI for human demonstrations."""

from __future__ import annotations

from collections.abc import Sequence

from geomjax.errors import UsageError
from narrowpass.compose import compose_command
from narrowpass.gui.record import RecordConfig, RecorderView, RecordSession, pick_gui_backend


def cmd_record(overrides: Sequence[str]) -> None:
    """Record demonstrations: scenes=FILE.jsonl [out=DIR start=0 ids=[...] record.*]."""
    from geomjax.scene import load_scenes
    from geomjax.scoring import ScoringConfig

    cfg = compose_command("record_cmd", overrides)
    if cfg.scenes is None:
        raise UsageError("missing required setting(s): scenes=...")
    scenes = load_scenes(cfg.scenes)
    ids = [str(i) for i in (cfg.ids or [])]
    if ids:
        by_id = {s.id: s for s in scenes}
        unknown = [i for i in ids if i not in by_id]
        if unknown:
            raise UsageError(f"ids=: not in {cfg.scenes}: {', '.join(unknown)}")
        scenes = [by_id[i] for i in ids]
    if not scenes:
        raise UsageError(f"scenes={cfg.scenes}: the file holds no scenes")
    try:
        scoring = ScoringConfig.from_cfg(cfg)
    except ValueError as err:
        raise UsageError(str(err)) from None
    record_cfg = RecordConfig.from_cfg(cfg.record)
    start = int(cfg.start)
    if not 0 <= start < len(scenes):
        raise UsageError(f"start={start}: must be in 0..{len(scenes) - 1} ({len(scenes)} scenes)")
    pick_gui_backend(cfg.backend)  # before the session: no JAX compile for a window that cannot open
    session = RecordSession(scenes, record_cfg, cfg.out, scoring, index=start)
    session.warm_up()  # compile densify + verify while the user places the first waypoints
    import matplotlib.pyplot as plt

    view = RecorderView(session)
    plt.show()
    del view
    print(f"saved {len(session.saved)} demonstration(s) to {session.out_dir}")
