"""Table-1 arithmetic on hand-made records (narrowpass/eval/metrics.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from narrowpass.eval.metrics import (
    compute_metrics,
    group_metrics,
    markdown_table,
    openings_passed,
    pass_at_k,
    wilson_interval,
)


def verdict(violation=None, reward=None):
    feasible = violation is None
    return {"feasible": feasible, "violation": violation,
            "reward": 1.0 if feasible else (0.5 if reward is None else reward)}


def rec(split, verdict_=None, parse_ok=True, seconds=1.0, attempts=None):
    first = {"parse_ok": parse_ok, "verdict": verdict_}
    return {"scene_id": f"{split}-{id(first)}", "split": split, "verdict": verdict_,
            "seconds": seconds, "attempts": attempts or [first]}


def test_group_metrics_hand_counted():
    records = [
        rec("id", verdict()),                          # success, reward 1
        rec("id", verdict("collision", 0.25)),         # C2
        rec("id", verdict("swept_collision", 0.5)),    # C3
        rec("id", None, parse_ok=False),               # unparsed: reward 0
        rec("id", verdict("step_size", 0.25)),         # C4
    ]
    m = group_metrics(records)
    assert m["n"] == 5
    assert m["parse_pct"] == pytest.approx(80.0)
    assert m["success_pct"] == pytest.approx(20.0)
    assert (m["c1_pct"], m["c2_pct"], m["c3_pct"], m["c4_pct"]) == (0.0, 20.0, 20.0, 20.0)
    rewards = [1.0, 0.25, 0.5, 0.0, 0.25]
    mean = sum(rewards) / 5
    assert m["reward_mean"] == pytest.approx(mean)
    assert m["reward_std"] == pytest.approx(math.sqrt(sum((r - mean) ** 2 for r in rewards) / 5))
    # Success + C1..C4 + unparsed covers every scene exactly once.
    assert m["success_pct"] + m["c1_pct"] + m["c2_pct"] + m["c3_pct"] + m["c4_pct"] + (
        100 - m["parse_pct"]) == pytest.approx(100.0)


def test_metrics_grouped_by_split_and_ood_column():
    records = [rec("id", verdict()), rec("id", verdict("collision")),
               rec("ood", verdict("out_of_workspace")), rec("ood", verdict()), rec("ood", verdict())]
    m = compute_metrics(records)
    assert m["by_split"]["id"]["success_pct"] == pytest.approx(50.0)
    assert m["ood_success_pct"] == pytest.approx(200 / 3)
    assert m["by_split"]["ood"]["c1_pct"] == pytest.approx(100 / 3)
    assert m["by_split"]["all"]["n"] == 5
    assert not m["retries_used"]
    table = markdown_table({"p": m})
    row = next(line for line in table.splitlines() if line.startswith("| p "))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "2/3"  # scenes per split
    # ID success and OOD success, each with its Wilson 95% interval (2 and 3 scenes: wide)
    assert cells[3] == "50.0 [9.5, 90.5]" and cells[8] == "66.7 [20.8, 93.9]"


def test_retries_reported_apart_from_single_shot():
    fail, ok = verdict("collision"), verdict()
    retried = rec("id", fail, attempts=[{"parse_ok": True, "verdict": fail},
                                        {"parse_ok": True, "verdict": ok}])
    m = compute_metrics([retried, rec("id", fail)])
    entry = m["by_split"]["id"]
    assert m["retries_used"]
    assert entry["success_pct"] == 0.0
    assert entry["success_pct_retries"] == pytest.approx(50.0)
    assert entry["attempts_mean"] == pytest.approx(1.5)
    assert "p + retries" in markdown_table({"p": m})


def test_empty_group_is_none_not_an_error():
    m = group_metrics([])
    assert m["n"] == 0 and m["success_pct"] is None and m["reward_mean"] is None


def test_ood_only_file_counts_zero_id_and_marks_fallback_cells():
    """20 OOD scenes and no ID scene: Scenes reads 0/20, Parse..C4 say they cover all 20."""
    records = [rec("ood", verdict("collision" if i % 4 else None)) for i in range(20)]
    m = compute_metrics(records)
    assert m["by_split"]["all"]["n"] == 20 and m["by_split"]["ood"]["n"] == 20
    row = next(line for line in markdown_table({"p": m}).splitlines() if line.startswith("| p "))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "0/20"
    assert cells[2] == "100.0 (all 20)" and cells[3] == "25.0 [11.2, 46.9] (all 20)"
    assert cells[5] == "75.0 (all 20)"  # C2 over all scenes
    assert cells[8] == "25.0 [11.2, 46.9]"  # the OOD column is over the OOD scenes: no mark


def test_id_cells_carry_no_fallback_mark():
    m = compute_metrics([rec("id", verdict()), rec("ood", verdict())])
    row = next(line for line in markdown_table({"p": m}).splitlines() if line.startswith("| p "))
    assert "(all" not in row


@given(n=st.integers(1, 500), data=st.data())
@settings(max_examples=200, deadline=None)
def test_wilson_interval_matches_scipy(n, data):
    """The interval against scipy's Wilson interval; it always holds the observed rate."""
    from scipy.stats import binomtest

    k = data.draw(st.integers(0, n))
    lo, hi = wilson_interval(k, n)
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert lo == pytest.approx(100 * ref.low, abs=1e-9) and hi == pytest.approx(100 * ref.high, abs=1e-9)
    assert lo <= 100 * k / n <= hi and 0 <= lo and hi <= 100


def test_wilson_interval_in_the_metrics():
    m = group_metrics([rec("id", verdict()) for _ in range(3)] + [rec("id", verdict("collision"))])
    assert m["success_ci95"] == pytest.approx(list(wilson_interval(3, 4)))
    assert wilson_interval(0, 0) is None and group_metrics([])["success_ci95"] is None
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 100.0


@given(n=st.integers(1, 12), data=st.data())
@settings(max_examples=200, deadline=None)
def test_pass_at_k_is_the_share_of_k_subsets_with_a_success(n, data):
    """Against its definition: every k-subset of the n samples, counted."""
    from itertools import combinations

    c = data.draw(st.integers(0, n))
    k = data.draw(st.integers(1, n))
    outcomes = [True] * c + [False] * (n - c)
    subsets = list(combinations(range(n), k))
    exact = sum(any(outcomes[i] for i in sub) for sub in subsets) / len(subsets)
    assert pass_at_k(n, c, k) == pytest.approx(exact, abs=1e-12)


def test_pass_at_k_edges_and_bad_input():
    assert pass_at_k(16, 0, 16) == 0.0 and pass_at_k(16, 1, 16) == 1.0
    assert pass_at_k(16, 4, 1) == pytest.approx(0.25)
    for bad in ((4, 5, 1), (4, 1, 0), (4, 1, 5)):
        with pytest.raises(ValueError, match="pass@k needs"):
            pass_at_k(*bad)


def test_openings_passed_counts_the_rows_reached_before_the_first_failure():
    """K = 2 rows per opening, 3 openings: P = [start, r1..r6, goal]."""
    def failed(at):
        return {"feasible": False, "violation": "collision", "first_fail_waypoint": at, "reward": 0.5}

    assert [openings_passed(failed(i), 3, 2) for i in range(8)] == [0, 0, 0, 1, 1, 2, 2, 3]
    assert openings_passed({"feasible": True}, 3, 2) == 3 and openings_passed(None, 3, 2) == 0
    assert openings_passed({"feasible": False, "violation": "collision"}, 3, 2) is None  # dense states
    scene = {"openings": [{}, {}], "waypoints_per_opening": 1}
    rows = [[0.0, 0.0, 0.0]] * 2  # K x openings answer rows
    records = [{**rec("id", failed(2)), "scene": scene, "waypoints": rows},
               {**rec("id", None, parse_ok=False), "scene": scene, "waypoints": None},
               {**rec("id", verdict()), "scene": scene, "waypoints": rows},
               {**rec("id", failed(2)), "scene": scene, "waypoints": rows * 3}]  # a planner's own rows: not counted
    assert group_metrics(records)["opening_pass_pct"] == pytest.approx(100 * (1 + 0 + 2) / 6)
    assert group_metrics([rec("id", verdict())])["opening_pass_pct"] is None  # no scene in the record


def test_guided_search_levels_and_cost_curve_hand_counted():
    from narrowpass.eval.metrics import search_metrics

    def guided(ok, blocks, levels):
        att = {"parse_ok": True, "verdict": verdict(None if ok else "swept_collision"),
               "info": {"new_tokens": 10 * blocks, "blocks_sampled": blocks,
                        "levels": [{"level": i + 1, "sampled": s, "feasible": f} for i, (s, f) in enumerate(levels)]}}
        return {"scene_id": f"s{id(att)}", "split": "id", "verdict": att["verdict"], "seconds": 1.0,
                "attempts": [att]}

    records = [guided(True, 16, [(8, 1), (8, 2)]),       # found at 16 blocks
               guided(True, 40, [(24, 1), (16, 1)]),     # found at 40
               guided(False, 64, [(64, 0)]),             # budget spent at level 1
               guided(False, 64, [(8, 3), (56, 0)])]     # level 2 never passed
    m = group_metrics(records)
    assert m["blocks_per_scene"] == (16 + 40 + 64 + 64) / 4
    assert m["level_pass_pct"] == {"1": pytest.approx(100 * 5 / 104), "2": pytest.approx(100 * 3 / 80)}
    assert m["found_within_blocks"] == {"8": 0.0, "16": 25.0, "24": 25.0, "32": 25.0, "48": 50.0, "64": 50.0}
    assert m["found_within_blocks"]["64"] == m["success_pct"]  # at the run's budget, the row's success
    assert "level_pass_pct" not in group_metrics([rec("id", verdict())])  # plain rows carry none
    assert search_metrics([], []) == {"level_pass_pct": {}, "found_within_blocks": {}}
