"""``narrowpass plot``: scene figures, plan figures and side-by-side plan comparisons.

Two inputs (see conf/plot_cmd.yaml):

- ``scenes=FILE.jsonl``: the scenes alone, in a grid.
- ``plans=FILE.jsonl`` (or ``plans=[a.jsonl,b.jsonl]``): one plan a line, the records
  ``narrowpass eval``, ``verify`` inputs and ``record`` write:
  ``{"scene_id"?, "scene", "waypoints"?, "states"?, "verdict"?, "label"?|"policy"?}``.
  Missing states are densified from the waypoints, missing verdicts verified. With
  ``compare`` (automatic for several files or repeated scene ids) plans of one scene
  stand side by side, one column per label: the paper's qualitative figure.

A bad record ends in one error line naming file:line and the field.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from geomjax.errors import UsageError
from geomjax.scene import Scene, SceneError, iter_jsonl, parse_scene
from geomjax.violations import VIOLATIONS
from narrowpass.compose import compose_command
from narrowpass.viz.plot import Plan

PLAN_KEYS = ("scene_id", "scene", "waypoints", "states", "verdict", "label", "policy")
VIOLATION_NAMES = VIOLATIONS  # None (feasible) and the verifier's names


def _poses(value: object, where: str, field: str, allow_empty: bool) -> np.ndarray:
    """(n, 3) finite floats from JSON, or SceneError naming the first bad row."""
    if not isinstance(value, list):
        raise SceneError(f"{where}: field '{field}' must be a list of [x, y, phi]")
    if not value and not allow_empty:
        raise SceneError(f"{where}: field '{field}' must not be empty")
    for k, row in enumerate(value):
        if (not isinstance(row, list) or len(row) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in row)
                or not all(math.isfinite(v) for v in row)):
            raise SceneError(f"{where}: field '{field}[{k}]' must be [x, y, phi] finite numbers, "
                             f"got {row!r}")
    return np.asarray(value, dtype=np.float64).reshape(-1, 3)


def _verdict(value: object, where: str, n_states: int | None, has_plan: bool = True) -> dict:
    """A verdict object, checked as far as a figure relies on it.

    With no plan to draw (a completion that failed to parse) the verdict is only shown,
    so its ``violation`` may be any string: evaluation may name parse failures there.
    """
    if not isinstance(value, dict):
        raise SceneError(f"{where}: field 'verdict' must be a JSON object")
    feasible = value.get("feasible")
    if feasible is not None and not isinstance(feasible, bool):
        raise SceneError(f"{where}: field 'verdict.feasible' must be true or false, got {feasible!r}")
    violation = value.get("violation")
    if violation not in VIOLATION_NAMES and (has_plan or not isinstance(violation, str)):
        names = ", ".join(str(v) for v in VIOLATION_NAMES[1:])
        raise SceneError(f"{where}: field 'verdict.violation' must be null or one of {names}, "
                         f"got {violation!r}")
    for field in ("first_fail_state", "first_fail_waypoint"):
        index = value.get(field)
        if index is not None and (not isinstance(index, int) or isinstance(index, bool) or index < 0):
            raise SceneError(f"{where}: field 'verdict.{field}' must be null or an integer >= 0, "
                             f"got {index!r}")
    first = value.get("first_fail_state")
    if first is not None and n_states is not None and first >= n_states:
        raise SceneError(f"{where}: field 'verdict.first_fail_state' is {first}, but 'states' "
                         f"holds only {n_states} states")
    for field in ("reward", "cost"):
        number = value.get(field)
        if number is not None and (not isinstance(number, (int, float)) or isinstance(number, bool)):
            raise SceneError(f"{where}: field 'verdict.{field}' must be a number, got {number!r}")
    return dict(value)


def _text(record: Mapping, field: str, where: str) -> str | None:
    value = record.get(field)
    if value is not None and not isinstance(value, str):
        raise SceneError(f"{where}: field '{field}' must be a string, got {value!r}")
    return value


def iter_plans(path: str | Path, scenes_by_id: Mapping[str, Scene] | None = None,
               label: str | None = None) -> Iterator[Plan]:
    """Stream the plans of a JSONL file; errors name file:line and the field.

    A record may omit ``scene`` when ``scenes_by_id`` (from ``scenes=``) holds its
    ``scene_id``. ``label`` is the panel label for records that carry neither ``label``
    nor ``policy``. Keys beyond :data:`PLAN_KEYS` are ignored: evaluation records carry
    more (the raw completion, timings) than a figure needs.
    """
    for lineno, record in iter_jsonl(path):
        where = f"{path}:{lineno}"
        if not isinstance(record, dict):
            raise SceneError(f"{where}: each line must be a JSON object")
        scene_id = _text(record, "scene_id", where)
        if record.get("scene") is not None:
            scene = parse_scene(record["scene"], where, prefix="scene.")
        elif scenes_by_id is not None and scene_id in scenes_by_id:
            scene = scenes_by_id[scene_id]
        elif scene_id is not None and scenes_by_id is not None:
            raise SceneError(f"{where}: field 'scene_id': {scene_id!r} is in neither the record "
                             "nor the scenes= file")
        else:
            raise SceneError(f"{where}: missing field 'scene'")
        waypoints = states = None
        if record.get("waypoints") is not None:
            waypoints = _poses(record["waypoints"], where, "waypoints", allow_empty=True)
        if record.get("states") is not None:
            states = _poses(record["states"], where, "states", allow_empty=False)
        verdict = None
        if record.get("verdict") is not None:
            verdict = _verdict(record["verdict"], where, None if states is None else len(states),
                               has_plan=waypoints is not None or states is not None)
        if waypoints is None and states is None and verdict is None and record.get("parse_reason"):
            # An evaluation record whose answer did not parse: a panel that says so.
            verdict = {"feasible": False, "violation": f"unparsed: {record['parse_reason']}",
                       "reward": 0.0}
        if waypoints is None and states is None and verdict is None:
            raise SceneError(f"{where}: field 'waypoints': give 'waypoints' or 'states' "
                             "(or a 'verdict' for a plan that failed to parse)")
        name = _text(record, "label", where) or _text(record, "policy", where) or label
        yield Plan(scene=scene, waypoints=waypoints, states=states, verdict=verdict, label=name,
                   scene_id=scene_id, where=where)


def _as_list(value) -> list[str]:
    """A path setting given as one string or a list (``plans=[a.jsonl,b.jsonl]``)."""
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    return [str(v) for v in value]


def _select(plans: list[Plan], ids: list[str], n: int, compare: bool) -> list[Plan]:
    """Keep plans of the wanted scene ids (in that order), then the first ``n`` panels/rows."""
    if ids:
        known = {p.key for p in plans}
        unknown = [i for i in ids if i not in known]
        if unknown:
            raise UsageError(f"ids=: no plan for scene id(s) {', '.join(unknown)}")
        order = {sid: k for k, sid in enumerate(ids)}
        plans = sorted((p for p in plans if p.key in order), key=lambda p: order[p.key])
    if not compare:
        return plans[:n]
    keep: list[str] = []
    for p in plans:
        if p.key not in keep and len(keep) < n:
            keep.append(p.key)
    return [p for p in plans if p.key in keep]


def _compare_mode(setting, plans: list[Plan], n_files: int) -> bool:
    """``compare``: true/false, or auto = several files or a scene id seen twice."""
    if isinstance(setting, bool):
        return setting
    if str(setting).lower() != "auto":
        raise UsageError(f"compare={setting}: use true, false or auto")
    keys = [p.key for p in plans]
    return n_files > 1 or len(set(keys)) < len(keys)


def cmd_plot(overrides: Sequence[str]) -> None:
    """Draw scenes (scenes=FILE.jsonl) or plans (plans=FILE.jsonl, compare=auto) to out=."""
    from narrowpass.viz.plot import check_figure_path

    cfg = compose_command("plot_cmd", overrides)
    out = check_figure_path(cfg.out)
    n = int(cfg.n)
    if n < 1:
        raise UsageError(f"n={n}: must be >= 1")
    columns, every, dpi = int(cfg.columns), int(cfg.every), int(cfg.dpi)
    if columns < 1 or every < 1 or dpi < 1:
        raise UsageError("columns=, every= and dpi= must be >= 1")
    plan_files = _as_list(cfg.plans)
    if plan_files:
        path = _plot_plans(cfg, plan_files, out, n, columns, every, dpi)
    elif cfg.scenes is not None:
        path = _plot_scenes(cfg, out, n, columns, every, dpi)
    else:
        raise UsageError("give scenes=FILE.jsonl (scenes only) or plans=FILE.jsonl (plans)")
    print(f"wrote {path}")


def _plot_scenes(cfg, out: Path, n: int, columns: int, every: int, dpi: int) -> Path:
    from geomjax.scene import iter_scenes
    from narrowpass.viz.plot import save_scene_grid

    ids = _as_list(cfg.ids)
    scenes = []
    for scene in iter_scenes(cfg.scenes):
        if len(scenes) >= n:
            break
        if not ids or scene.id in ids:
            scenes.append(scene)
    if not scenes:
        raise UsageError(f"scenes={cfg.scenes}: the file holds no scenes"
                         + (" with the given ids" if ids else ""))
    if bool(cfg.difficulty):
        from narrowpass.viz.difficulty_plot import save_difficulty_figure

        return save_difficulty_figure(scenes, [], out, dpi=dpi, every=every)
    return save_scene_grid(scenes, out, columns=columns, dpi=dpi, every=every)


def _plot_plans(cfg, files: list[str], out: Path, n: int, columns: int, every: int,
                dpi: int) -> Path:
    from geomjax.scoring import PlanScorer, ScoringConfig
    from narrowpass.viz.plot import PlotError, complete_plans, save_comparison, save_plan_grid

    labels = _as_list(cfg.labels)
    if labels and len(labels) != len(files):
        raise UsageError(f"labels= has {len(labels)} names for {len(files)} plans= files")
    scenes_by_id = None
    if cfg.scenes is not None:
        from geomjax.scene import iter_scenes

        scenes_by_id = {s.id: s for s in iter_scenes(cfg.scenes)}
    plans: list[Plan] = []
    for k, path in enumerate(files):
        default = labels[k] if labels else (Path(path).stem if len(files) > 1 else None)
        plans.extend(iter_plans(path, scenes_by_id, label=default))
    if not plans:
        raise UsageError(f"plans={','.join(files)}: no plans in the file(s)")
    compare = _compare_mode(cfg.compare, plans, len(files))
    plans = _select(plans, _as_list(cfg.ids), n, compare)
    try:
        scorer = PlanScorer(ScoringConfig.from_cfg(cfg))
    except ValueError as err:
        raise UsageError(str(err)) from None
    try:
        plans = complete_plans(plans, scorer)
    except PlotError as err:
        first = next(p for p in plans if p.states is None and p.waypoints is not None)
        raise PlotError(f"{first.where}: {err}") from None
    if bool(cfg.difficulty):
        from narrowpass.viz.difficulty_plot import save_difficulty_figure

        scenes = list({p.key: p.scene for p in plans}.values())
        return save_difficulty_figure(scenes, plans, out, dpi=dpi, every=every)
    if compare:
        return save_comparison(plans, out, dpi=dpi, every=every)
    return save_plan_grid(plans, out, columns=columns, dpi=dpi, every=every)
