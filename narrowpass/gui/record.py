"""``narrowpass record``: the keyboard GUI that records human waypoint demonstrations.

Three layers, so that everything but the window is testable without a display:

- :class:`RecorderState` — a pure state machine: ``handle_key(key)`` moves the pose,
  records / clears waypoints, switches scenes. No matplotlib, no files, no JAX.
- :class:`RecordSession` — the controller: live C1/C2 status of the pose (the verifier's
  own ``state_checks``), densify + verify on request, and saving (CSV with header
  ``x,y,phi`` plus one demonstration record appended to a JSONL file). Saving never
  overwrites: a taken name gets ``-1``, ``-2``, ...; files appear atomically.
- :class:`RecorderView` — a thin matplotlib view: draws the state and forwards
  ``key_press_event`` to the session.

Keys (the paper's GUI, plus undo/verify/navigation):

=================  ==========================================================
arrows             translate by ``record.step_lin`` (shift: times ``record.fine``)
A / D              rotate +/- ``record.step_ang`` (shift: times ``record.fine``)
ENTER              record the current pose as the next waypoint
BACKSPACE / U      drop the last waypoint
C                  clear all waypoints of this scene
R                  reset the pose to the start pose
S                  save the waypoints (CSV) and append a demonstration record
V                  densify + verify the waypoints; show the trajectory and verdict
N / P              next / previous scene (each scene keeps its own pose and waypoints)
Q / ESC            close the window
=================  ==========================================================
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from geomjax.errors import UsageError, UserError
from geomjax.scene import Scene, SceneError
from geomjax.se2 import wrap
from narrowpass.settings import RecordConfig  # noqa: F401 - re-exported

# Translation and rotation directions of the motion keys: (dx, dy, dphi) in steps.
MOTION_KEYS: dict[str, tuple[int, int, int]] = {
    "left": (-1, 0, 0), "right": (1, 0, 0), "up": (0, 1, 0), "down": (0, -1, 0),
    "a": (0, 0, 1), "d": (0, 0, -1),
}
# Command keys -> action names (returned by RecorderState.handle_key).
COMMAND_KEYS: dict[str, str] = {
    "enter": "record", "return": "record", "backspace": "undo", "u": "undo",
    "c": "clear", "r": "reset", "s": "save", "v": "verify", "n": "next", "p": "prev",
    "q": "quit", "escape": "quit",
}
HELP = ("arrows: move   A/D: rotate   shift: fine   ENTER: record   BACKSPACE/U: undo   "
        "C: clear   R: reset\nS: save   V: densify+verify   N/P: next/prev scene   Q/ESC: quit")


Pose = tuple[float, float, float]


class RecorderState:
    """Pose, recorded waypoints and scene index; changed only by :meth:`handle_key`.

    Each scene keeps its own pose and waypoints while the user pages with N/P, so
    looking at a neighbouring scene never loses work. ``revision`` grows whenever the
    waypoints or the scene change: a controller compares it to know when a verification
    it holds has gone stale. ``message`` says what the last key did, for the view.
    """

    def __init__(self, scenes: Sequence[Scene], cfg: RecordConfig | None = None, index: int = 0):
        if not scenes:
            raise UsageError("no scenes to record")
        if not 0 <= index < len(scenes):
            raise UsageError(f"start={index}: must be in 0..{len(scenes) - 1}")
        self.scenes = list(scenes)
        self.cfg = cfg or RecordConfig()
        self.index = index
        self.pose: Pose = tuple(float(v) for v in self.scene.start)
        self.waypoints: list[Pose] = []
        self.revision = 0
        self.message = f"scene {index + 1}/{len(scenes)}: {self.scene.id}"
        self._memory: dict[int, tuple[Pose, list[Pose]]] = {}

    @property
    def scene(self) -> Scene:
        return self.scenes[self.index]

    @property
    def expected(self) -> int:
        """Waypoints a demonstration of this scene must have: K per opening."""
        return self.scene.n_waypoints

    def save_problem(self) -> str | None:
        """Why the waypoints cannot be saved now, or None."""
        if not self.waypoints:
            return "nothing to save: record waypoints with ENTER first"
        if self.cfg.exact_count and len(self.waypoints) != self.expected:
            return (f"not saved: {len(self.waypoints)} waypoints recorded, this scene needs "
                    f"{self.expected} ({self.scene.waypoints_per_opening} per opening)")
        return None

    def handle_key(self, key: str | None) -> str | None:
        """Apply one matplotlib key name; returns the action taken, None for other keys."""
        if not key:
            return None
        fine = key.startswith("shift+") or (len(key) == 1 and key.isupper())
        base = key.removeprefix("shift+").lower() if fine else key
        if base in MOTION_KEYS:
            return self._move(MOTION_KEYS[base], self.cfg.fine if fine else 1.0)
        action = COMMAND_KEYS.get(key)
        if action is None:
            return None
        getattr(self, f"_{action}")()
        return action

    # -- actions ---------------------------------------------------------------------

    def _move(self, direction: tuple[int, int, int], scale: float) -> str:
        dx, dy, dphi = direction
        x, y, phi = self.pose
        ws = self.scene.workspace
        # The reference point stays in the workspace (the object may stick out: C1 shows
        # it); without a bound a held key would carry the object out of sight.
        x = min(max(x + dx * scale * self.cfg.step_lin, ws.x[0]), ws.x[1])
        y = min(max(y + dy * scale * self.cfg.step_lin, ws.y[0]), ws.y[1])
        phi = wrap(phi + dphi * scale * self.cfg.step_ang)
        self.pose = (x, y, phi)
        self.message = ""
        return "rotate" if dphi else "move"

    def _record(self) -> None:
        self.waypoints.append(self.pose)
        self.revision += 1
        self.message = f"recorded w{len(self.waypoints)} of {self.expected}"

    def _undo(self) -> None:
        if self.waypoints:
            self.waypoints.pop()
            self.revision += 1
            self.message = f"dropped the last waypoint ({len(self.waypoints)} left)"
        else:
            self.message = "no waypoint to drop"

    def _clear(self) -> None:
        self.waypoints = []
        self.revision += 1
        self.message = "cleared all waypoints"

    def _reset(self) -> None:
        self.pose = tuple(float(v) for v in self.scene.start)
        self.message = "pose reset to the start"

    def _save(self) -> None:
        self.message = self.save_problem() or "saving"

    def _verify(self) -> None:
        self.message = "densify + verify"

    def _quit(self) -> None:
        self.message = "bye"

    def _next(self) -> None:
        self._go(self.index + 1)

    def _prev(self) -> None:
        self._go(self.index - 1)

    def _go(self, index: int) -> None:
        if not 0 <= index < len(self.scenes):
            self.message = "no next scene" if index >= len(self.scenes) else "no previous scene"
            return
        self._memory[self.index] = (self.pose, list(self.waypoints))
        self.index = index
        start = tuple(float(v) for v in self.scene.start)
        pose, waypoints = self._memory.get(index, (start, []))
        self.pose, self.waypoints = pose, list(waypoints)
        self.revision += 1
        self.message = f"scene {index + 1}/{len(self.scenes)}: {self.scene.id}"


# ----------------------------------------------------------------------------------------
# Controller: checks and files


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", text) or "scene"


def _round(poses, decimals: int) -> list[list[float]]:
    """Rows rounded for files; -0.0 becomes 0.0 so equal poses give equal bytes."""
    return [[round(float(v), decimals) + 0.0 for v in row] for row in np.asarray(poses).reshape(-1, 3)]


def waypoints_csv(waypoints, decimals: int = 6) -> str:
    """The CSV contract: header ``x,y,phi``, one pose a row."""
    rows = ["x,y,phi"] + [",".join(f"{v:.{decimals}f}" for v in row)
                          for row in _round(waypoints, decimals)]
    return "\n".join(rows) + "\n"


def write_new_file(directory: Path, stem: str, suffix: str, text: str) -> Path:
    """Write ``text`` to ``stem+suffix`` in ``directory``, or ``stem-1``, ``stem-2``, ...

    Never overwrites and never shows a half-written file: the text goes to a temp file
    first, which is then hard-linked to the first free name (link fails if the name is
    taken, so two recorders cannot race onto one file).
    """
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=suffix)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        for k in range(100_000):
            path = directory / (f"{stem}{suffix}" if k == 0 else f"{stem}-{k}{suffix}")
            try:
                os.link(tmp, path)
                return path
            except FileExistsError:
                continue
            except OSError:  # a file system without hard links: check, then rename
                if path.exists():
                    continue
                os.replace(tmp, path)
                return path
        raise UserError(f"{directory}: no free file name for {stem}{suffix}")
    finally:
        tmp.unlink(missing_ok=True)


def append_line(path: Path, record: dict) -> None:
    """Append one JSON line in a single write (O_APPEND keeps concurrent lines whole)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as handle:
        handle.write(json.dumps(record, separators=(",", ":")) + "\n")
        handle.flush()
        os.fsync(handle.fileno())


class RecordSession:
    """The recorder minus the window: state, live checks, verification and saving.

    ``densifier_factory`` makes the densifier on first use (V, or S with
    ``verify_on_save``); the default is the project densifier, and its absence is a
    message in the window, not a crash.
    """

    def __init__(self, scenes: Sequence[Scene], cfg: RecordConfig | None = None,
                 out_dir: str | Path = "recordings", scoring=None,
                 densifier_factory: Callable[[], object] | None = None, index: int = 0):
        from geomjax.scoring import ScoringConfig

        self.state = RecorderState(scenes, cfg, index)
        self.cfg = self.state.cfg
        self.out_dir = Path(out_dir)
        self.scoring = scoring or ScoringConfig()
        self.kernel_cfg = self.scoring.kernel_config()
        self._densifier_factory = densifier_factory
        self._scorer = None
        # Held while densifying/verifying: a V pressed during the background warm-up
        # waits for it instead of racing it on the densifier's caches.
        self._lock = threading.Lock()
        self._warm_thread: threading.Thread | None = None
        self._arrays: dict[int, object] = {}
        # One padded shape for every scene of the session: the live check compiles once,
        # not again (seconds) whenever N/P reaches a scene with more vertices or walls.
        self._pads = {"pad_verts": max(len(s.object.vertices) for s in self.state.scenes),
                      "pad_obstacles": max(1, max(len(s.obstacles) for s in self.state.scenes))}
        self.checked = None  # narrowpass.viz.plot.Plan of the last V, while its revision holds
        self._checked_revision = -1
        self.saved: list[Path] = []
        self.live = self.pose_status()

    # -- checks ----------------------------------------------------------------------

    def pose_status(self) -> dict[str, bool]:
        """C1/C2 of the current pose: {"c1": violated?, "c2": violated?}."""
        from geomjax.batch import SceneArrays, pack_batch
        from geomjax.kernels import state_checks

        index = self.state.index
        if index not in self._arrays:
            self._arrays[index] = SceneArrays.from_scene(self.state.scene)
        batch = pack_batch([self._arrays[index]], [np.asarray([self.state.pose])], **self._pads)
        flags = state_checks(batch, self.kernel_cfg)
        return {name: bool(np.asarray(flags[name])[0, 0]) for name in ("c1", "c2")}

    @property
    def current_check(self):
        """The last verification if the waypoints have not changed since, else None."""
        return self.checked if self._checked_revision == self.state.revision else None

    def check(self):
        """Densify + verify the recorded waypoints; the Plan, or None with a message."""
        from narrowpass.viz.plot import Plan, PlotError, complete_plans, verdict_text

        state = self.state
        if not state.waypoints:
            state.message = "no waypoints to verify"
            return None
        plan = Plan(scene=state.scene, waypoints=np.asarray(state.waypoints), label="human")
        try:
            with self._lock:
                plan = complete_plans([plan], self.scorer())[0]
        except (PlotError, ValueError) as err:
            state.message = f"cannot verify: {err}"
            return None
        except ImportError as err:  # a trimmed build without the densifier
            state.message = f"cannot verify: the densifier is not available ({err})"
            return None
        self.checked, self._checked_revision = plan, state.revision
        state.message = f"verdict: {verdict_text(plan.verdict)}"
        return plan

    def scorer(self):
        """The shared PlanScorer (geomjax.scoring), made on first use."""
        if self._scorer is None:
            from geomjax.scoring import PlanScorer

            densifier = self._densifier_factory() if self._densifier_factory else None
            self._scorer = PlanScorer(self.scoring, densifier=densifier)
        return self._scorer

    def warm_up(self, background: bool = True) -> threading.Thread | None:
        """Compile the densify + verify programs (and build this scene's lattice) before
        the first V: a cold first verdict took about 45 s. In a daemon thread by default."""

        def work() -> None:
            scene = self.state.scene
            mid = (np.asarray(scene.start) + np.asarray(scene.goal)) / 2
            try:
                with self._lock:
                    self.scorer().score_plans(scene, [mid[None, :]])
            except Exception:  # noqa: BLE001 - warming is best effort; V reports real errors
                pass

        if not background:
            work()
            return None
        self._warm_thread = threading.Thread(target=work, name="narrowpass-warm-up", daemon=True)
        self._warm_thread.start()
        return self._warm_thread

    # -- saving ----------------------------------------------------------------------

    def save(self) -> Path | None:
        """Write ``<scene id>.csv`` (never over an old one) and append a JSONL record."""
        state = self.state
        problem = state.save_problem()
        if problem:
            state.message = problem
            return None
        plan = self.current_check
        if plan is None and self.cfg.verify_on_save:
            plan = self.check()
        scene, decimals = state.scene, self.cfg.decimals
        csv_path = write_new_file(self.out_dir, _safe_name(scene.id), ".csv",
                                  waypoints_csv(state.waypoints, decimals))
        record = {"scene_id": scene.id, "scene": scene.model_dump(mode="json"),
                  "waypoints": _round(state.waypoints, decimals), "label": "human",
                  "csv": csv_path.name}
        if plan is not None:
            record["states"] = _round(plan.states, decimals)
            record["verdict"] = plan.verdict
        append_line(self.out_dir / self.cfg.demos_file, record)
        self.saved.append(csv_path)
        if plan is None:
            note = " (not verified)" if self.cfg.verify_on_save else ""
        else:
            note = f" ({'feasible' if plan.verdict.get('feasible') else 'INFEASIBLE'})"
        state.message = f"saved {csv_path}{note}"
        return csv_path

    # -- keys ------------------------------------------------------------------------

    def press(self, key: str | None) -> str | None:
        """One key: update the state, then run the checks or I/O the action asks for."""
        action = self.state.handle_key(key)
        if action in ("move", "rotate", "reset", "next", "prev"):
            self.live = self.pose_status()
        if action == "save":
            self.save()
        elif action == "verify":
            self.check()
        return action


# ----------------------------------------------------------------------------------------
# View


class RecorderView:
    """The matplotlib window: scene, pose, waypoints, status; keys go to the session.

    Pass ``fig`` to draw into an existing figure (tests use an Agg figure); otherwise a
    pyplot figure is opened. matplotlib's own key bindings (S saves the figure, C goes
    back, Q quits ...) are disconnected so that every key means what the help line says.
    """

    def __init__(self, session: RecordSession, fig=None, on_quit: Callable[[], None] | None = None):
        if fig is None:
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=(11, 7))
            on_quit = on_quit or (lambda: plt.close(fig))
        self.session, self.fig, self.on_quit = session, fig, on_quit
        manager = getattr(fig.canvas, "manager", None)
        handler = getattr(manager, "key_press_handler_id", None)
        if handler is not None:
            fig.canvas.mpl_disconnect(handler)
        # Three bands, top to bottom: the scene, the 3-line status, the 2-line key help.
        # Both texts stand on their bottom edge; the status sits a fixed number of points
        # above the help (its two lines at 7.5 pt), so they never overlap whatever the
        # window size (they did with figure-fraction positions).
        from matplotlib.transforms import offset_copy

        self.ax = fig.add_axes((0.05, 0.27, 0.9, 0.68))
        self.help = fig.text(0.05, 0.015, HELP, fontsize=7.5, color="0.35", va="bottom",
                             gid="help")
        above_help = offset_copy(fig.transFigure, fig=fig, y=2 * 7.5 * 1.4 + 4, units="points")
        self.status = fig.text(0.05, 0.015, "", fontsize=9, family="monospace", va="bottom",
                               gid="status", transform=above_help)
        self.cid = fig.canvas.mpl_connect("key_press_event", self.on_key)
        self.redraw()

    def on_key(self, event) -> None:
        if COMMAND_KEYS.get(event.key) in ("verify", "save") and self.session.state.waypoints:
            # Densifying can take a while (the first time, JAX compiles): say so first.
            self.status.set_text(self.status.get_text().rsplit("\n", 1)[0] + "\ndensify + verify ...")
            self.fig.canvas.draw()
            self.fig.canvas.flush_events()
        try:
            action = self.session.press(event.key)
        except (UserError, SceneError, OSError) as err:  # a message, not a dead window
            self.session.state.message = f"error: {err}"
            action = "error"
        if action == "quit" and self.on_quit is not None:
            self.on_quit()
            return
        if action is not None:
            self.redraw()

    def redraw(self) -> None:
        from matplotlib.patches import Polygon as PolygonPatch

        from geomjax.scene import footprint
        from narrowpass.viz.plot import draw_plan, draw_scene, draw_waypoints, verdict_text

        session, state, ax = self.session, self.session.state, self.ax
        ax.clear()
        plan = session.current_check
        if plan is not None:
            draw_plan(ax, plan, every=session.cfg.every, title="human")
        else:
            draw_scene(ax, state.scene)
            draw_waypoints(ax, state.scene, np.asarray(state.waypoints).reshape(-1, 3), outline=True)
        bad = session.live["c1"] or session.live["c2"]
        verts = np.asarray(state.scene.object.vertices)
        ax.add_patch(PolygonPatch(footprint(state.pose, verts), closed=True, gid="current_pose",
                                  facecolor="tab:red" if bad else "tab:green", alpha=0.6,
                                  hatch="xx" if bad else None, edgecolor="black",
                                  linewidth=1.8, zorder=7))
        x, y, phi = state.pose
        size = 0.3 * float(np.max(np.linalg.norm(verts, axis=1)))
        ax.plot([x, x + size * math.cos(phi)], [y, y + size * math.sin(phi)], color="black",
                linewidth=1.2, zorder=8)
        c1 = "C1 out_of_workspace" if session.live["c1"] else "C1 ok"
        c2 = "C2 collision" if session.live["c2"] else "C2 ok"
        lines = [
            f"scene {state.index + 1}/{len(state.scenes)} {state.scene.id}   "
            f"pose x={x:.3f} y={y:.3f} phi={phi:.3f} ({math.degrees(phi):.1f} deg)   {c1}   {c2}",
            f"waypoints {len(state.waypoints)}/{state.expected}   "
            f"verdict: {verdict_text(plan.verdict) if plan is not None else '- (V to verify)'}",
            state.message,
        ]
        self.status.set_text("\n".join(lines))
        self.status.set_color("darkred" if bad else "black")
        self.fig.canvas.draw_idle()


# ----------------------------------------------------------------------------------------
# Command


def pick_gui_backend(name: str | None) -> None:
    """Select ``name`` (or matplotlib's default) and insist that it opens windows."""
    import matplotlib

    try:
        if name:
            matplotlib.use(name, force=True)  # validates the name; loading is deferred
        import matplotlib.pyplot as plt

        if name:
            plt.switch_backend(name)  # loads it now: a headless machine fails here
        backend = plt.get_backend()
    except (ValueError, ImportError, RuntimeError) as err:
        raise UsageError(f"backend={name}: cannot use this matplotlib backend: {err}") from None
    from matplotlib.backends import BackendFilter, backend_registry

    if backend.lower() in backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE):
        raise UsageError(f"matplotlib backend {backend!r} cannot open a window: record needs a "
                         "display (DISPLAY) and a GUI backend, e.g. backend=TkAgg")
