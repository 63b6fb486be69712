"""The paper's Table-1 metrics from per-scene evaluation records, and the Markdown table.

A record is one line of ``DIR/<policy>/scenes.jsonl`` (see :mod:`narrowpass.eval.harness`). The
arithmetic lives here, apart from the harness, so that it can be checked on hand-made
verdicts:

* Parse %: answers that parsed (text policies); for planners and waypoint policies, the
  share of scenes for which they returned a plan at all (a planner out of time returns
  none); a parse failure scores reward 0 (docs/scoring.md).
* Success %: verdict feasible, with its Wilson 95% interval (``success_ci95``, percent): on
  20 or 100 scenes a rate is a coarse estimate, and the interval says how coarse.
* C1..C4 %: the first violation of the verdict is out_of_workspace / collision /
  swept_collision / step_size, as a share of *all* scenes of the group (so Success +
  C1..C4 + the unparsed share is 100).
* OOD Success %: Success % of the scenes whose ``split`` label is ``ood``.
* Openings passed % (``opening_pass_pct``, metrics.json only): of all the openings of the
  group's scenes, the share a plan got through before its first failure (K answer rows
  per opening; a plan failing on the way to row i reached rows 1..i-1, so it passed
  (i - 1) // K openings; a feasible plan passed them all; an unparsed answer none). Only
  plans of K rows per opening count (a planner's own waypoints name no opening). A policy
  that fails every scene can still move this, which is why it is the number to move first.
* Reward: mean and (population) standard deviation over the scenes, 0 for no plan.
* Wall time per scene: the harness's wall clock per scene (policy + parse + densify +
  verify), mean.

``split`` is a free label (``id``, ``ood``, ``val``, a user's own): every label present is
reported as its own group, plus ``all``. With verifier-
feedback retries the single-shot numbers come from the first attempt and the retry
numbers (``*_retries``) from the last; the two are never mixed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

from geomjax.scoring import openings_passed  # noqa: F401  (re-exported: the metric's definition)
from geomjax.violations import VIOLATION_NAMES

# The verifier's violation names (geomjax/violations.py), C1..C4, as table columns.
VIOLATION_COLUMNS = dict(zip(VIOLATION_NAMES, ("c1_pct", "c2_pct", "c3_pct", "c4_pct"), strict=True))


def _pct(k: int, n: int) -> float | None:
    return None if n == 0 else 100.0 * k / n


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float] | None:
    """The Wilson score interval of k successes in n trials, in percent (95% by default).

    Chosen over the normal approximation because it stays inside [0, 100] and is not empty
    at 0 or n successes, which is where small evaluation sets land.
    """
    if n == 0:
        return None
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exactly 0 / 1 there, not float noise
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (100.0 * lo, 100.0 * hi)


def pass_at_k(n: int, c: int, k: int) -> float:
    """The unbiased pass@k of one scene from n samples of which c succeed: the chance that k
    of the n, drawn without replacement, hold at least one success (1 - C(n-c, k) / C(n, k)).

    Estimated from n >= k samples rather than from k alone, so pass@1 and pass@16 of the same
    16 samples are comparable; computed as a product, never with large binomials.
    """
    if not 0 <= c <= n or not 1 <= k <= n:
        raise ValueError(f"pass@k needs 0 <= c <= n and 1 <= k <= n (n={n}, c={c}, k={k})")
    if n - c < k:
        return 1.0
    miss = 1.0
    for i in range(n - c + 1, n + 1):
        miss *= 1.0 - k / i
    return 1.0 - miss


def _attempt(record: Mapping, which: str) -> Mapping:
    attempts = record.get("attempts") or [record]
    return attempts[0] if which == "first" else attempts[-1]


COST_BLOCKS = (8, 16, 24, 32, 48, 64)
"""Sampled-block counts at which a guided row's cost curve is read."""


def search_metrics(infos: Sequence[Mapping], feasible: Sequence[bool]) -> dict:
    """What guided searches did (issue 20): per level, the share of sampled candidate blocks
    whose prefix verified feasible (``level_pass_pct``), and the cost curve
    ``found_within_blocks``: the share of scenes whose search had a feasible answer after at
    most b sampled blocks. A search stops at its first feasible answer, so this is the curve
    of the one budget the row ran with; a smaller budget splits its levels differently."""
    sampled: dict[int, int] = {}
    passed: dict[int, int] = {}
    found = []
    for info, ok in zip(infos, feasible, strict=True):
        for level in info.get("levels") or []:
            lvl = int(level.get("level", 0))
            sampled[lvl] = sampled.get(lvl, 0) + int(level.get("sampled") or 0)
            passed[lvl] = passed.get(lvl, 0) + int(level.get("feasible") or 0)
        if ok and info.get("blocks_sampled") is not None:
            found.append(int(info["blocks_sampled"]))
    n = len(infos)
    most = max([int(i.get("blocks_sampled") or 0) for i in infos] + [0])
    budgets = sorted({b for b in COST_BLOCKS if b < most} | {most}) if most else []
    return {"level_pass_pct": {str(lvl): _pct(passed[lvl], sampled[lvl]) for lvl in sorted(sampled)},
            "found_within_blocks": {str(b): _pct(sum(f <= b for f in found), n) for b in budgets}}


def group_metrics(records: Sequence[Mapping], which: str = "first") -> dict:
    """Table-1 numbers of one group of records (``which``: the first or last attempt)."""
    n = len(records)
    parsed = success = 0
    counts = dict.fromkeys(VIOLATION_COLUMNS.values(), 0)
    rewards, seconds, tokens, blocks = [], [], [], []
    searches: list[Mapping] = []
    found: list[bool] = []
    passed = openings = 0
    for rec in records:
        att = _attempt(rec, which)
        verdict = att.get("verdict")
        scene = rec.get("scene") or {}
        n_open, per = len(scene.get("openings") or []), int(scene.get("waypoints_per_opening", 1))
        rows = att.get("waypoints", rec.get("waypoints"))
        # Only plans in the answer's shape (K rows per opening) say which opening a row is for.
        if n_open and (verdict is None or (rows is not None and len(rows) == n_open * per)):
            got = openings_passed(verdict, n_open, per)
            if got is not None:
                passed, openings = passed + got, openings + len(scene["openings"])
        if att.get("parse_ok") and verdict is not None:
            parsed += 1
        if verdict is not None and verdict.get("feasible"):
            success += 1
        if verdict is not None and verdict.get("violation") in VIOLATION_COLUMNS:
            counts[VIOLATION_COLUMNS[verdict["violation"]]] += 1
        # The scorer decided the reward (0 for an unparsed answer or no plan); records
        # written before it carried one fall back to the verdict's.
        reward = att.get("reward")
        if reward is None:
            reward = verdict["reward"] if verdict is not None else 0.0
        rewards.append(float(reward))
        if rec.get("seconds") is not None:
            seconds.append(float(rec["seconds"]))
        info = att.get("info") or {}
        if info.get("new_tokens") is not None:  # sampled tokens: a guided search's are many answers' worth
            tokens.append(float(info["new_tokens"]))
        if info.get("blocks_sampled") is not None:
            blocks.append(float(info["blocks_sampled"]))
            searches.append(info)
            found.append(bool(verdict is not None and verdict.get("feasible")))
    mean = sum(rewards) / n if n else None
    std = math.sqrt(sum((r - mean) ** 2 for r in rewards) / n) if n else None
    interval = wilson_interval(success, n)
    out = {"n": n, "parse_pct": _pct(parsed, n), "success_pct": _pct(success, n),
           "success_ci95": None if interval is None else list(interval),
           **{k: _pct(v, n) for k, v in counts.items()},
           "opening_pass_pct": _pct(passed, openings),
           "reward_mean": mean, "reward_std": std,
           "seconds_per_scene": sum(seconds) / len(seconds) if seconds else None,
           "tokens_per_scene": sum(tokens) / len(tokens) if tokens else None,
           **({"blocks_per_scene": sum(blocks) / len(blocks), **search_metrics(searches, found)}
              if blocks else {})}
    return out


def compute_metrics(records: Iterable[Mapping]) -> dict:
    """Metrics by split (each ``split`` value, and ``all``), single-shot and with retries."""
    records = list(records)
    groups: dict[str, list[Mapping]] = {"all": records}
    for rec in records:
        groups.setdefault(str(rec.get("split", "unknown")), []).append(rec)
    retried = any(len(rec.get("attempts") or []) > 1 for rec in records)
    out = {"by_split": {}, "retries_used": retried}
    for name, group in groups.items():
        entry = group_metrics(group, "first")
        if retried:
            last = group_metrics(group, "last")
            entry.update({f"{k}_retries": v for k, v in last.items() if k not in ("n", "seconds_per_scene")})
            entry["attempts_mean"] = sum(len(r.get("attempts") or [r]) for r in group) / len(group)
        out["by_split"][name] = entry
    ood = out["by_split"].get("ood")
    out["ood_success_pct"] = None if ood is None else ood["success_pct"]
    return out


def _fmt(value: float | None, digits: int = 1) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


TABLE_HEADER = ("| Policy | Scenes (ID/OOD) | Parse % | Success % | C1 fail % | C2 fail % | C3 fail % | C4 fail % "
                "| OOD Success % | Avg. reward | s / scene |")


def table_row(policy: str, metrics: Mapping, suffix: str = "") -> str:
    """One Markdown row like the paper's: ID columns from the ``id`` group when present."""
    groups = metrics["by_split"]
    main = groups.get("id") or groups["all"]
    every = groups["all"]
    ood = groups.get("ood")

    def g(entry, key):
        return None if entry is None else entry.get(key + suffix)

    reward = (f"{_fmt(g(every, 'reward_mean'), 3)} ± {_fmt(g(every, 'reward_std'), 3)}"
              if g(every, "reward_mean") is not None else "—")
    # The scene counts say what each column counts: no ID scene is 0 ID, never "all".
    n_id = groups["id"]["n"] if "id" in groups else 0
    n_ood = ood["n"] if ood is not None else 0
    # With no ID scene, Parse..C4 fall back to every scene: the cell says so itself.
    mark = "" if "id" in groups else f" (all {every['n']})"

    def cell(key):
        value = g(main, key)
        return _fmt(value) + (mark if value is not None else "")

    def success(entry):
        value, interval = g(entry, "success_pct"), g(entry, "success_ci95")
        return _fmt(value) + ("" if interval is None else f" [{interval[0]:.1f}, {interval[1]:.1f}]")

    return (f"| {policy} | {n_id}/{n_ood} | {cell('parse_pct')} | {success(main)}{mark} "
            f"| {cell('c1_pct')} | {cell('c2_pct')} | {cell('c3_pct')} "
            f"| {cell('c4_pct')} | {success(ood)} | {reward} "
            f"| {_fmt(every.get('seconds_per_scene'), 3)} |")


def markdown_table(rows: Mapping[str, Mapping]) -> str:
    """The whole table: one row per policy, plus a ``+ retries`` row where retries ran."""
    lines = [TABLE_HEADER, "|" + "---|" * 11]
    for policy, metrics in rows.items():
        lines.append(table_row(policy, metrics))
        if metrics.get("retries_used"):
            lines.append(table_row(f"{policy} + retries", metrics, "_retries"))
    groups = {name for m in rows.values() for name in m["by_split"]}
    lines.append("")
    lines.append("Columns Parse..C4 are over the ID scenes (with no ID scene, over all scenes, "
                 "marked `(all N)` in the cell); OOD "
                 "Success over the OOD scenes; reward (mean ± std) and time over all scenes. "
                 "Success [a, b]: the Wilson 95% interval. "
                 "For planners Parse % is the share of scenes they returned a plan for. "
                 f"Splits present: {', '.join(sorted(groups))}.")
    return "\n".join(lines) + "\n"
