"""The recording GUI: the pure state machine, the headless view driven by key events, saving."""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import sys
import textwrap
from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.backend_bases import KeyEvent  # noqa: E402
from support import StraightDensifier, tiny_scene  # noqa: E402

from geomjax.errors import UsageError
from geomjax.scene import Scene  # noqa: E402
from narrowpass.cli import main
from narrowpass.compose import compose
from narrowpass.gui.record import (  # noqa: E402
    RecordConfig,
    RecorderState,
    RecorderView,
    RecordSession,
    waypoints_csv,
    write_new_file,
)
from narrowpass.viz.plot import FAILURE_GID  # noqa: E402


def press(state, *keys):
    return [state.handle_key(k) for k in keys]


CFG = RecordConfig(step_lin=0.1, step_ang=0.1, fine=0.5)
GUI_CFG = RecordConfig(step_lin=0.2, step_ang=0.1)  # bigger steps: fewer (slow) redraws


def test_state_moves_rotates_and_clamps():
    s = RecorderState([tiny_scene()], CFG)
    assert s.pose == (1.0, 2.0, 0.0)
    assert press(s, "right", "right", "up") == ["move", "move", "move"]
    assert np.allclose(s.pose, (1.2, 2.1, 0.0))
    press(s, "left", "down", "shift+left")  # shift: a fine step
    assert np.allclose(s.pose, (1.05, 2.0, 0.0))
    assert press(s, "a", "a", "d", "A") == ["rotate"] * 4
    assert np.allclose(s.pose[2], 0.1 + 0.05)
    for _ in range(40):
        s.handle_key("d")
    assert -math.pi <= s.pose[2] < math.pi  # wrapped
    for _ in range(100):
        s.handle_key("left")
    assert s.pose[0] == 0.0  # the reference point stays in the workspace
    assert s.handle_key("z") is None and s.handle_key(None) is None and s.waypoints == []


def test_state_record_undo_clear_reset():
    s = RecorderState([tiny_scene(k=2)], CFG)
    rev = s.revision
    assert press(s, "right", "enter", "right", "enter") == ["move", "record", "move", "record"]
    assert np.allclose(s.waypoints, [(1.1, 2.0, 0.0), (1.2, 2.0, 0.0)]) and s.revision == rev + 2
    assert s.save_problem() is None
    assert s.handle_key("backspace") == "undo" and len(s.waypoints) == 1
    assert "needs 2" in s.save_problem()
    assert s.handle_key("r") == "reset" and s.pose == (1.0, 2.0, 0.0) and len(s.waypoints) == 1
    assert s.handle_key("c") == "clear" and s.waypoints == []
    assert "nothing to save" in s.save_problem()


def test_state_next_prev_keep_each_scene():
    s = RecorderState([tiny_scene("a"), tiny_scene("b", 1.0)], CFG)
    press(s, "up", "enter")
    assert s.handle_key("n") == "next" and s.scene.id == "b"
    assert s.pose == (1.0, 2.0, 0.0) and s.waypoints == []
    assert s.handle_key("n") == "next" and s.scene.id == "b" and "no next" in s.message
    assert s.handle_key("p") == "prev" and s.scene.id == "a"
    assert np.allclose(s.pose, (1.0, 2.1, 0.0)) and len(s.waypoints) == 1
    assert s.handle_key("p") == "prev" and s.index == 0 and "no previous" in s.message
    with pytest.raises(UsageError):
        RecorderState([tiny_scene()], CFG, index=3)


def test_csv_and_never_overwrite(tmp_path):
    text = waypoints_csv([(1.0, -0.0, 0.5)], decimals=3)
    assert text == "x,y,phi\n1.000,0.000,0.500\n"
    first = write_new_file(tmp_path, "s", ".csv", text)
    second = write_new_file(tmp_path, "s", ".csv", "other\n")
    assert (first.name, second.name) == ("s.csv", "s-1.csv")
    assert first.read_text() == text and sorted(p.name for p in tmp_path.iterdir()) == ["s-1.csv", "s.csv"]


def key(fig, name):
    fig.canvas.callbacks.process("key_press_event", KeyEvent("key_press_event", fig.canvas, key=name))


def current_pose_patch(view):
    return next(p for p in view.ax.patches if p.get_gid() == "current_pose")


@pytest.fixture
def gui(tmp_path):
    scenes = [tiny_scene("a"), tiny_scene("b", 1.0)]
    session = RecordSession(scenes, GUI_CFG, tmp_path / "rec", densifier_factory=StraightDensifier)
    fig = plt.figure(figsize=(5, 3.5), dpi=60)
    closed = []
    view = RecorderView(session, fig=fig, on_quit=lambda: closed.append(True))
    yield SimpleNamespace(session=session, fig=fig, view=view, closed=closed, out=tmp_path / "rec")
    plt.close(fig)


def test_view_keys_drive_the_session(gui):
    fig, state = gui.fig, gui.session.state
    # matplotlib's own bindings (s: save figure, c: back, q: quit ...) are disconnected.
    assert gui.fig.canvas.manager.key_press_handler_id not in fig.canvas.callbacks.callbacks["key_press_event"]
    assert "C1 ok" in gui.view.status.get_text() and "C2 ok" in gui.view.status.get_text()
    for _ in range(7):
        key(fig, "right")  # x = 2.4: the bar's nose (x + 0.5) is past the wall face at 2.8
    assert np.allclose(state.pose, (2.4, 2.0, 0.0)) and gui.session.live["c2"] is False
    for _ in range(3):
        key(fig, "up")  # y = 2.6: the nose is in the upper wall
    assert gui.session.live == {"c1": False, "c2": True}
    assert "C2 collision" in gui.view.status.get_text()
    assert matplotlib.colors.to_hex(current_pose_patch(gui.view).get_facecolor()) == matplotlib.colors.to_hex("tab:red")
    key(fig, "r")
    assert state.pose == (1.0, 2.0, 0.0) and gui.session.live["c2"] is False
    key(fig, "enter")
    key(fig, "s")  # matplotlib's own "s" (save figure) must not fire: our save runs
    assert len(gui.session.saved) == 1
    key(fig, "c")
    assert state.waypoints == []
    key(fig, "n")
    assert state.scene.id == "b" and "scene 2/2 b" in gui.view.status.get_text()
    key(fig, "p")
    assert state.scene.id == "a"
    key(fig, "q")
    assert gui.closed == [True]


def test_view_save_writes_csv_and_demonstration(gui):
    fig, state = gui.fig, gui.session.state
    key(fig, "s")
    assert gui.session.saved == [] and "nothing to save" in state.message
    for _ in range(10):
        key(fig, "right")  # x = 3.0, in the opening
    key(fig, "enter")
    key(fig, "s")
    key(fig, "s")  # a second save never overwrites the first
    assert [p.name for p in gui.session.saved] == ["a.csv", "a-1.csv"]
    with gui.session.saved[0].open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["x", "y", "phi"] and len(rows) == 2
    assert np.allclose([float(v) for v in rows[1]], (3.0, 2.0, 0.0))
    records = [json.loads(line) for line in (gui.out / "demonstrations.jsonl").read_text().splitlines()]
    assert len(records) == 2 and records[0]["scene_id"] == "a" and records[0]["csv"] == "a.csv"
    assert records[0]["verdict"]["feasible"] is True and len(records[0]["states"]) > 2
    assert Scene.model_validate(records[0]["scene"]) == state.scene
    assert "saved" in state.message and "feasible" in state.message
    # The JSONL a save writes is a plans file: `narrowpass plot` draws it as it is.
    assert main(["plot", f"plans={gui.out / 'demonstrations.jsonl'}", f"out={gui.out / 'd.png'}"]) == 0


def test_save_without_densifier_still_saves(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "geomjax.densify", None)  # import now fails as if absent
    session = RecordSession([tiny_scene()], GUI_CFG, tmp_path)
    session.press("enter")
    assert session.press("v") == "verify" and "densifier" in session.state.message
    path = session.press("s") and session.saved[0]
    assert path.read_text().startswith("x,y,phi\n") and "not verified" in session.state.message
    record = json.loads((tmp_path / "demonstrations.jsonl").read_text())
    assert "verdict" not in record and record["waypoints"] == [[1.0, 2.0, 0.0]]


def test_view_verify_shows_trajectory_and_failure(gui):
    fig = gui.fig
    for _ in range(10):
        key(fig, "right")
    for _ in range(4):
        key(fig, "up")  # (3.0, 2.8): inside the upper wall
    key(fig, "enter")
    key(fig, "v")
    plan = gui.session.current_check
    assert plan is not None and not plan.verdict["feasible"]
    assert any(p.get_gid() == FAILURE_GID for p in gui.view.ax.patches)
    assert plan.verdict["violation"] in gui.view.status.get_text()
    key(fig, "backspace")  # the waypoints changed: the old verdict is gone from the view
    assert gui.session.current_check is None
    assert not any(p.get_gid() == FAILURE_GID for p in gui.view.ax.patches)


def test_record_config_matches_yaml():
    cfg = compose("record_cmd", [])
    rc = RecordConfig.from_cfg(cfg.record)
    assert rc.step_lin == pytest.approx(0.05) and rc.exact_count is True
    with pytest.raises(UsageError, match="record.bogus"):
        RecordConfig.from_cfg({**cfg.record, "bogus": 1})
    with pytest.raises(UsageError, match="step_lin"):
        RecordConfig(step_lin=0.0)


def test_cmd_record_needs_a_gui_backend(tmp_path, capsys):
    path = tmp_path / "s.jsonl"
    path.write_text(tiny_scene().to_json() + "\n")
    assert main(["record"]) == 2
    assert "scenes=" in capsys.readouterr().err
    assert main(["record", f"scenes={path}", "ids=[nope]"]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["record", f"scenes={path}", "backend=agg", f"out={tmp_path / 'o'}"]) == 2
    assert "cannot open a window" in capsys.readouterr().err


def test_real_densifier_verify(tmp_path):
    pytest.importorskip("geomjax.densify", reason="geomjax.densify (the densifier) is not built yet")
    session = RecordSession([tiny_scene()], CFG, tmp_path)
    session.state.waypoints = [(3.0, 2.0, 0.0)]
    plan = session.check()
    assert plan is not None and np.allclose(plan.states[-1], tiny_scene().goal)
    assert plan.verdict["feasible"], plan.verdict


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="no xvfb-run on this machine")
def test_opens_a_real_window_under_xvfb(tmp_path):
    pytest.importorskip("tkinter", reason="TkAgg needs tkinter")
    path = tmp_path / "s.jsonl"
    path.write_text(tiny_scene().to_json() + "\n")
    script = textwrap.dedent(f"""
        import matplotlib
        matplotlib.use("TkAgg")
        import matplotlib.pyplot as plt
        from narrowpass.gui.record import RecordSession, RecorderView
        from geomjax.scene import load_scenes
        session = RecordSession(load_scenes({str(path)!r}), out_dir={str(tmp_path)!r})
        view = RecorderView(session)
        view.fig.canvas.manager.window.after(1500, lambda: plt.close(view.fig))
        plt.show()
        print("window ok", plt.get_backend())
    """)
    done = subprocess.run(["xvfb-run", "-a", sys.executable, "-c", script], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "window ok tkagg" in done.stdout.lower()


def test_status_and_key_help_do_not_overlap(gui):
    gui.session.state.message = "a message on the third status line"
    gui.view.redraw()
    gui.fig.canvas.draw()
    renderer = gui.fig.canvas.get_renderer()
    status = gui.view.status.get_window_extent(renderer)
    keys = gui.view.help.get_window_extent(renderer)
    scene = gui.view.ax.get_window_extent(renderer)
    assert status.y0 > keys.y1 and scene.y0 > status.y1


def test_warm_up_compiles_in_the_background_before_the_first_verify(tmp_path):
    session = RecordSession([tiny_scene()], GUI_CFG, tmp_path, densifier_factory=StraightDensifier)
    thread = session.warm_up()
    thread.join(timeout=300)
    assert not thread.is_alive() and session.scorer().verifier.kernel_calls == 1
    session.press("enter")
    assert session.press("v") == "verify" and session.current_check is not None
    assert session.scorer().verifier.kernel_calls == 2  # the same scorer, warm
