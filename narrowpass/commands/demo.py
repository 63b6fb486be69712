"""``narrowpass demo``: the main job at reduced scale on the CPU.

A newcomer's first run, touching every part that exists, in about 20 minutes on a 2-core
CPU without fast bf16 (``demo_cmd.yaml``; every stage prints its elapsed time, and
``out/timings.json`` keeps them):

1. data (``narrowpass demos``): expert demonstrations on ID scenes, and certified ID + OOD
   evaluation scenes (20 + 10), with the manifest;
2. the Table-1 evaluation (``narrowpass eval -m``) of the planners and heuristics on every
   evaluation scene;
3. plain LoRA SFT (``sft=cpu``: LoRA on the top layers, the frozen layers cached), then
   failure-driven SFT branching from that run midway (``sft.branch_from``: the verifier's notes
   at the branch and every ``sft_notes_every`` epochs), then GRPO on it (``grpo=cpu``: two Ray
   rollout workers);
4. the model rows (base SmolLM2, SFT, failure-driven SFT, + GRPO) greedy on every
   evaluation scene, all with the compact prompt (``demo.llm_prompt``);
5. figures (the scenes, the policies' plans side by side, GRPO's reward curve) and
   ``out/table.md``: the table under a caption that says what each row is.

Every step is the real command with small sizes, so what it prints is what the full
runs print. No step names a dtype: ``auto`` resolves from the hardware.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from geomjax.errors import UsageError
from narrowpass.commands.stages import Stage
from narrowpass.commands.stages import clock as _clock
from narrowpass.commands.stages import run_in_process as _run

# The demo's data as `narrowpass demos` makes it with the default seeds (n_train=60,
# n_eval_id=20, n_eval_ood=10), shipped in the config tree (package data): certifying 90
# scenes takes ~10 of the demo's 25 minutes on a 2-core CPU. Scene i of a set depends only on
# its seed and i, so the first N lines are exactly what `demos` writes for N.
SHIPPED = {"train.jsonl": "demo_train.jsonl", "eval_id.jsonl": "demo_eval_id.jsonl",
           "eval_ood.jsonl": "demo_eval_ood.jsonl"}
SHIPPED_DIR = "demo_data"  # conf/demo_data/ (not conf/data/: Hydra would read data=FILE as a group)
SHIPPED_TRAIN = (SHIPPED_DIR, SHIPPED["train.jsonl"])


def _copy_shipped(data: Path, sizes: dict[str, int]) -> None:
    from geomjax.config import conf_path

    data.mkdir(parents=True, exist_ok=True)
    for name, shipped in SHIPPED.items():
        source = conf_path(SHIPPED_DIR, shipped)
        if not source.is_file():
            raise UsageError(f"data_source=shipped: {source} is missing from the installed package "
                             "(use data_source=build)")
        lines = source.read_text().splitlines(keepends=True)
        want = sizes[name]
        if want > len(lines):
            raise UsageError(f"data_source=shipped holds {len(lines)} records in {shipped}, {want} asked "
                             f"(n_{name.removesuffix('.jsonl')}); use data_source=build for more")
        (data / name).write_text("".join(lines[:want]))
    print(f"data: {sizes['train.jsonl']} demonstrations, {sizes['eval_id.jsonl']} ID and "
          f"{sizes['eval_ood.jsonl']} OOD evaluation scenes shipped in {conf_path(SHIPPED_DIR)} (made by "
          "`narrowpass demos` with the default seeds); re-verifying every one of them now", flush=True)


def _check_all_feasible(verdicts: Path) -> None:
    lines = [json.loads(line) for line in verdicts.read_text().splitlines() if line.strip()]
    bad = [i for i, v in enumerate(lines) if not v.get("feasible")]
    if bad:
        raise UsageError(f"{verdicts}: records {bad[:5]} do not verify feasible; the shipped data "
                         "and this verifier disagree (use data_source=build)")
    print(f"{verdicts.name}: {len(lines)}/{len(lines)} certified plans densify and verify feasible",
          flush=True)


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


def _mix(data: Path) -> Path:
    """ID and OOD evaluation scenes in one file (the table groups them by split)."""
    mixed = data / "eval_all.jsonl"
    with mixed.open("w") as handle:
        for name in ("eval_id.jsonl", "eval_ood.jsonl"):
            handle.write((data / name).read_text())
    return mixed


def demo_stages(cfg: Any) -> tuple[list[Stage], list[tuple[str, Path | None]]]:
    """The demo as stages of command lines, and the model rows (label, adapter or None).

    No stage names a dtype: every model command resolves ``auto`` from the hardware
    (:mod:`lmpolicy.precision`), so the demo runs the fp32 path on an AVX2-only CPU and bf16
    on one with AMX.
    """
    out = Path(cfg.out)
    data, runs = out / "data", out / "runs"
    mixed = data / "eval_all.jsonl"
    prompt = f"prompt={cfg.llm_prompt}"
    common = [f"scenes={mixed}", f"out={out / 'eval'}", f"eval.figures={int(cfg.figures)}",
              "eval.save_states=true"]
    train = data / "train.jsonl"
    if str(cfg.data_source) not in ("shipped", "build"):
        raise UsageError(f"data_source={cfg.data_source}: shipped or build")
    if str(cfg.data_source) == "build":
        build: list = [["demos", f"out={data}", f"n_train={int(cfg.n_train)}",
                        f"n_eval_id={int(cfg.n_eval_id)}", f"n_eval_ood={int(cfg.n_eval_ood)}",
                        f"jobs={int(cfg.jobs)}"], lambda: _mix(data)]
    else:  # the certificates are re-checked: densified and verified, every one feasible
        sizes = {"train.jsonl": int(cfg.n_train), "eval_id.jsonl": int(cfg.n_eval_id),
                 "eval_ood.jsonl": int(cfg.n_eval_ood)}
        build = [lambda: _copy_shipped(data, sizes), lambda: _mix(data)]
        for name in ("train.jsonl", "eval_all.jsonl"):
            verdicts = data / name.replace(".jsonl", "_verdicts.jsonl")
            build += [["verify", f"input={data / name}", f"output={verdicts}"],
                      lambda v=verdicts: _check_all_feasible(v)]
    stages = [
        Stage("data", build),
        Stage("planners and heuristics", [["eval", "-m", f"policy={','.join(cfg.policies)}", *common]]),
    ]
    llm: list[tuple[str, Path | None]] = []
    if not cfg.llm_rows:
        return stages, llm
    llm.append(("llm", None))
    sft_dir, fd_dir, grpo_dir = runs / "sft", runs / "fd-sft", runs / "grpo"
    if int(cfg.sft_epochs) > 0:
        epochs, branch = int(cfg.sft_epochs), int(cfg.fd_branch_epoch)
        if cfg.failure_driven and not 0 <= branch < epochs:
            raise UsageError(f"fd_branch_epoch={branch}: 0 (failure-driven SFT from scratch) or an "
                             f"epoch inside the plain run's {epochs}")
        keep = ([f"sft.checkpoint_keep={epochs - branch + 1}", "sft.save_frozen_cache=true"]
                if cfg.failure_driven and branch else [])
        stages.append(Stage("plain SFT", [[
            "sft", f"data={train}", f"out={sft_dir}", "sft=cpu", prompt,
            f"sft.epochs={epochs}", f"sft.limit={int(cfg.n_train)}", *keep]]))
        llm.append(("sft", sft_dir / "adapter"))
        if cfg.failure_driven:  # the same recipe with the verifier's notes, from the plain run's epoch `branch` on
            shared = [f"sft.branch_from={sft_dir}", f"sft.branch_epoch={branch}"] if branch else []
            stages.append(Stage("failure-driven SFT", [[
                "sft", f"data={train}", f"out={fd_dir}", "sft=cpu", prompt, "sft.failure_notes=true",
                f"sft.epochs={epochs}", f"sft.limit={int(cfg.n_train)}",
                f"sft.notes_max_prompts={int(cfg.sft_note_prompts)}",
                f"sft.notes_every={int(cfg.sft_notes_every)}",
                f"sft.notes_dropout={float(cfg.sft_notes_dropout)}", *shared]]))
            llm.append(("fd-sft", fd_dir / "adapter"))
        if int(cfg.grpo_steps) > 0:
            start = llm[-1][1]
            stages.append(Stage("GRPO", [[
                "grpo", f"data={train}", f"adapter={start}", f"out={grpo_dir}", "grpo=cpu", prompt,
                f"grpo.steps={int(cfg.grpo_steps)}", "grpo.summary_steps=1",
                "grpo.gradient_checkpointing=false"],
                lambda: reward_curve(grpo_dir / "log.csv", out / "grpo_reward.png")]))
            llm.append((f"{llm[-1][0]}+grpo", grpo_dir / "adapter"))
    evals = []
    for label, adapter in llm:
        extra = [f"model.adapter={adapter}", f"eval.label={label}"] if adapter else []
        limit = [f"eval.limit={int(cfg.llm_scenes)}"] if cfg.llm_scenes is not None else []
        evals.append(["eval", "policy=llm", *limit, f"eval.batch_size={int(cfg.llm_batch)}",
                      f"generation.batch_size={int(cfg.llm_batch)}", prompt, *extra, *common])
    stages.append(Stage("model rows", evals))
    return stages, llm


def caption(cfg: Any, llm: list[tuple[str, Path | None]]) -> str:
    """What the table's rows are, in the words of the demo's own settings."""
    n_scenes = int(cfg.n_eval_id) + int(cfg.n_eval_ood)
    shown = n_scenes if cfg.llm_scenes is None else min(n_scenes, int(cfg.llm_scenes))
    parts = [f"Demo table: {cfg.n_eval_id} ID + {cfg.n_eval_ood} OOD certified evaluation scenes "
             f"(every scene carries the expert's certificate: it is solvable); planners and "
             f"heuristics on all {n_scenes}"]
    parts.append(f"{cfg.n_train} training demonstrations; " + (
        "data shipped with the package (conf/demo_data/, made by `narrowpass demos` with the default "
        "seeds), every certificate re-verified" if str(cfg.data_source) == "shipped"
        else "data built by `narrowpass demos`"))
    if llm:
        parts.append(f"model rows greedy on {shown} scenes, prompt={cfg.llm_prompt}: base SmolLM2-135M "
                     f"(`llm`)")
        labels = dict(llm)
        if "sft" in labels:
            parts.append(f"`sft`: sft=cpu on {cfg.n_train} demonstrations x {cfg.sft_epochs} epochs")
        if "fd-sft" in labels:
            every = int(cfg.sft_notes_every)
            when = "notes after each epoch" if every == 1 else f"notes every {every} epochs"
            branch = int(cfg.fd_branch_epoch)
            start = (f"branched from the plain run after its first {branch} of {cfg.sft_epochs} epochs "
                     "(shared, trained once), notes refreshed there, then ") if branch else ""
            drop = float(cfg.sft_notes_dropout)
            dropped = f", each note left out of an epoch with probability {drop:g}" if drop else ""
            parts.append(f"`fd-sft`: the same recipe, failure-driven: {start}{when} "
                         f"({cfg.sft_note_prompts} training prompts re-answered, their verifier notes "
                         f"trained on{dropped})")
        grpo = [label for label in labels if label.endswith("+grpo")]
        if grpo:
            parts.append(f"`{grpo[0]}`: shorter, {cfg.grpo_steps} GRPO steps (grpo=cpu, 2 Ray workers, "
                         "G=4) on it, a token of the refinement, not a trained row")
    return "; ".join(parts) + "."


def cmd_demo(overrides) -> Path:
    """Run the reduced-scale demo: data sets, Table-1 evaluation, training, figures."""
    from narrowpass.compose import compose

    cfg = compose("demo_cmd", overrides)
    out = Path(cfg.out)
    stages, llm = demo_stages(cfg)
    mixed = out / "data" / "eval_all.jsonl"
    started = time.perf_counter()
    timings: list[tuple[str, float]] = []
    for number, stage in enumerate(stages, 1):
        t0 = time.perf_counter()
        print(f"\n=== demo stage {number}/{len(stages)}: {stage.name} "
              f"(elapsed {_clock(t0 - started)}) ===", flush=True)
        for step in stage.steps:
            if isinstance(step, list):
                _run(step)
            else:
                step()
        timings.append((stage.name, time.perf_counter() - t0))
        print(f"=== {stage.name}: done in {_clock(timings[-1][1])} "
              f"(elapsed {_clock(time.perf_counter() - started)}) ===", flush=True)
    t0 = time.perf_counter()
    _run(["plot", f"scenes={mixed}", f"out={out / 'scenes.png'}", f"n={int(cfg.plot_scenes)}"])
    shown = list(cfg.policies) + [label for label, _ in llm]
    plans = [str(out / "eval" / p / "scenes.jsonl") for p in shown]
    ids = [json.loads(line)["scene"]["id"]
           for line in mixed.read_text().splitlines()[: int(cfg.compare_scenes)]]
    _run(["plot", f"plans=[{','.join(plans)}]", f"ids=[{','.join(ids)}]",
          f"out={out / 'comparison.png'}"])
    timings.append(("figures", time.perf_counter() - t0))
    table = out / "table.md"
    text = caption(cfg, llm) + "\n\n" + (out / "eval" / "table.md").read_text()
    table.write_text(text)
    total = time.perf_counter() - started
    (out / "timings.json").write_text(json.dumps(
        {"stages": [{"stage": n, "seconds": round(s, 1)} for n, s in timings],
         "total_seconds": round(total, 1)}, indent=1) + "\n")
    print(f"\nTable ({table}):\n")
    print(text)
    print("Stage times: " + ", ".join(f"{n} {_clock(s)}" for n, s in timings))
    print(f"demo: total {_clock(total)} (timings in {out / 'timings.json'})")
    return table

