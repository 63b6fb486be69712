"""``narrowpass pipeline out=DIR``: the learning recipe as one resumable command.

The stages (``conf/pipeline_cmd.yaml`` sets every size; each step is the real command a user
would type, run as its own process):

1. data: certified expert demonstrations (train), validation scenes and the held-out ID + OOD
   scenes (``narrowpass demos``, one set each; a set already built with the same counts and
   seeds is kept);
2. planners and heuristics on the held-out and the validation scenes;
3. the base model; 4. LoRA SFT; 5. failure-driven SFT (branched from the SFT run); each row
   evaluated greedy on the held-out and the validation scenes;
6. GRPO from the last SFT adapter, then held-out ID success of its checkpoints every
   ``grpo_eval_every`` steps (the learning curve), and the final adapter's rows;
7. pass@k at temperature 1 of the SFT and GRPO rows (``pass_at_k_rows``) (is there anything for GRPO to find?).

After every stage ``DIR/learning.json``, ``DIR/table.md`` and ``DIR/learning.png`` are
rewritten from what is on disk (:mod:`narrowpass.eval.learning`), so a run stopped midway
has a partial report. Run the same command again after a kill: ``DIR/stages.json`` says which
command lines finished; training continues from its newest checkpoint (``resume=true``) and
evaluation scene by scene. Levers are chosen on the validation rows (``eval-val/``), never on
the held-out ones.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from geomjax.errors import UsageError
from narrowpass.commands.stages import Stage, StageLog, run_stages, run_subprocess
from narrowpass.data.canonical import DEFAULT_TURNS, DEFAULT_X


def _manifest(folder: Path) -> dict | None:
    """A data folder's ``manifest.json`` (None: absent or unreadable, so the set is rebuilt)."""
    try:
        return json.loads((folder / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _set_ready(folder: Path, counts: dict[str, int], seeds: dict[str, int]) -> bool:
    """Whether ``narrowpass demos`` already wrote this set with these counts and seeds."""
    data = _manifest(folder)
    if data is None:
        return False
    have_counts, have_seeds = data.get("counts") or {}, data.get("seeds") or {}
    return (all(int(have_counts.get(k, -1)) == v for k, v in counts.items())
            and all(int(have_seeds.get(k, -1)) == v for k, v in seeds.items() if counts.get(k)))


def _augmented_ready(folder: Path, transforms: list[str], n: int, canonical: bool = False,
                     canonical_x: str = DEFAULT_X, canonical_turns: str = DEFAULT_TURNS) -> bool:
    """Whether ``narrowpass augment`` already mirrored (or rewrote) these ``n`` demonstrations
    this way (a manifest from before ``canonical_x`` / ``canonical_turns`` existed wrote
    ``nearest`` / ``joint`` rows)."""
    data = _manifest(folder) or {}
    same_x = not canonical or (data.get("canonical_x", DEFAULT_X) == canonical_x
                               and data.get("canonical_turns", DEFAULT_TURNS) == canonical_turns)
    return data.get("transforms") == transforms and data.get("demonstrations") == n \
        and bool(data.get("canonical", False)) == canonical and same_x and (folder / "train.jsonl").is_file()


def _mix(eval_dir: Path) -> None:
    mixed = eval_dir / "eval_all.jsonl"
    tmp = mixed.with_suffix(".jsonl.tmp")
    with tmp.open("w") as handle:
        for name in ("eval_id.jsonl", "eval_ood.jsonl"):
            handle.write((eval_dir / name).read_text())
    tmp.replace(mixed)


def _check_disjoint(files: dict[str, Path]) -> None:
    """No scene in two sets (same obstacles, openings, object, start and goal)."""
    seen: dict[str, str] = {}
    for name, path in files.items():
        for line in path.read_text().splitlines():
            if not line.strip():
                continue
            scene = json.loads(line).get("scene") or {}
            key = json.dumps({k: scene.get(k) for k in ("obstacles", "openings", "object", "start", "goal")},
                             sort_keys=True)
            if key in seen and seen[key] != name:
                raise UsageError(f"scene {scene.get('id')} of {path} is also in the {seen[key]} set; "
                                 "give every set its own seed")
            seen[key] = name


def resolve_engine_name(name: str) -> str:
    """``vllm`` where it is installed, else ``hf`` (said once); ``hf`` as asked (llm_engine)."""
    if name not in ("vllm", "hf"):
        raise UsageError(f"llm_engine={name}: vllm or hf")
    if name == "vllm":
        from lmpolicy.engines import vllm_installed

        if not vllm_installed():
            print("pipeline: vLLM is not installed (the [vllm] extra); the model rows, GRPO's rollouts and "
                  "pass@k use engine=hf", flush=True)
            return "hf"
    return name


class Layout:
    """Where the recipe keeps each thing under ``out``."""

    def __init__(self, out: Path):
        self.out = out
        self.data = out / "data"
        self.train = self.data / "train" / "train.jsonl"
        self.val = self.data / "val" / "eval_id.jsonl"
        self.held_out = self.data / "eval" / "eval_all.jsonl"
        self.held_out_id = self.data / "eval" / "eval_id.jsonl"
        self.runs = out / "runs"
        self.eval = out / "eval"            # held-out rows: DIR/<label>/metrics.json, DIR/table.md
        self.eval_val = out / "eval-val"    # validation rows (levers are chosen here)
        self.eval_curve = out / "eval-curve"  # GRPO checkpoints on the first curve_scenes ID scenes
        self.curve_adapters = self.runs / "grpo-curve"
        self.passk = out / "passk"


def curve_steps(cfg: Any) -> list[int]:
    """The GRPO steps whose checkpoints are evaluated (every ``grpo_eval_every``, without the
    last: the final adapter's own rows hold it)."""
    steps, every = int(cfg.grpo_steps), int(cfg.grpo_eval_every)
    if every <= 0:
        return []
    return [s for s in range(every, steps, every)]


def pipeline_stages(cfg: Any) -> tuple[list[Stage], dict[str, Path]]:
    """The recipe as stages of command lines, and the adapter of each model row."""
    lay = Layout(Path(cfg.out))
    engine = resolve_engine_name(str(cfg.llm_engine))
    prompt = f"prompt={cfg.llm_prompt}"
    for key in ("n_train", "n_val", "n_eval_id"):
        if int(cfg[key]) <= 0:
            raise UsageError(f"{key}={cfg[key]}: must be at least 1")
    if len({int(cfg.seed_train), int(cfg.seed_val), int(cfg.seed_eval_id), int(cfg.seed_eval_ood)}) < 4:
        raise UsageError("seed_train, seed_val, seed_eval_id and seed_eval_ood must all differ")
    jobs = f"jobs={int(cfg.jobs)}"
    sets = [
        ("train", {"train": int(cfg.n_train), "eval_id": 0, "eval_ood": 0}, {"train": int(cfg.seed_train)},
         [f"n_train={int(cfg.n_train)}", "n_eval_id=0", "n_eval_ood=0", f"seed_train={int(cfg.seed_train)}"]),
        ("val", {"train": 0, "eval_id": int(cfg.n_val), "eval_ood": 0}, {"eval_id": int(cfg.seed_val)},
         ["n_train=0", f"n_eval_id={int(cfg.n_val)}", "n_eval_ood=0", f"seed_eval_id={int(cfg.seed_val)}"]),
        ("eval", {"train": 0, "eval_id": int(cfg.n_eval_id), "eval_ood": int(cfg.n_eval_ood)},
         {"eval_id": int(cfg.seed_eval_id), "eval_ood": int(cfg.seed_eval_ood)},
         ["n_train=0", f"n_eval_id={int(cfg.n_eval_id)}", f"n_eval_ood={int(cfg.n_eval_ood)}",
          f"seed_eval_id={int(cfg.seed_eval_id)}", f"seed_eval_ood={int(cfg.seed_eval_ood)}"]),
    ]
    n_easy = int(cfg.curriculum_easy)
    if n_easy > 0:
        easy_seed = int(cfg.seed_train) + 1
        if easy_seed in (int(cfg.seed_val), int(cfg.seed_eval_id), int(cfg.seed_eval_ood)):
            raise UsageError(f"curriculum_easy: its seed seed_train + 1 = {easy_seed} is another set's")
        sets.append(("train-easy", {"train": n_easy, "eval_id": 0, "eval_ood": 0}, {"train": easy_seed},
                     [f"n_train={n_easy}", "n_eval_id=0", "n_eval_ood=0", f"seed_train={easy_seed}",
                      "scene_ranges@scenes_id=easy"]))
    data_steps: list = []
    for name, counts, seeds, args in sets:
        folder = lay.data / name
        if _set_ready(folder, counts, seeds):
            print(f"pipeline: data/{name} is built ({folder / 'manifest.json'} matches); kept", flush=True)
        else:
            data_steps.append(["demos", f"out={folder}", *args, jobs])
    disjoint = {"train": lay.train, "val": lay.val, "held-out": lay.held_out}
    if n_easy > 0:
        disjoint["train-easy"] = lay.data / "train-easy" / "train.jsonl"
    augment = [str(t) for t in cfg.augment]
    canonical = bool(cfg.canonical)
    canonical_x, canonical_turns = str(cfg.canonical_x), str(cfg.canonical_turns)
    sft_data = [f"data={lay.train}", f"sft.limit={int(cfg.n_train)}"]
    if augment or canonical:  # mirrored / canonical copies of the demonstrations, each verified
        aug_dir = lay.data / ("train-canon" if canonical and not augment else
                              "train-aug-canon" if canonical else "train-aug")
        if canonical and canonical_x != DEFAULT_X:
            aug_dir = aug_dir.with_name(f"{aug_dir.name}-{canonical_x}")
        if canonical and canonical_turns != DEFAULT_TURNS:
            aug_dir = aug_dir.with_name(f"{aug_dir.name}-{canonical_turns}")
        sft_data = [f"data={aug_dir / 'train.jsonl'}", "sft.limit=null"]  # every mirror (sft=cpu alone keeps 60)
        if _augmented_ready(aug_dir, augment, int(cfg.n_train), canonical, canonical_x, canonical_turns):
            print(f"pipeline: data/{aug_dir.name} is built ({aug_dir / 'manifest.json'} matches); kept",
                  flush=True)
        else:
            data_steps.append(["augment", f"data={lay.train}", f"out={aug_dir}",
                               f"transforms=[{','.join(augment)}]",
                               *(["canonical=true", f"canonical_x={canonical_x}",
                                  f"canonical_turns={canonical_turns}"] if canonical else []),
                               f"limit={int(cfg.n_train)}"])
    data_steps += [lambda: _mix(lay.data / "eval"), lambda: _check_disjoint(disjoint)]
    stages = [Stage("data", data_steps)]

    figures = f"eval.figures={int(cfg.figures)}"
    threads = f"eval.threads={int(cfg.threads)}"

    held_out = bool(cfg.held_out)  # false: a lever screen, every row on the validation scenes only
    probe = lay.held_out_id if held_out else lay.val  # the scenes of the curve, guided rows and pass@k

    def rows(label: str, extra: list[str], *, val: bool = True) -> list[list[str]]:
        out = [["eval", *extra, f"scenes={lay.held_out}", f"out={lay.eval}", f"eval.label={label}", figures,
                threads]] if held_out else []
        if val:
            out.append(["eval", *extra, f"scenes={lay.val}", f"out={lay.eval_val}", f"eval.label={label}",
                        "eval.figures=0", threads])
        return out

    baseline_steps: list = []
    for policy in cfg.planners:
        baseline_steps += rows(str(policy), [f"policy={policy}"])
    stages.append(Stage("planners and heuristics", baseline_steps))

    model = [str(o) for o in cfg.model_overrides]
    llm = ["policy=llm", prompt, *model, f"engine={engine}", "eval.batch_size=50", "generation.batch_size=50"]
    adapters: dict[str, Path] = {}
    if cfg.base_row:
        stages.append(Stage("base model", rows("base", llm)))
    sft_dir, fd_dir, grpo_dir = lay.runs / "sft", lay.runs / "fd-sft", lay.runs / "grpo"
    epochs, branch = int(cfg.sft_epochs), int(cfg.fd_branch_epoch)
    if epochs <= 0:
        return stages, adapters
    if cfg.failure_driven and not 0 <= branch < epochs:
        raise UsageError(f"fd_branch_epoch={branch}: 0 (from scratch) or an epoch inside sft_epochs={epochs}")
    sft_common = ["sft", sft_data[0], f"sft={cfg.sft_preset}", prompt, f"sft.epochs={epochs}",
                  *sft_data[1:], *model, "resume=true", *map(str, cfg.sft_overrides)]
    keep = ([f"sft.checkpoint_keep={epochs - branch + 1}", "sft.save_frozen_cache=true"]
            if cfg.failure_driven and branch else [])
    init: list[str] = []
    if n_easy > 0:  # the curriculum: easy scenes first, then the train set from that adapter
        easy_dir = lay.runs / "sft-easy"
        stages.append(Stage("SFT on easy scenes", [[
            "sft", f"data={lay.data / 'train-easy' / 'train.jsonl'}", f"sft={cfg.sft_preset}", prompt,
            f"sft.epochs={int(cfg.curriculum_epochs)}", f"sft.limit={n_easy}", *model, "resume=true",
            *map(str, cfg.sft_overrides), f"out={easy_dir}"]]))
        init = [f"sft.init_adapter={easy_dir / 'adapter'}"]
    stages.append(Stage("LoRA SFT", [[*sft_common, f"out={sft_dir}", *keep, *init],
                                     *rows("sft", [*llm, f"model.adapter={sft_dir / 'adapter'}"])]))
    adapters["sft"] = sft_dir / "adapter"
    last = sft_dir / "adapter"
    if cfg.failure_driven:
        shared = [f"sft.branch_from={sft_dir}", f"sft.branch_epoch={branch}"] if branch else []
        stages.append(Stage("failure-driven SFT", [
            [*sft_common, f"out={fd_dir}", "sft.failure_notes=true",
             f"sft.notes_max_prompts={int(cfg.fd_note_prompts)}", f"sft.notes_every={int(cfg.fd_notes_every)}",
             # pairs keep every note beside its note-free copy: dropout has nothing to drop
             f"sft.notes_dropout={0.0 if cfg.fd_notes_pair else float(cfg.fd_notes_dropout)}",
             *(["sft.notes_pair=true"] if cfg.fd_notes_pair else []),
             *([] if cfg.fd_notes_feasible else ["sft.notes_feasible=false"]), *shared],
            *rows("fd-sft", [*llm, f"model.adapter={fd_dir / 'adapter'}"])]))
        adapters["fd-sft"] = fd_dir / "adapter"
        last = fd_dir / "adapter"
    steps = int(cfg.grpo_steps)
    if steps > 0:
        every = max(int(cfg.grpo_eval_every), 0)
        checkpoints = ([f"grpo.checkpoint_every={every}", f"grpo.checkpoint_keep={steps // every + 1}"]
                       if every else [])
        curve: list = []
        for step in held_out_curve(cfg):
            target = lay.curve_adapters / f"step-{step:04d}"
            curve.append(lambda s=step, t=target: _export_checkpoint(grpo_dir, last, s, t))
            curve.append(["eval", *llm, f"model.adapter={target}", f"scenes={lay.held_out_id}",
                          f"out={lay.eval_curve}", f"eval.label=grpo@{step}",
                          f"eval.limit={int(cfg.curve_scenes)}", "eval.figures=0", threads])
        stages.append(Stage("GRPO", [
            ["grpo", f"data={lay.train}", f"adapter={last}", f"out={grpo_dir}", f"grpo={cfg.grpo_preset}",
             prompt, *model, f"engine={engine}", f"grpo.steps={steps}", "resume=true", *checkpoints,
             *map(str, cfg.grpo_overrides)],
            *curve, *rows("grpo", [*llm, f"model.adapter={grpo_dir / 'adapter'}"])]))
        adapters["grpo"] = grpo_dir / "adapter"
    guided = [label for label in cfg.guided_rows if label in adapters]
    unknown = [label for label in cfg.guided_rows if label not in adapters]
    if unknown:
        raise UsageError(f"guided_rows={list(cfg.guided_rows)}: {unknown} not among this recipe's rows "
                         f"({', '.join(adapters)})")
    if guided:
        stages.append(Stage("guided decoding", [
            ["eval", *llm, f"model.adapter={adapters[label]}", "decoding=guided",
             f"decoding.budget={int(cfg.guided_budget)}", f"scenes={probe}",
             f"out={lay.eval if held_out else lay.eval_val}",
             f"eval.label={label}+guided", f"eval.limit={int(cfg.guided_scenes)}", "eval.figures=0", threads]
            for label in guided]))
    if int(cfg.pass_at_k_n) > 0:
        ks = [str(int(k)) for k in cfg.pass_at_k_k]
        passk = []
        for label, adapter in adapters.items():
            if label not in cfg.pass_at_k_rows:
                continue
            passk.append(["python", "-m", "narrowpass.eval.pass_at_k", "--adapter", str(adapter),
                          "--scenes", str(probe), "--n", str(int(cfg.pass_at_k_n)), "--k", *ks,
                          "--temperature", str(float(cfg.pass_at_k_temperature)),
                          "--limit", str(int(cfg.pass_at_k_scenes)), "--threads", str(int(cfg.threads)),
                          "--engine", engine, "--out", str(lay.passk / f"{label}.json"),
                          *(["--set", *model] if model else [])])
        stages.append(Stage("pass@k", passk))
    return stages, adapters


def held_out_curve(cfg) -> list[int]:
    """The GRPO steps with a held-out curve point (none in a lever screen, ``held_out=false``)."""
    return list(curve_steps(cfg)) if cfg.held_out else []


def _export_checkpoint(run: Path, template: Path, step: int, target: Path) -> None:
    from trainer.adapter_export import checkpoint_adapter

    checkpoint = run / "checkpoints" / f"step-{step:08d}"
    if (target / "adapter_model.safetensors").is_file():
        return
    if not checkpoint.is_dir():
        raise UsageError(f"{checkpoint}: missing; the GRPO run keeps a checkpoint every grpo_eval_every "
                         "steps (grpo.checkpoint_every, grpo.checkpoint_keep)")
    checkpoint_adapter(checkpoint, template, target)
    print(f"pipeline: GRPO step {step} -> {target}", flush=True)


def run_step(argv: list[str]) -> None:
    """A step as its own process: ``narrowpass ...``, or ``python -m ...`` (pass@k)."""
    run_subprocess(argv)


def cmd_pipeline(overrides) -> Path:
    """The learning recipe: data, planners, base, SFT, failure-driven SFT, GRPO, pass@k, report."""
    from omegaconf import OmegaConf

    from narrowpass.compose import compose
    from narrowpass.eval.learning import write_report

    cfg = compose("pipeline_cmd", overrides)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    stages, adapters = pipeline_stages(cfg)
    plain = OmegaConf.to_container(cfg, resolve=True)
    (out / "pipeline_config.json").write_text(json.dumps(plain, indent=1) + "\n")
    log = StageLog(out / "stages.json")

    def report(writing: tuple[str, ...] = ()) -> None:
        path = write_report(out, plain, [s.name for s in stages], held_out_curve(cfg), writing=writing)
        if cfg.report_copy:
            copy = Path(str(cfg.report_copy))
            copy.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, copy)

    if cfg.ship_to:
        def ship_best() -> None:
            from narrowpass.eval.ship import ship

            report(writing=("ship",))  # the card's table: this stage is the one writing it
            learning = json.loads((out / "learning.json").read_text())
            command = "narrowpass pipeline " + " ".join(overrides)
            table = (out / "table.md").read_text()
            ship(learning, adapters, Path(str(cfg.ship_to)), table, command)

        stages.append(Stage("ship", [ship_best]))
    seconds = run_stages(stages, log, run_step, job="pipeline", after_stage=report)
    report()
    print(f"\npipeline: this run {seconds / 60:.1f} min; report {out / 'learning.json'}, "
          f"table {out / 'table.md'}, figure {out / 'learning.png'}")
    print((out / "table.md").read_text())
    return out / "learning.json"
