"""LoRA SFT of the planner policy, plain or failure-driven (the paper's Level 1).

A frozen base model (``model`` group, as in ``eval``) gets LoRA adapters (peft) on the
attention and MLP projections; only they train, with a completion-only loss
(:mod:`trainer.sft_data`). Training runs under Accelerate: one process on the CPU or one
GPU, or ``accelerate launch`` for data parallel on several GPUs (each process takes its
slice of every global batch). :class:`SFTTrainer` holds the run; the Accelerator, AdamW
and its schedule, clipping, checkpoints and run files are :mod:`trainer.engine`'s, shared
with GRPO, so that both trainers resume and log the same way.

Failure-driven mode (``sft.failure_notes=true``): after each epoch (or every
``sft.notes_every``-th) the current model
answers the training prompts (greedy, batched, :func:`lmpolicy.generation.generate_detailed`),
the shared scorer (:mod:`lmpolicy.answer_scoring`) parses, densifies and verifies the answers,
and each example's note for the next epoch becomes :meth:`ScoredAnswer.note`: the first
failing waypoint and violation, the parse reason, or "feasible". Notes, answers and the
per-epoch statistics (parse %, success %, violation mix) are written to ``out/notes/``.

Determinism: everything is seeded (``sft.seed``); the data order of epoch e is a
permutation drawn from ``(seed, e)``; checkpoints (:mod:`trainer.checkpoint`) hold the
LoRA weights, optimizer, scheduler, all RNG states, the notes and the position, so
``resume=true`` after a kill reproduces the uninterrupted run's adapter.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geomjax.violations import VIOLATION_NAMES
from lmpolicy.adapter_card import write_card
from lmpolicy.engines import EngineConfig, VLLMEngine, resolve_engine
from lmpolicy.lora import add_lora
from trainer import checkpoint as ckpt
from trainer.engine import TrainingEngine, epoch_order, freeze_base, plain
from trainer.sft_config import SFTConfig, SFTError, resolve_mixed_precision
from trainer.sft_data import (
    Example,
    build_examples,
    collate,
    completion_loss_sum,
    load_demos,
    structure_weights,
)

LOG_COLUMNS = ("epoch", "loss", "lr", "grad_norm", "tokens", "completion_tokens",
               "tokens_per_s", "seconds")
NOTE_KINDS = ("feasible", "unparsed", *VIOLATION_NAMES, "no_plan")


def load_init_adapter(model: Any, sc: SFTConfig) -> None:
    """Start the fresh LoRA from ``sft.init_adapter`` (e.g. failure-driven SFT continuing a
    plain SFT adapter): its weights, checked to have this run's shape (r, targets, layers)."""
    from peft import set_peft_model_state_dict
    from safetensors.torch import load_file

    folder = Path(str(sc.init_adapter)).expanduser()
    weights_file, config_file = folder / "adapter_model.safetensors", folder / "adapter_config.json"
    if not weights_file.is_file() or not config_file.is_file():
        raise SFTError(f"sft.init_adapter={folder}: not a LoRA adapter folder "
                       "(adapter_config.json and adapter_model.safetensors)")
    try:
        saved = json.loads(config_file.read_text())
    except ValueError as err:
        raise SFTError(f"sft.init_adapter={folder}: adapter_config.json is not JSON ({err})") from None
    mine = model.peft_config["default"]
    for key, want in (("r", mine.r), ("target_modules", set(mine.target_modules)),
                      ("layers_to_transform", mine.layers_to_transform)):
        got = saved.get(key)
        got = set(got) if key == "target_modules" and got is not None else got
        if got != want:
            raise SFTError(f"sft.init_adapter={folder}: its {key} is {got}, this run's is {want} "
                           "(set sft.lora_r / target_modules / lora_layers as it was trained)")
    result = set_peft_model_state_dict(model, load_file(str(weights_file)))
    missing = [k for k in getattr(result, "missing_keys", []) if "lora_" in k]
    if missing or getattr(result, "unexpected_keys", []):
        raise SFTError(f"sft.init_adapter={folder}: its weights do not match this model "
                       f"(missing {missing[:2]}, unexpected {list(result.unexpected_keys)[:2]})")


FROZEN_CACHE_FILE = "frozen_cache.safetensors"  # sft.save_frozen_cache: a branch of the run reuses it

# What fixes a run's shapes, data order and learning-rate schedule: a branch must agree on all.
BRANCH_FIELDS = ("lora_r", "lora_alpha", "lora_dropout", "target_modules", "lora_layers", "lr", "betas",
                 "weight_decay", "schedule", "warmup_steps", "warmup_ratio", "batch_size", "grad_accum",
                 "epochs", "max_steps", "max_length", "limit", "seed")


def branch_checkpoint(sc: SFTConfig, total_steps: int) -> Path:
    """The checkpoint of run ``sft.branch_from`` at the start of epoch ``sft.branch_epoch``.

    Branching lets failure-driven SFT share the first epochs of a plain run (trained once)
    and take over at an epoch boundary with the same optimizer state, schedule and data
    order: the two rows differ only in what the notes change. Refused, naming the field,
    when the runs' shapes, data order or schedule differ.
    """
    run = Path(str(sc.branch_from)).expanduser()
    root = run / "checkpoints"
    if not root.is_dir():
        raise SFTError(f"sft.branch_from={run}: no checkpoints/ folder (an `narrowpass sft` run's out=)")
    found: dict[int, tuple[Path, dict]] = {}
    for path in sorted(root.glob("step-*")):
        marker = path / ckpt.MARKER
        if not marker.is_file():
            continue
        state = json.loads(marker.read_text())
        if int(state.get("window", -1)) == 0:
            found[int(state["epoch"])] = (path, state)
    if sc.branch_epoch not in found:
        raise SFTError(f"sft.branch_from={run}: no checkpoint at the start of epoch {sc.branch_epoch} "
                       f"(it has epochs {sorted(found)}; run it with sft.checkpoint_keep >= "
                       "its epochs - branch_epoch + 1)")
    path, state = found[int(sc.branch_epoch)]
    theirs = dict(state.get("sft") or {})
    mine = asdict(sc)
    for key in BRANCH_FIELDS:
        a, b = theirs.get(key), mine[key]
        if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
            a, b = list(a or []), list(b or [])
        if a != b:
            raise SFTError(f"sft.branch_from={run}: its sft.{key} is {theirs.get(key)!r}, this run's "
                           f"{mine[key]!r} (a branch keeps the shapes, data order and schedule)")
    if int(state.get("total_steps", -1)) != int(total_steps):
        raise SFTError(f"sft.branch_from={run}: it runs {state.get('total_steps')} steps, this run "
                       f"{total_steps} (the same data file and sft.limit?)")
    return path


def epoch_notes(notes: Sequence[str | None], seed: int, epoch: int, dropout: float) -> list[str | None]:
    """The notes epoch ``epoch`` trains with: each dropped with probability ``dropout``, drawn
    from (seed, epoch) alone (so a resumed run draws the same).

    Notes go to the prompts the model failed on, and at this scale those are mostly the
    longer answers (a 3-opening scene answered with 6 rows): trained only with a note in
    front, the long answer becomes tied to the note, which evaluation never shows. A noted
    example that also trains without its note keeps the answer tied to the scene.
    """
    if dropout <= 0:
        return list(notes)
    draws = np.random.default_rng([int(seed), int(epoch), 0x6E6F7465]).random(len(notes))
    return [None if note is not None and draw < dropout else note for note, draw in zip(notes, draws, strict=True)]


def paired_batch(micro: Sequence[int], examples: Sequence[Example],
                 noted: Mapping[int, Example]) -> list[Example]:
    """A micro-batch of note-free examples, each followed by its noted copy where it has one.

    ``sft.notes_pair``: the note shows the model its own failure, the copy beside it shows the
    same answer after the prompt evaluation will show. Pairing inside the micro-batch adds
    sequences, never optimizer steps, so the schedule (and a branch's) is plain SFT's.
    """
    batch: list[Example] = []
    for i in micro:
        batch.append(examples[i])
        copy = noted.get(examples[i].index)
        if copy is not None:
            batch.append(copy)
    return batch


def epoch_windows(n: int, sc: SFTConfig, epoch: int, world: int, rank: int) -> list[list[list[int]]]:
    """This process's micro-batches of an epoch, grouped into optimizer steps.

    Global batches of ``batch_size x world`` examples in the epoch's order; process
    ``rank`` takes its slice of each (with several processes the order wraps around to
    fill the last one, as DistributedSampler does).
    """
    order = epoch_order(n, sc.seed, epoch).tolist()
    per_global = sc.batch_size * world
    if world > 1 and len(order) % per_global:
        order += order[:per_global - len(order) % per_global]
    micro = [order[i + rank * sc.batch_size: i + (rank + 1) * sc.batch_size]
             for i in range(0, len(order), per_global)]
    micro = [m for m in micro if m]
    return [micro[i:i + sc.grad_accum] for i in range(0, len(micro), sc.grad_accum)]


# ------------------------------------------------------------------------------------
# failure notes


@dataclass
class NoteRefresh:
    """One refresh: the new notes, one record per re-answered prompt, and the statistics."""

    notes: list[str | None]
    records: list[dict] = field(default_factory=list)
    stats: dict = field(default_factory=dict)


def refresh_notes(loaded: Any, prompts: Any, scorer: Any, demos: Sequence[Any],
                  notes: Sequence[str | None], indices: Sequence[int],
                  gen_cfg: Mapping[str, Any] | None, *, batch_size: int = 8,
                  autocast: Any = None, progress: bool = False, engine: Any = None,
                  feasible_note: bool = True) -> NoteRefresh:
    """The current model answers prompts ``indices`` (each with its current note); the
    shared scorer turns every answer into the note it trains with next. ``engine``: a vLLM
    engine already serving the current weights answers instead of ``generate``.
    ``feasible_note=False``: a feasible answer leaves its prompt without a note."""
    from contextlib import nullcontext

    from lmpolicy.generation import generate_detailed
    from lmpolicy.model_config import GenerationConfig

    start = time.perf_counter()
    gen = replace(GenerationConfig.from_cfg(gen_cfg), batch_size=batch_size)
    msgs = [prompts.messages(demos[i].scene, notes[i]) for i in indices]
    rows = [prompts.expected_rows(demos[i].scene) for i in indices]
    model = loaded.model
    was_training = model.training
    model.eval()
    try:
        with autocast if autocast is not None else nullcontext():
            outs = generate_detailed(loaded, msgs, gen, 1, expected_rows=rows, progress=progress,
                                     engine=engine)
    finally:
        model.train(was_training)
    gen_s = time.perf_counter() - start
    scored = scorer.score_text_groups([(demos[i].scene, [o[0].text]) for i, o in zip(indices, outs, strict=True)])
    new = list(notes)
    records, kinds, reasons = [], Counter(), Counter()
    for i, out, (ans,) in zip(indices, outs, scored, strict=True):
        note = ans.note(prompts) if (feasible_note or not ans.feasible) else None
        new[i] = note
        kind = "feasible" if ans.feasible else (ans.violation or "unparsed")
        kinds[kind] += 1
        if not ans.parse_ok and ans.parse_reason:
            reasons[ans.parse_reason] += 1
        records.append({"index": int(i), "scene_id": demos[i].id, "note": note,
                        "answer": out[0].text, "tokens": out[0].n_tokens,
                        "parse_ok": ans.parse_ok, "parse_reason": ans.parse_reason,
                        "violation": ans.violation, "feasible": ans.feasible,
                        "reward": ans.reward,
                        "first_fail_waypoint": (ans.verdict or {}).get("first_fail_waypoint")})
    n = len(indices)
    seconds = time.perf_counter() - start
    stats = {"n": n,
             "parse_pct": 100.0 * sum(r["parse_ok"] for r in records) / max(1, n),
             "success_pct": 100.0 * sum(r["feasible"] for r in records) / max(1, n),
             "reward_mean": float(np.mean([r["reward"] for r in records])) if records else 0.0,
             "mix": {k: kinds.get(k, 0) for k in NOTE_KINDS},
             "parse_reasons": dict(reasons),
             "seconds": round(seconds, 2), "generate_seconds": round(gen_s, 2),
             "seconds_per_100": round(100.0 * seconds / max(1, n), 2)}
    return NoteRefresh(notes=new, records=records, stats=stats)


def refresh_indices(n: int, cap: int | None, seed: int, epoch: int) -> list[int]:
    """Prompts re-answered after ``epoch``: all, or a seeded subset of ``cap`` (sorted)."""
    if cap is None or cap >= n:
        return list(range(n))
    pick = np.random.default_rng([int(seed), int(epoch), 7]).choice(n, size=cap, replace=False)
    return sorted(int(i) for i in pick)


# ------------------------------------------------------------------------------------
# the training run


@dataclass
class SFTResult:
    out: Path
    adapter: Path | None
    step: int
    finished: bool
    summary: dict


class SFTTrainer:
    """One SFT run: the LoRA model, its data and notes, and the engine that trains them.

    The same shape as :class:`trainer.grpo.GRPOTrainer`: the constructor checks the config
    and builds model, data and optimizer (errors name the setting before a long run
    starts); :meth:`run` resumes (``resume=true``) or branches (``sft.branch_from``),
    trains to ``sft.epochs`` / ``sft.max_steps`` and writes the adapter. ``scorer``
    overrides the one built from the config; ``loaded`` is a preloaded base model (a
    LoadedModel without adapter).
    """

    def __init__(self, cfg: Mapping[str, Any], *, scorer: Any = None, loaded: Any = None) -> None:
        from lmpolicy.loading import load_model
        from lmpolicy.model_config import ModelConfig, resolve_device
        from lmpolicy.prompts import PromptBuilder

        self.cfg = cfg = plain(cfg)
        self.sc = sc = SFTConfig.from_cfg(cfg.get("sft"))
        if sc.threads:
            torch.set_num_threads(sc.threads)
        if not cfg.get("data"):
            raise SFTError("data=FILE.jsonl: required (the demos' train.jsonl)")
        self.out = out = Path(str(cfg.get("out") or "runs/sft"))
        model_cfg = ModelConfig.from_cfg(cfg.get("model"))
        if model_cfg.adapter:
            raise SFTError("model.adapter: SFT trains fresh adapters on the base model; leave it null")
        if sc.base_dtype not in (None, "auto"):  # the frozen base's storage; LoRA weights stay float32 (peft)
            model_cfg = replace(model_cfg, dtype=sc.base_dtype)  # auto / null: model.dtype (auto: the hardware's)

        device_name = model_cfg.device
        self.engine = engine = TrainingEngine(
            out, cpu=(device_name == "cpu" or (device_name == "auto" and not torch.cuda.is_available())),
            mixed_precision=resolve_mixed_precision(sc.mixed_precision, resolve_device(device_name)),
            seed=sc.seed)
        self.accelerator = accelerator = engine.accelerator
        self.device = device = engine.device
        self.world, self.rank = accelerator.num_processes, accelerator.process_index

        if loaded is None:
            loaded = load_model(replace(model_cfg, device=str(device)))
        self.loaded = loaded
        self.tokenizer = tokenizer = loaded.tokenizer
        base = loaded.model
        freeze_base(base, sc.gradient_checkpointing)
        model = add_lora(base, sc)
        if sc.init_adapter:
            load_init_adapter(model, sc)
        model.train()
        self.prompts = prompts = PromptBuilder(cfg.get("prompt"))
        self.demos = demos = load_demos(cfg["data"], prompts, sc.limit)
        self.notes: list[str | None] = [None] * len(demos)
        if sc.failure_notes and scorer is None:
            from lmpolicy.answer_scoring import scorer_from_cfg

            scorer = scorer_from_cfg(cfg)
        self.scorer = scorer

        params = [p for p in model.parameters() if p.requires_grad]
        self.examples, self.dropped = build_examples(tokenizer, prompts, demos, self.notes, sc.max_length,
                                                     sc.on_truncate)
        if not self.examples:
            raise SFTError(f"every example is longer than sft.max_length={sc.max_length}")
        steps_per_epoch = len(epoch_windows(len(self.examples), sc, 0, self.world, self.rank))
        total = steps_per_epoch * sc.epochs
        if sc.max_steps is not None:
            total = min(total, sc.max_steps)
        self.total = total
        self.model = engine.prepare(model, params, sc, total)
        self.params = engine.params
        self.unwrapped = accelerator.unwrap_model(self.model)

        self.step, self.epoch, self.window = 0, 0, 0
        self.history: list[dict] = []
        self.dropped_by_epoch: dict[str, list[int]] = {"0": self.dropped}
        self.branched = False
        self.log: Any = None
        self.prefix: Any = None
        self._engines: list[Any] = []  # the notes' vLLM engine: started at the first refresh

    def build(self) -> tuple[list[Example], list[int]]:
        """The examples an epoch is ordered over (with the notes; note-free with
        ``sft.notes_pair``, whose noted copies :meth:`noted_copies` adds), and those dropped."""
        sc = self.sc
        notes = [None] * len(self.demos) if sc.notes_pair else self.notes
        return build_examples(self.tokenizer, self.prompts, self.demos, notes, sc.max_length, sc.on_truncate)

    def noted_copies(self) -> dict[int, Example]:
        """``sft.notes_pair``: the noted example of each demo that has a note, by demo index."""
        if not (self.sc.failure_notes and self.sc.notes_pair) or not any(n is not None for n in self.notes):
            return {}
        noted, _ = build_examples(self.tokenizer, self.prompts, self.demos, self.notes,
                                  self.sc.max_length, "drop")
        return {e.index: e for e in noted if self.notes[e.index] is not None}

    # -- checkpoints -----------------------------------------------------------------

    def restore(self, path: Path) -> dict:
        """Weights, optimizer, scheduler and RNG from checkpoint ``path``; its state."""
        state = self.engine.load_checkpoint(path, self.unwrapped, SFTError(
            "resume: the checkpoint's LoRA parameters do not match this run's "
            "(different sft.lora_r / target_modules or model?)"))
        self.step, self.epoch, self.window = int(state["step"]), int(state["epoch"]), int(state["window"])
        self.notes = list(state["notes"])
        self.examples, self.dropped = self.build()
        return state

    def resume(self) -> Path | None:
        """Continue from the newest checkpoint (``resume=true``) or, in a fresh run with
        ``sft.branch_from``, from the other run's checkpoint at ``sft.branch_epoch``; the
        checkpoint continued from, or None."""
        sc = self.sc
        last = self.engine.latest_checkpoint() if self.cfg.get("resume") else None
        if last is not None:
            state = self.restore(last)
            self.history = list(state.get("notes_history", []))
            self.dropped_by_epoch = dict(state.get("dropped", self.dropped_by_epoch))
            self.accelerator.print(f"resumed from {last} (step {self.step}, epoch {self.epoch}, "
                                   f"window {self.window})")
        self.branched = last is None and bool(sc.branch_from)  # (a resumed branch has its own checkpoints)
        if self.branched:
            point = branch_checkpoint(sc, self.total)
            self.restore(point)
            self.accelerator.print(f"sft: branched from {point} (step {self.step}, epoch {self.epoch})")
            return point
        return last

    def save_checkpoint(self, next_epoch: int, next_window: int) -> Path | None:
        """Checkpoint the position (epoch, window) training goes on from."""
        state = {"epoch": next_epoch, "window": next_window, "notes": self.notes,
                 "notes_history": self.history, "dropped": self.dropped_by_epoch, "total_steps": self.total,
                 "sft": asdict(self.sc)}
        return self.engine.save_checkpoint(self.step, self.unwrapped, state, self.sc.checkpoint_keep)

    # -- failure notes ---------------------------------------------------------------

    def note_engine(self) -> Any:
        """The vLLM engine that answers the refresh prompts with the current weights (None: HF)."""
        if not self.uses_vllm:
            return None
        if self._engines:
            self._engines[0].serve(self.unwrapped, self.step)
        else:
            self._engines.append(VLLMEngine.for_model(self.gen_loaded, self.engine_cfg,
                                                      threads=torch.get_num_threads()))
        return self._engines[0]

    def refresh(self, after_epoch: int) -> list:
        """Re-answer the refresh prompts with the current model; new notes, new examples.
        ``after_epoch`` -1: before training (a run that starts from sft.init_adapter)."""
        sc, accelerator, world = self.sc, self.accelerator, self.world
        # before training (-1) draws its own subset: the stream of epoch 10**6
        idx = refresh_indices(len(self.demos), sc.notes_max_prompts, sc.seed,
                              after_epoch if after_epoch >= 0 else 10**6)
        mine = idx[self.rank::world]
        done = refresh_notes(self.gen_loaded, self.prompts, self.scorer, self.demos, self.notes, mine,
                             self.cfg.get("generation"), batch_size=sc.notes_batch_size,
                             engine=self.note_engine(),
                             autocast=accelerator.autocast() if self.notes_autocast else None,
                             feasible_note=sc.notes_feasible)
        records = _gather(accelerator, done.records)
        for r in records:
            self.notes[r["index"]] = r["note"]
        stats = _stats_of(records, done.stats, world)
        stats.update({"epoch": after_epoch, "step": self.step})
        self.history.append(stats)
        if self.engine.main:
            ndir = self.out / "notes"
            ndir.mkdir(parents=True, exist_ok=True)
            name = f"epoch-{after_epoch:03d}.jsonl" if after_epoch >= 0 else "initial.jsonl"
            with (ndir / name).open("w") as handle:
                for r in sorted(records, key=lambda r: r["index"]):
                    handle.write(json.dumps(r) + "\n")
            (ndir / "stats.json").write_text(json.dumps(self.history, indent=1) + "\n")
            self.log.scalars(self.step, {"parse_pct": stats["parse_pct"], "success_pct": stats["success_pct"],
                                         "seconds_per_100": stats["seconds_per_100"]}, "notes/")
            when = "before training" if after_epoch < 0 else f"after epoch {after_epoch}"
            accelerator.print(f"notes {when}: parse {stats['parse_pct']:.0f}%, "
                              f"success {stats['success_pct']:.0f}%, mix {stats['mix']} "
                              f"({stats['seconds']:.0f} s)")
        new_examples, self.dropped = self.build()
        self.dropped_by_epoch[str(after_epoch + 1)] = self.dropped
        return new_examples

    # -- one optimizer step ----------------------------------------------------------

    def optimizer_step(self, batches: Sequence[Sequence[Example]]) -> dict[str, float]:
        """Backward over one window's micro-batches, each weighted by the window's label
        count (so the gradient is the window's token-mean loss), then one clipped step."""
        accelerator, world = self.accelerator, self.world
        n_labels = sum(sum(len(e.completion_ids) for e in b) for b in batches)
        loss_sum = 0.0
        for k, batch in enumerate(batches):
            sync = k == len(batches) - 1
            ctx = accelerator.no_sync(self.model) if (world > 1 and not sync) else _null()
            with ctx:
                with accelerator.autocast():
                    nll = batch_nll(self.model, batch, self.pad, self.device, self.token_weights, self.prefix)
                accelerator.backward(nll / max(1, n_labels))
            loss_sum += float(nll.detach())
        lr = self.engine.lr
        grad_norm = self.engine.clip_and_step(self.sc.max_grad_norm)
        return {"loss_sum": loss_sum, "n_labels": n_labels, "lr": lr, "grad_norm": grad_norm}

    # -- the loop --------------------------------------------------------------------

    def _open_run(self) -> None:
        """Run files, precision report, the notes' generation model and the frozen-layer cache."""
        from lmpolicy.loading import LoadedModel
        from lmpolicy.precision import announce
        from lmpolicy.precision import report as precision_report

        sc, accelerator, engine, loaded = self.sc, self.accelerator, self.engine, self.loaded
        device = self.device
        self.log = engine.open_log(LOG_COLUMNS, resume_step=self.step)
        # Generation under CPU bf16 autocast re-casts the fp32 weights at every decoded token:
        # with the LoRA model on 2 threads it was 1.8x slower than plain fp32 (22 s vs 12 s for
        # 4 answers; the sft.notes_autocast help), so on the CPU the notes come from the weights as
        # stored (bf16 where bf16 is fast: lmpolicy.precision decides sft.base_dtype=auto).
        self.notes_autocast = sc.notes_autocast is True or (sc.notes_autocast == "auto" and device.type != "cpu")
        precision = precision_report(device, base_dtype=loaded.dtype, lora_dtype="float32",
                                     mixed_precision=accelerator.mixed_precision,
                                     notes_dtype=(accelerator.mixed_precision if self.notes_autocast
                                                  and accelerator.mixed_precision != "no" else loaded.dtype))
        if engine.main:
            announce("sft", precision)
        engine.write_config(self.cfg, precision)
        self.precision = precision
        self.bar = engine.progress(sc.progress, total=self.total, initial=self.step, desc="sft")
        self.pad = self.tokenizer.pad_token_id
        self.token_weights = structure_weights(self.tokenizer, sc.structure_weight)
        self.gen_loaded = LoadedModel(model=self.unwrapped, tokenizer=self.tokenizer, device=device,
                                      dtype=loaded.dtype, source=loaded.source, path=loaded.path)
        self.engine_cfg = EngineConfig.from_cfg(self.cfg.get("engine"))
        self.uses_vllm = resolve_engine(self.engine_cfg, device) == "vllm"  # engine=vllm without vLLM fails here

        if sc.lora_layers is not None and sc.frozen_cache and self.world == 1:
            from lmpolicy.frozen_prefix import FrozenPrefix, num_layers

            first = num_layers(self.unwrapped) - min(sc.lora_layers, num_layers(self.unwrapped))
            if first > 0:
                self.prefix = FrozenPrefix(self.unwrapped, first)
                if sc.branch_from:  # the trunk's states of the same sequences (sft.save_frozen_cache)
                    reused = self.prefix.load(Path(str(sc.branch_from)).expanduser() / FROZEN_CACHE_FILE)
                    if reused and engine.main:
                        accelerator.print(f"sft: {reused} frozen-layer states reused from {sc.branch_from}")

    def run(self, *, stop_after: int | None = None) -> SFTResult:
        """Train to ``sft.epochs`` / ``sft.max_steps`` (``stop_after``: stop, checkpointing,
        after that many optimizer steps in this call: the tests' simulated kill)."""
        sc, accelerator, world, out = self.sc, self.accelerator, self.world, self.out
        self.resume()
        self._open_run()
        main, bar, prefix = self.engine.main, self.bar, self.prefix
        if sc.init_adapter and sc.failure_notes and self.step == 0 and self.epoch == 0 and self.window == 0 \
                and not self.history:
            self.examples = self.refresh(-1)  # the starting model's own failures are the first notes
        if self.branched and sc.failure_notes:
            self.examples = self.refresh(self.epoch - 1)  # the branch point's own failures are the first notes
        steps_this_call = 0
        finished = True
        while self.epoch < sc.epochs and (sc.max_steps is None or self.step < sc.max_steps):
            epoch = self.epoch
            if sc.failure_notes and sc.notes_dropout > 0:  # this epoch's notes, some dropped
                self.examples, _ = build_examples(self.tokenizer, self.prompts, self.demos,
                                                  epoch_notes(self.notes, sc.seed, epoch, sc.notes_dropout),
                                                  sc.max_length, sc.on_truncate)
            examples = self.examples
            noted = self.noted_copies()
            windows = epoch_windows(len(examples), sc, epoch, world, self.rank)
            if prefix is not None:  # the frozen layers' states of this epoch's sequences, once
                t_cache, before = time.perf_counter(), prefix.computed
                with accelerator.autocast():
                    prefix.prepare([e.input_ids for e in [*examples, *noted.values()]])
                if prefix.computed > before and main:
                    accelerator.print(f"sft: frozen layers 0-{prefix.first - 1} cached for "
                                      f"{prefix.computed - before} sequences "
                                      f"({time.perf_counter() - t_cache:.1f} s)")
            while self.window < len(windows):
                if sc.max_steps is not None and self.step >= sc.max_steps:
                    break
                t0 = time.perf_counter()
                batches = [paired_batch(micro, examples, noted) for micro in windows[self.window]]
                done = self.optimizer_step(batches)
                n_labels, loss = done["n_labels"], done["loss_sum"] / max(1, done["n_labels"])
                self.step += 1
                steps_this_call += 1
                self.window += 1
                seconds = time.perf_counter() - t0
                tokens = sum(len(e) for b in batches for e in b)
                if main and (self.step % sc.log_every == 0 or self.window == len(windows)):
                    self.log.log(self.step, {"epoch": epoch, "loss": loss, "lr": done["lr"],
                                             "grad_norm": done["grad_norm"], "tokens": tokens * world,
                                             "completion_tokens": n_labels * world,
                                             "tokens_per_s": tokens * world / seconds, "seconds": seconds})
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.3f}", epoch=epoch)
                end_of_epoch = self.window == len(windows)
                stopping = stop_after is not None and steps_this_call >= stop_after
                if not end_of_epoch and (stopping or (sc.checkpoint_every and self.step % sc.checkpoint_every == 0)
                                         or (sc.max_steps is not None and self.step >= sc.max_steps)):
                    self.save_checkpoint(epoch, self.window)
                if stopping and not end_of_epoch:
                    finished = False
                    break
            if not finished:
                break
            if self.window < len(windows):  # max_steps reached mid-epoch
                break
            # end of epoch: refresh the notes (failure-driven; every notes_every-th epoch), then checkpoint
            last = epoch == sc.epochs - 1
            due = (epoch + 1) % sc.notes_every == 0
            if sc.failure_notes and ((due and not last) or (last and sc.notes_final)) \
                    and (sc.max_steps is None or self.step < sc.max_steps or sc.notes_final):
                self.examples = self.refresh(epoch)
            self.epoch += 1
            self.window = 0
            stopping = stop_after is not None and steps_this_call >= stop_after
            self.save_checkpoint(self.epoch, 0)
            if stopping and self.epoch < sc.epochs:
                finished = False
                break
        bar.close()
        adapter = None
        if finished:
            adapter = out / "adapter"
            if main:
                self.unwrapped.save_pretrained(str(adapter), safe_serialization=True)
                write_card(adapter, self.cfg, trained_by="sft", precision=self.precision)
                if prefix is not None and sc.save_frozen_cache:
                    prefix.save(out / FROZEN_CACHE_FILE)
        accelerator.wait_for_everyone()
        summary = {"step": self.step, "epochs": self.epoch, "finished": finished, "examples": len(self.demos),
                   "dropped": self.dropped_by_epoch, "notes": self.history,
                   "mixed_precision": accelerator.mixed_precision, "processes": world,
                   "trainable_params": sum(p.numel() for p in self.params)}
        if main:
            self.log.close()
        self.engine.write_summary(summary)
        return SFTResult(out=out, adapter=adapter, step=self.step, finished=finished, summary=summary)


def train(cfg: Mapping[str, Any], *, scorer: Any = None, stop_after: int | None = None,
          loaded: Any = None) -> SFTResult:
    """Run SFT as the composed ``sft_cmd`` config says (data, out, resume, sft, model ...).

    ``stop_after`` stops (checkpointing) after that many optimizer steps in this call:
    the tests' simulated kill. ``scorer`` overrides the one built from the config;
    ``loaded`` a preloaded base model (a LoadedModel without adapter).
    """
    return SFTTrainer(cfg, scorer=scorer, loaded=loaded).run(stop_after=stop_after)


def batch_nll(model: Any, batch: Sequence[Example], pad: int, device: Any,
              token_weights: Any = None, prefix: Any = None) -> torch.Tensor:
    """Summed completion NLL of one micro-batch.

    Logits are computed only from the last prompt position on (``logits_to_keep``): the
    prompt's own next-token logits are never in the loss, and over a 49k vocabulary they
    are a fifth of the forward pass. With ``prefix`` (a :class:`FrozenPrefix`) the frozen
    layers' cached states go in and only the adapted layers run.
    """
    inputs = {key: v.to(device) for key, v in collate(batch, pad).items()}
    start = min(len(e.prompt_ids) for e in batch) - 1  # first position that predicts a label
    keep = inputs["input_ids"].shape[1] - start
    if prefix is not None:
        embeds = prefix.embeds([e.input_ids for e in batch]).to(device)
        with prefix.top_only():
            logits = model(inputs_embeds=embeds, attention_mask=inputs["attention_mask"],
                           logits_to_keep=keep).logits
    else:
        logits = model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"],
                       logits_to_keep=keep).logits
    nll, _ = completion_loss_sum(logits, inputs["labels"][:, start:], token_weights)
    return nll


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _gather(accelerator: Any, records: list[dict]) -> list[dict]:
    if accelerator.num_processes == 1:
        return records
    from accelerate.utils import gather_object

    return list(gather_object(records))


def _stats_of(records: list[dict], local: dict, world: int) -> dict:
    if world == 1:
        return dict(local)
    n = len(records)
    kinds = Counter("feasible" if r["feasible"] else (r["violation"] or "unparsed") for r in records)
    return {**local, "n": n,
            "parse_pct": 100.0 * sum(r["parse_ok"] for r in records) / max(1, n),
            "success_pct": 100.0 * sum(r["feasible"] for r in records) / max(1, n),
            "reward_mean": float(np.mean([r["reward"] for r in records])) if records else 0.0,
            "mix": {k: kinds.get(k, 0) for k in NOTE_KINDS}}


__all__ = ["SFTResult", "SFTTrainer", "epoch_windows", "refresh_notes", "refresh_indices", "train",
           "Example"]
