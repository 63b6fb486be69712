"""`narrowpass densify input=cases.jsonl output=dense.jsonl`: waypoints to dense states.

Input lines: ``{"scene": {...}, "waypoints": [[x, y, phi], ...]}``. Output lines, in the
same order: ``{"id", "states", "segment", "fallback", "method", "feasible", "violation",
"first_fail_state", "first_fail_waypoint", "cost", "reward"}`` (the verdict fields as
``narrowpass verify`` writes them). The file is streamed line by line and every line is
flushed once written, so a bad line ends the run with a one-line error naming
file:line:field after everything before it is on disk.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from geomjax.scene import Scene, SceneError


def iter_waypoint_cases(path: str | Path) -> Iterator[tuple[int, Scene, list]]:
    """(line, scene, waypoints (n, 3)) per line; SceneError names file:line:field."""
    from geomjax.verifier import iter_scene_records, parse_waypoints

    for lineno, where, record, scene in iter_scene_records(path):
        if "waypoints" not in record:
            raise SceneError(f"{where}: missing field 'waypoints' (a list of [x, y, phi])")
        yield lineno, scene, parse_waypoints(record["waypoints"], where)


def densify_file(input_path: str | Path, output_path: str | Path, densifier,
                 kernel_cfg, dtype: str = "float32", progress: bool = False) -> int:
    """Densify and verify every line of ``input_path``; returns the number of lines written."""
    from tqdm import tqdm

    from geomjax.densify import verify_dense

    output_path = Path(output_path)
    output_path.parent.mkdir(parents=True, exist_ok=True)
    written = 0
    with output_path.open("w") as out, tqdm(desc="densify", unit="plan", disable=not progress) as bar:
        for _, scene, waypoints in iter_waypoint_cases(input_path):
            dense = densifier.densify(scene, waypoints)
            verdict = verify_dense(scene, [dense], kernel_cfg, dtype=dtype)[0]
            record = {
                "id": scene.id,
                "states": dense.states.tolist(),
                "segment": dense.segment.tolist(),
                "fallback": dense.fallback.tolist(),
                "method": list(dense.method),
                **verdict,
            }
            out.write(json.dumps(record) + "\n")
            out.flush()
            written += 1
            bar.update(1)
    return written


def cmd_densify(overrides: Sequence[str]) -> None:
    """Densify waypoints: input=cases.jsonl output=dense.jsonl [densify.*, verifier.*]."""
    from geomjax.compose import compose
    from geomjax.densify import Densifier, DensifyConfig
    from geomjax.errors import UsageError
    from geomjax.verifier import kernel_config

    cfg = compose("densify_cmd", overrides)
    try:
        kcfg = kernel_config(cfg.verifier, cfg.reward)
        dcfg = DensifyConfig.from_cfg({**cfg.densify, "dtype": str(cfg.verifier.dtype)})
    except ValueError as err:
        raise UsageError(str(err)) from None
    progress = sys.stderr.isatty() if str(cfg.progress) == "auto" else bool(cfg.progress)
    count = densify_file(cfg.input, cfg.output, Densifier(dcfg, kcfg), kcfg,
                         dtype=dcfg.dtype, progress=progress)
    print(f"wrote {count} dense trajectories to {cfg.output}")
