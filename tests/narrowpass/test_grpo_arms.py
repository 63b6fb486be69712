"""bench/grpo_arms.py: the arms' training signal beside their plain-decoding validation rows."""

from __future__ import annotations

import csv
import json

import pytest

from geomjax.errors import UsageError
from narrowpass.eval import grpo_arms


def _log(folder, rows):
    folder.mkdir(parents=True)
    with (folder / "log.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, sorted({k for r in rows for k in r}))
        writer.writeheader()
        writer.writerows(rows)


def test_arm_means_by_hand_and_the_table(tmp_path):
    steps = [{"step": i + 1, "reward": r, "reward_std": 0.1, "success_rate": s, "success_rate/sampled": s2,
              "guided/found": g, "time/step": 100.0 + i, "parse_rate": 1.0, "kl": 0.01 * i}
             for i, (r, s, s2, g) in enumerate([(0.1, 0.25, 0.0, 0.5), (0.2, 0.25, 0.0, 0.5),
                                                (0.3, 0.5, 0.25, 1.0), (0.5, 0.5, 0.25, 1.0)])]
    _log(tmp_path / "guided", steps)
    (tmp_path / "eval" / "guided").mkdir(parents=True)
    (tmp_path / "eval" / "guided" / "metrics.json").write_text(json.dumps({"by_split": {"all": {
        "n": 40, "success_pct": 5.0, "success_ci95": [1.4, 16.5], "opening_pass_pct": 10.9, "reward_mean": 0.27}}}))
    a = grpo_arms.arm_summary(tmp_path / "guided", tmp_path / "eval" / "guided")
    assert a["steps"] == 4 and a["reward_first"] == 0.1 and a["reward_last_quarter"] == 0.5
    assert a["reward_mean"] == pytest.approx(0.275) and a["success_rate_sampled"] == pytest.approx(0.125)
    assert a["guided_found"] == pytest.approx(0.75) and a["seconds_per_step"] == pytest.approx(101.5)
    assert a["val"]["success_pct"] == 5.0
    _log(tmp_path / "scalar", [{"step": 1, "reward": 0.2, "success_rate": 0.25, "time/step": 40.0,
                                "guided/found": 0.0}])  # guided rollouts off: the 0 is no measurement
    (tmp_path / "scalar" / "config.json").write_text(json.dumps({"rollout": {"guided_budget": 0}}))
    b = grpo_arms.arm_summary(tmp_path / "scalar")  # an old log: no sampled-success column
    assert b["success_rate_sampled"] == 0.25 and b["guided_found"] is None and "val" not in b
    md = grpo_arms.table({"guided": a, "scalar": b})
    assert "| guided | 4 | 0.100 → 0.500 | 0.125 | 0.75 | 102 | 5.0 [1.4, 16.5] | 10.9 | 0.270 |" in md
    assert "| scalar | 1 | 0.200 → 0.200 | 0.250 | — | 40 | — | — | — |" in md
    out = tmp_path / "arms.json"
    assert grpo_arms.main(["--arm", f"guided={tmp_path / 'guided'}:{tmp_path / 'eval' / 'guided'}",
                           "--arm", f"scalar={tmp_path / 'scalar'}", "--out", str(out)]) == 0
    assert set(json.loads(out.read_text())["arms"]) == {"guided", "scalar"} and out.with_suffix(".md").is_file()


def test_bad_arms_are_named(tmp_path, capsys):
    with pytest.raises(UsageError, match="NAME=RUN_DIR"):
        grpo_arms.parse_arm("nothing")
    with pytest.raises(UsageError, match="no log.csv"):
        grpo_arms.arm_summary(tmp_path)
    assert grpo_arms.main(["--arm", f"x={tmp_path}", "--out", str(tmp_path / "o.json")]) == 2
    assert "no log.csv" in capsys.readouterr().err and not (tmp_path / "o.json").exists()
