"""The learning recipe's figure: held-out success per stage, GRPO's training curve, and
held-out success along GRPO, with the Wilson intervals and the heuristics drawn beside."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

HEURISTICS = ("opening_best_heading", "prm_subgoal")


def _err(entry: Mapping) -> tuple[float, float]:
    lo, hi = entry.get("success_ci95") or (entry["success_pct"], entry["success_pct"])
    return entry["success_pct"] - lo, hi - entry["success_pct"]


def _step_axis(ax, drawn: bool, empty: str, title: str) -> None:
    """A GRPO-step panel's frame: its placeholder when nothing is drawn yet, integer steps."""
    from matplotlib.ticker import MaxNLocator

    if drawn:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, empty, ha="center", transform=ax.transAxes)
    ax.set_xlabel("GRPO step")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_title(title)


def learning_figure(report: Mapping, path: Path) -> Path | None:
    """Three panels; a panel without data says so. None when there is nothing at all yet."""
    held = report.get("held_out") or {}
    steps = report.get("grpo_steps") or []
    curve = report.get("grpo_held_out_curve") or []
    if not held and not steps:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    ax = axes[0]
    labels = [k for k, v in held.items() if v.get("id")]
    xs = range(len(labels))
    for offset, split, colour in ((-0.2, "id", "tab:blue"), (0.2, "ood", "tab:orange")):
        vals, errs, pos = [], [[], []], []
        for x, label in zip(xs, labels, strict=True):
            entry = held[label].get(split)
            if entry is None or entry.get("success_pct") is None:
                continue
            lo, hi = _err(entry)
            vals.append(entry["success_pct"])
            errs[0].append(lo)
            errs[1].append(hi)
            pos.append(x + offset)
        ax.bar(pos, vals, width=0.4, yerr=errs, capsize=3, color=colour, label=split.upper())
    ax.set_xticks(list(xs), labels, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("held-out success % (95% CI)")
    ax.set_title("stages and baselines")
    ax.legend()

    ax = axes[1]
    if steps:
        x = [s["step"] for s in steps]
        ax.plot(x, [s.get("reward", 0.0) for s in steps], label="reward (batch mean)")
        ax.plot(x, [s.get("parse_rate", 0.0) for s in steps], label="parse rate")
        ax.plot(x, [s.get("success_rate", 0.0) for s in steps], label="success rate")
        ax.set_ylim(0, 1.02)
    _step_axis(ax, bool(steps), "no GRPO steps yet", "GRPO training batches")

    ax = axes[2]
    if curve:
        x = [p["step"] for p in curve]
        y = [p["success_pct"] for p in curve]
        err = list(zip(*[_err(p) for p in curve], strict=True))
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label="policy (held-out ID)")
        ax.plot(x, [p["opening_pass_pct"] or 0.0 for p in curve], marker="s", linestyle="--",
                label="openings passed %")
        for name, style in zip(HEURISTICS, (":", "-."), strict=True):
            entry = (held.get(name) or {}).get("id")
            if entry:
                ax.axhline(entry["success_pct"], linestyle=style, color="grey", label=name)
    _step_axis(ax, bool(curve), "no curve points yet", "held-out ID success along GRPO")
    ax.set_ylabel("success %")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
