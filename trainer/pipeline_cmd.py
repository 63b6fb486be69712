"""``narrowpass demo``: the main job at reduced scale on the CPU.

A newcomer's first run, touching every part that exists, at a scale of minutes:

1. data sets (``narrowpass demos``): expert demonstrations on ID scenes, and ID + OOD
   evaluation scenes, with the manifest;
2. the Table-1 evaluation (``narrowpass eval -m``) of the planners and heuristics on the
   evaluation scenes; then short plain and failure-driven LoRA SFT runs (``narrowpass
   sft sft=cpu``, a couple of epochs on the demonstrations), GRPO on the failure-driven
   adapter (``narrowpass grpo grpo=cpu``: two Ray rollout workers), and the base SmolLM2,
   SFT, failure-driven SFT and + GRPO on the first few scenes (a CPU answers at tens of
   tokens per second), all with the compact prompt (``demo.llm_prompt``);
3. figures: the scenes, the policies' plans side by side, GRPO's reward curve.

Every step is the real command with small sizes, so what it prints is what the full
runs print.
"""

from __future__ import annotations

import json
from pathlib import Path

from geomjax.errors import UsageError


def _run(argv: list[str]) -> None:
    from geomjax.cli import main

    print(f"\n$ narrowpass {' '.join(argv)}", flush=True)
    if main(argv) != 0:
        raise UsageError(f"demo step failed: narrowpass {' '.join(argv)}")


def reward_curve(log_csv: Path, figure: Path) -> None:
    """GRPO's per-step reward (mean and std over the batch) and parse rate, as a figure."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    with log_csv.open() as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        return
    step = [int(r["step"]) for r in rows]
    mean = [float(r["reward"]) for r in rows]
    std = [float(r.get("reward_std") or 0.0) for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.errorbar(step, mean, yerr=std, marker="o", capsize=3, label="reward (mean ± std)")
    if "parse_rate" in rows[0]:
        ax.plot(step, [float(r["parse_rate"]) for r in rows], marker="s", label="parse rate")
    ax.set_xlabel("GRPO step")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylim(bottom=0)
    ax.legend()
    fig.tight_layout()
    fig.savefig(figure, dpi=100)
    plt.close(fig)
    print(f"figure: {figure}")


def cmd_demo(overrides) -> Path:
    """Run the reduced-scale demo: data sets, Table-1 evaluation, figures."""
    from geomjax.compose import compose

    cfg = compose("demo_cmd", overrides)
    out = Path(cfg.out)
    data = out / "data"
    _run(["demos", f"out={data}", f"n_train={int(cfg.n_train)}", f"n_eval_id={int(cfg.n_eval_id)}",
          f"n_eval_ood={int(cfg.n_eval_ood)}", f"jobs={int(cfg.jobs)}"])
    mixed = data / "eval_all.jsonl"
    with mixed.open("w") as handle:
        for name in ("eval_id.jsonl", "eval_ood.jsonl"):
            handle.write((data / name).read_text())
    common = [f"scenes={mixed}", f"out={out / 'eval'}", f"eval.figures={int(cfg.figures)}",
              "eval.save_states=true"]
    _run(["eval", "-m", f"policy={','.join(cfg.policies)}", *common])
    llm = []  # (label, adapter folder or None): the model rows of the table
    if int(cfg.llm_scenes) > 0:  # the base model is slow on a CPU: a few scenes only
        prompt = f"prompt={cfg.llm_prompt}"
        llm.append(("llm", None))
        for label, notes in (("sft", "false"), ("fd-sft", "true")) if int(cfg.sft_epochs) > 0 else ():
            run_dir = out / "runs" / label
            _run(["sft", f"data={data / 'train.jsonl'}", f"out={run_dir}", "sft=cpu", prompt,
                  f"sft.failure_notes={notes}", f"sft.epochs={int(cfg.sft_epochs)}",
                  f"sft.limit={int(cfg.n_train)}", f"sft.notes_max_prompts={int(cfg.sft_note_prompts)}"])
            llm.append((label, run_dir / "adapter"))
        if int(cfg.sft_epochs) > 0 and int(cfg.grpo_steps) > 0:
            run_dir = out / "runs" / "grpo"
            _run(["grpo", f"data={data / 'train.jsonl'}", f"adapter={out / 'runs' / 'fd-sft' / 'adapter'}",
                  f"out={run_dir}", "grpo=cpu", prompt, f"grpo.steps={int(cfg.grpo_steps)}",
                  "grpo.summary_steps=1"])
            llm.append(("fd-sft+grpo", run_dir / "adapter"))
            reward_curve(run_dir / "log.csv", out / "grpo_reward.png")
        for label, adapter in llm:
            extra = [f"model.adapter={adapter}", f"eval.label={label}"] if adapter else []
            _run(["eval", "policy=llm", f"eval.limit={int(cfg.llm_scenes)}", "eval.batch_size=1",
                  "model.dtype=bfloat16", prompt, *extra, *common])
    _run(["plot", f"scenes={mixed}", f"out={out / 'scenes.png'}", f"n={int(cfg.plot_scenes)}"])
    shown = list(cfg.policies) + [label for label, _ in llm]
    plans = [str(out / "eval" / p / "scenes.jsonl") for p in shown]
    ids = [json.loads(line)["scene"]["id"]
           for line in mixed.read_text().splitlines()[: min(int(cfg.compare_scenes),
                                                            max(1, int(cfg.llm_scenes)))]]
    _run(["plot", f"plans=[{','.join(plans)}]", f"ids=[{','.join(ids)}]",
          f"out={out / 'comparison.png'}"])
    table = out / "eval" / "table.md"
    print(f"\nTable ({table}):\n")
    print(table.read_text())
    return table
