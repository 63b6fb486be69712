"""The GRPO learner: the paper's Level 2, refining the SFT LoRA adapters with the verifier's reward.

One step (Algorithm 1 of the paper, with TRL's names for the knobs):

1. pick ``prompts_per_step`` training scenes: the scene order of epoch e is a permutation
   drawn from ``(seed, e)`` alone, and step s takes the next slice of it, so a step's
   prompts depend on (seed, step) only (resume needs nothing else);
2. build one :class:`~rollout_workers.types.RolloutTask` per scene with the prompt
   builder's messages and hand them to the rollout source (Ray workers or an in-process
   pool, :mod:`rollout_workers.pool`), which samples G completions each with the current
   adapter, scores them with the shared scorer and returns their sampling log-probs;
3. refuse groups sampled with an adapter older than ``max_version_lag`` versions;
4. group-relative advantages, per-token log-probs of the completion tokens (logits divided
   by the sampling temperature, as the workers do), the frozen reference's log-probs, and
   the clipped surrogate + beta * k3 KL, all from :mod:`trainer.grpo_algos`; the ratio's
   denominator is the learner's own log-prob before the update (the sampler's log-probs
   are only compared with it, ``sampler/logp_abs_diff``);
5. backward over micro-batches (weighted so that the sum is the loss over the whole
   batch), clip, AdamW step; ``num_iterations`` such updates on the same rollouts;
6. version += 1 and the new LoRA weights go to every worker (digests compared).

The logged loss carries no signal at ``num_iterations = 1`` although the gradient does:
the importance ratio is 1 in value, so the surrogate's value is an advantage-weighted
mean of ones: 0 for the per-token-mean aggregations (``grpo``, ``token_mean``: the mean
advantage, 0 by construction), and -mean_g A_g |Y_g| for ``sequence_sum`` (the
completions' lengths weigh in, so it is 0 only when they are equal). Its gradient is the
paper's mean_g A_g grad log p(Y_g) all the same. The full argument is in
:mod:`trainer.grpo_algos`. Watch reward and kl, not the loss.

Model: the frozen base (``model`` group) + the SFT adapter loaded trainable as
``default`` + the same folder loaded again, frozen, as ``ref``: one base model in memory,
and a policy equal to the SFT adapter has KL exactly 0 (``reference=base`` measures the KL
to the bare base model instead, with the adapter disabled). Only LoRA weights require
grad. The learner runs with every dropout off (LoRA dropout included): the workers sample
without dropout, and the ratio must compare the same function.

Determinism: a step's prompts and its rollout seed are functions of (seed, step); the
workers draw each task's completions from a stream of (rollout seed, task index)
(:mod:`lmpolicy.sampling`); checkpoints (:mod:`trainer.checkpoint`) hold the LoRA
weights, optimizer, scheduler, RNG states, step and adapter version. So ``resume=true``
after a kill ends with the adapter of an uninterrupted run. The Accelerator, optimizer,
clipping, checkpoints and run files are :mod:`trainer.engine`'s, shared with SFT.

The other parts of a run: :mod:`trainer.grpo_config` (the settings),
:mod:`trainer.grpo_inputs` (inputs checked before anything loads), :mod:`trainer.grpo_batch`
(rows, collation, log-probs, group statistics), :mod:`trainer.grpo_history` (history and
summary), :mod:`trainer.grpo_algos` (advantages, policy losses, KL: registries).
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

from lmpolicy.adapter_card import write_card
from rollout_workers.types import AdapterWeights, RolloutGroup, RolloutTask
from trainer.engine import TrainingEngine, epoch_order, freeze_base, plain
from trainer.grpo_algos import block_advantages, group_advantages, k3_kl, policy_loss
from trainer.grpo_batch import (
    VIOLATIONS,
    BlockCredit,
    Row,
    batch_rows,
    collate_rows,
    completion_logprobs,
    group_metrics,
    micro_weight,
    openings_passed_matrix,
    token_lines,
)
from trainer.grpo_config import GRPOError
from trainer.grpo_history import finite_or_none, read_history, run_summary, truncate_jsonl
from trainer.grpo_inputs import check_inputs, scoring_config

LOG_COLUMNS = ("version", "reward", "reward_std", "frac_reward_zero_std", "kl", "loss", "entropy",
               "clip_ratio/low_mean", "clip_ratio/high_mean", "ratio/mean", "sampler/logp_abs_diff",
               "rows/skipped", "grad_norm", "lr",
               "completions/mean_length", "completions/clipped_ratio", "parse_rate",
               "success_rate", *[f"violation/{v}" for v in VIOLATIONS], "groups_kept",
               "time/rollout", "time/generate", "time/score", "time/learn", "time/sync", "time/step",
               "guided/found", "success_rate/sampled", "time/guided")


def step_scene_indices(n_scenes: int, per_step: int, seed: int, step: int) -> list[int]:
    """The scenes of step ``step``: the next ``per_step`` of the epochs' permutations.

    Epoch e's order is :func:`trainer.engine.epoch_order` (a permutation from (seed, e), as
    SFT's epochs); the epochs are laid end to end and step s reads positions s * per_step
    onwards, so every scene is seen once per epoch and a step's scenes depend on (seed, step) alone.
    """
    out: list[int] = []
    for pos in range(step * per_step, (step + 1) * per_step):
        epoch, k = divmod(pos, n_scenes)
        out.append(int(epoch_order(n_scenes, seed, epoch)[k]))
    return out


def rollout_seed(seed: int, step: int) -> int:
    """The rollout seed of a step (the workers derive one stream per task from it)."""
    return int(np.random.SeedSequence([int(seed), int(step), 0x67727030]).generate_state(1)[0])


def check_versions(groups: Sequence[RolloutGroup], version: int, max_lag: int) -> int:
    """The largest version lag among ``groups``; GRPOError past ``max_lag``."""
    worst = 0
    for g in groups:
        lag = version - int(g.adapter_version)
        if lag < 0:
            raise GRPOError(f"group {g.index} (scene {g.scene_id}) claims adapter version "
                            f"{g.adapter_version}, newer than the learner's {version}")
        if lag > max_lag:
            raise GRPOError(f"group {g.index} (scene {g.scene_id}) was sampled with adapter version "
                            f"{g.adapter_version}, the learner is at version {version}: lag {lag} > "
                            f"grpo.max_version_lag={max_lag} (raise it to accept stale groups; the "
                            "importance ratio and clipping then correct them)")
        worst = max(worst, lag)
    return worst


def lora_weights(peft_model: Any, version: int, adapter_name: str = "default") -> AdapterWeights:
    """The adapter's LoRA tensors as float32 NumPy, by peft name (what workers load)."""
    from peft import get_peft_model_state_dict

    state = get_peft_model_state_dict(peft_model, adapter_name=adapter_name)
    return AdapterWeights(version=int(version),
                          tensors={k: v.detach().float().cpu().numpy().copy() for k, v in state.items()})


def _freeze_dropout(model: Any) -> None:
    """Train mode (gradient checkpointing acts) with every dropout an identity."""
    model.train()
    for module in model.modules():
        if isinstance(module, torch.nn.Dropout):
            module.eval()


# ------------------------------------------------------------------------------------
# the learner


@dataclass
class GRPOResult:
    out: Path
    adapter: Path | None
    step: int
    version: int
    finished: bool
    summary: dict
    history: list[dict] = field(default_factory=list)


class GRPOTrainer:
    """Base + trainable ``default`` adapter + frozen ``ref``, a :class:`TrainingEngine`, a rollout source.

    The same shape as :class:`trainer.sft.SFTTrainer`: the constructor checks the config
    and builds model and optimizer; ``run()`` is the loop with logging, checkpoints and
    the final adapter. In between, ``learn(groups)`` is one GRPO update on given groups
    (tests drive it with their own groups) and ``step()`` a whole step (prompts, rollout,
    learn, sync).
    """

    def __init__(self, cfg: Mapping[str, Any], *, source: Any = None, loaded: Any = None) -> None:
        from lmpolicy.loading import load_model
        from lmpolicy.model_config import resolve_device, resolve_dtype
        from lmpolicy.precision import PrecisionError
        from lmpolicy.precision import mixed_precision as precision_mixed
        from lmpolicy.prompts import PromptBuilder

        self.cfg = cfg = plain(cfg)
        inputs = check_inputs(cfg)
        self.gc = gc = inputs.grpo
        self.rc = inputs.rollout
        model_cfg = inputs.model
        self.sft_adapter = inputs.adapter
        self.scenes = inputs.scenes
        if gc.threads:
            torch.set_num_threads(gc.threads)
        self.out = Path(str(cfg.get("out") or "runs/grpo"))
        self.prompts = PromptBuilder(cfg.get("prompt"))
        self.scoring = scoring_config(cfg, gc)

        device = resolve_device(model_cfg.device)
        try:
            mixed = precision_mixed(gc.mixed_precision, device, "grpo.mixed_precision")
        except PrecisionError as exc:
            raise GRPOError(str(exc)) from None
        self.engine = TrainingEngine(self.out, cpu=device.type == "cpu", mixed_precision=mixed, seed=gc.seed)
        self.accelerator = self.engine.accelerator
        if self.accelerator.num_processes > 1:
            raise GRPOError("the GRPO learner runs in one process (one GPU or the CPU); "
                            "launch it without accelerate launch")
        self.device = self.engine.device

        if loaded is None:
            loaded = load_model(replace(model_cfg, device=str(self.device)))
        self.tokenizer = loaded.tokenizer
        self.model_cfg = replace(model_cfg, device=str(self.device))
        self._loaded = loaded
        from lmpolicy.precision import announce, report

        # Rollout workers resolve model.dtype=auto on their own node (and print it there);
        # on this machine it resolves as below.
        self.precision = report(self.device, model_dtype=loaded.dtype, mixed_precision=mixed,
                                rollout_dtype=resolve_dtype(model_cfg.dtype, torch.device("cpu"))
                                if self.rc.num_workers else loaded.dtype)
        announce("grpo", self.precision)
        base = loaded.model
        freeze_base(base, gc.gradient_checkpointing)
        self.peft = self._wrap(base)
        self.params = [p for p in self.peft.parameters() if p.requires_grad]
        self._trainable = {id(p) for p in self.params}
        if not self.params or any(".default." not in n for n, p in self.peft.named_parameters()
                                  if p.requires_grad):
            raise RuntimeError("GRPO: only the default adapter's LoRA weights may require grad")
        _freeze_dropout(self.peft)
        self.model = self.engine.prepare(self.peft, self.params, gc, gc.optimizer_steps)
        self.optimizer, self.scheduler = self.engine.optimizer, self.engine.scheduler
        self.step_index = 0
        self.version = 0
        self.source = source
        self._own_source = source is None
        self.last_groups: list[RolloutGroup] = []
        # True while the trainable adapter is bitwise the reference (an SFT start with
        # reference=sft, before the first update; a fresh LoRA with B = 0 and reference=base).
        self._at_reference = gc.reference == "sft" or gc.init == "fresh"

    # -- model ---------------------------------------------------------------------

    def _wrap(self, base: Any) -> Any:
        from peft import PeftModel

        gc = self.gc
        if gc.init == "fresh":
            from lmpolicy.lora import add_lora
            from trainer.sft_config import SFTConfig

            peft = add_lora(base, SFTConfig(lora_r=gc.lora_r, lora_alpha=gc.lora_alpha, lora_dropout=0.0,
                                            target_modules=tuple(gc.target_modules), seed=gc.seed))
        else:
            peft = PeftModel.from_pretrained(base, str(self.sft_adapter), adapter_name="default",
                                             is_trainable=True)
            if gc.reference == "sft":
                peft.load_adapter(str(self.sft_adapter), adapter_name="ref", is_trainable=False)
            peft.set_adapter("default")
        return peft

    def _restore_trainable(self) -> None:
        """After an adapter switch: exactly the default adapter's LoRA weights train, and
        every dropout is off again (peft's set_adapter puts the adapter's dropout back in
        train mode)."""
        for p in self.peft.parameters():
            p.requires_grad_(id(p) in self._trainable)
        _freeze_dropout(self.peft)

    def reference_logprobs(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Log-probs under the frozen reference (SFT adapter, or the base with the adapter off)."""
        with torch.no_grad():
            if self.gc.reference == "base":
                with self.peft.disable_adapter(), self.accelerator.autocast():
                    return completion_logprobs(self.model, batch, self.gc.temperature)[0].detach()
            self.peft.set_adapter("ref", inference_mode=True)
            try:
                with self.accelerator.autocast():
                    return completion_logprobs(self.model, batch, self.gc.temperature)[0].detach()
            finally:
                self.peft.set_adapter("default")
                self._restore_trainable()

    def policy_logprobs(self, rows: Sequence[Row]) -> list[list[float]]:
        """Current policy's per-token log-probs of ``rows`` (no grad; tests and checks)."""
        out = []
        with torch.no_grad():
            for k in range(0, len(rows), self.gc.micro_batch):
                chunk = rows[k:k + self.gc.micro_batch]
                batch = collate_rows(chunk, self.tokenizer.pad_token_id, self.device)
                with self.accelerator.autocast():
                    logp, _ = completion_logprobs(self.model, batch, self.gc.temperature)
                out += [logp[i, :len(r.completion_ids)].tolist() for i, r in enumerate(chunk)]
        return out

    def weights(self) -> AdapterWeights:
        return lora_weights(self.peft, self.version)

    # -- rollout source --------------------------------------------------------------

    def worker_spec(self) -> Any:
        """What every rollout worker rebuilds its model, sampler and scorer from.

        The in-process worker (``rollout.num_workers=0``) shares this process's device and
        torch threads; Ray workers take ``device: auto`` (no GPU is requested for them, so
        that is their CPU) and ``rollout.threads``.
        """
        from rollout_workers.worker import WorkerSpec

        gc, rc = self.gc, self.rc
        model = asdict(self.model_cfg)
        model["adapter"] = str(self.sft_adapter) if self.sft_adapter is not None else None
        local = rc.num_workers == 0
        model["device"] = str(self.device) if local else "auto"
        threads = (gc.threads or torch.get_num_threads()) if local else rc.threads
        lora = {"lora_r": gc.lora_r, "lora_alpha": gc.lora_alpha, "lora_dropout": 0.0,
                "target_modules": list(gc.target_modules), "seed": gc.seed}
        return WorkerSpec(model=model, lora=lora, temperature=gc.temperature, top_p=gc.top_p,
                          top_k=gc.top_k, max_new_tokens=gc.max_new_tokens, prefill=rc.prefill,
                          batch_size=rc.batch_size, scoring=self.scoring, threads=threads,
                          reward_fn=rc.reward_fn, progress_weight=rc.progress_weight,
                          guided={"budget": rc.guided_budget, "n": rc.guided_n, "beam": rc.guided_beam}
                          if rc.guided_budget else {},
                          compile_cache=self.compile_cache(),
                          engine=plain(self.cfg.get("engine") or {}))

    def compile_cache(self) -> str | None:
        """``runtime.compile_cache`` of the command, for the workers' scorers (None: off)."""
        runtime = self.cfg.get("runtime") or {}
        return runtime.get("compile_cache", "auto") if hasattr(runtime, "get") else "auto"

    def open_source(self) -> Any:
        """The rollout source the ``rollout`` and ``ray`` groups describe (unless given)."""
        if self.source is None:
            from rollout_workers.pool import make_rollout_pool

            # In process, the worker samples with this learner's model (one base in memory)
            shared = replace(self._loaded, model=self.peft) if self.rc.num_workers == 0 else None
            self.source = make_rollout_pool(self.worker_spec(), self.rc.num_workers,
                                            self.rc.cpus_per_worker, self.cfg.get("ray"),
                                            max_restarts=self.rc.max_restarts, shared=shared)
        return self.source

    def sync(self, *, check: bool = False) -> float:
        """Send the current weights to every worker (the pool checks each worker's digest;
        ``check`` asks every worker again here); seconds."""
        t0 = time.perf_counter()
        weights = self.weights()
        self.source.sync(weights)
        if check:
            expected = (self.version, weights.digest)
            bad = [tuple(d) for d in self.source.digests() if tuple(d) != expected]
            if bad:
                raise RuntimeError(f"GRPO sync: workers report {bad}, the learner has {expected}")
        return time.perf_counter() - t0

    def close(self) -> None:
        if self.source is not None and self._own_source:
            self.source.close()
            self.source = None

    # -- one step --------------------------------------------------------------------

    def tasks(self, step: int) -> list[RolloutTask]:
        idx = step_scene_indices(len(self.scenes), self.gc.prompts_per_step, self.gc.seed, step)
        out = []
        for k, i in enumerate(idx):
            scene = self.scenes[i]
            out.append(RolloutTask(index=k, scene=scene.model_dump(mode="json"),
                                   messages=self.prompts.messages(scene),
                                   expected_rows=self.prompts.expected_rows(scene)))
        return out

    def max_completion_length(self, tasks: Sequence[RolloutTask]) -> int:
        from lmpolicy.chat import max_new_tokens_for

        gen = {"max_new_tokens": self.gc.max_new_tokens}
        return max(max_new_tokens_for(self.tokenizer, t.expected_rows, gen) for t in tasks)

    def token_lines(self, ids: Sequence[int]) -> list[int]:
        """The answer line of each completion token (grpo.block_credit)."""
        return token_lines(lambda piece: self.tokenizer.decode(piece, skip_special_tokens=False,
                                                               clean_up_tokenization_spaces=False), ids)

    def loss_rows(self, rows: Sequence[Row]) -> list[Row]:
        """The rows that need a forward and backward this update.

        A row with advantage exactly 0 adds nothing to the surrogate's value or gradient;
        when the KL term has no gradient either (``beta_kl`` 0, or one update starting at
        the reference, where the k3 KL's gradient vanishes) it is left out. The loss
        weights still divide by the whole batch's rows and tokens, so the update is the
        same as with every row.
        """
        gc = self.gc
        kl_inert = gc.beta_kl == 0 or (self._at_reference and gc.num_iterations == 1)
        return [r for r in rows if r.moves] if kl_inert else list(rows)

    def learn(self, groups: Sequence[RolloutGroup], max_completion_length: int | None = None) -> dict[str, float]:
        """One GRPO update (``num_iterations`` optimizer steps) on ``groups``; metrics.

        The ratio's denominator is the learner's own log-prob of the sampled tokens before
        this update (as TRL does), not the sampler's: the sampler may run another engine or
        precision (fp32 workers against a bf16-autocast learner), and a ratio that is not 1
        at the first pass would clip gradient away silently. At ``num_iterations`` 1 the
        ratio is then exactly 1 and the gradient is the paper's A grad log p. The gap
        between the two (``sampler/logp_abs_diff``, mean |difference| per token) is logged
        as the check that sampler and learner see the same policy.
        """
        gc = self.gc
        lag = check_versions(groups, self.version, gc.max_version_lag)
        t0 = time.perf_counter()
        rewards = torch.tensor([list(g.rewards) for g in groups], dtype=torch.float64)
        adv = group_advantages(rewards, gc.scale_rewards, gc.adv_eps, gc.zero_std_groups)
        credit = None
        if gc.block_credit > 0:  # per-opening credit from each answer's first failing waypoint
            passed, n_blocks = openings_passed_matrix(groups)
            credit = BlockCredit(block_advantages(passed, n_blocks, gc.scale_rewards, gc.adv_eps),
                                 gc.block_credit, self.token_lines)
        rows = batch_rows(groups, adv, mask_truncated=gc.mask_truncated_completions, credit=credit)
        metrics: dict[str, float] = {"groups_kept": int(adv.keep.sum()), "version_lag": lag}
        # Nothing to learn: every group dropped, or every advantage 0 while the KL term has
        # no gradient either (beta 0, or the policy still IS the reference: the k3 KL's
        # gradient vanishes there). The adapter and its version stay; no sync follows.
        no_signal = not any(r.moves for r in rows) and (gc.beta_kl == 0 or self._at_reference)
        if not rows or no_signal:
            metrics.update({"loss": 0.0, "kl": 0.0 if self._at_reference else float("nan"),
                            "entropy": float("nan"),
                            "clip_ratio/low_mean": 0.0, "clip_ratio/high_mean": 0.0,
                            "ratio/mean": float("nan"), "sampler/logp_abs_diff": float("nan"),
                            "rows/skipped": len(rows), "grad_norm": 0.0,
                            "lr": self.optimizer.param_groups[0]["lr"], "time/learn": 0.0,
                            "updated": 0})
            return metrics
        pad = self.tokenizer.pad_token_id
        active = self.loss_rows(rows)
        micro = [active[k:k + gc.micro_batch] for k in range(0, len(active), gc.micro_batch)]
        batches = [collate_rows(m, pad, self.device) for m in micro]
        # The reference forward only where the KL term counts and the policy has moved off
        # the reference; at the reference the policy's own first-pass log-probs are it.
        use_kl = gc.beta_kl != 0
        refs: list[torch.Tensor | None] = [
            self.reference_logprobs(b) if use_kl and not self._at_reference else None for b in batches]
        olds: list[torch.Tensor | None] = [None] * len(batches)
        total_rows = len(rows)  # loss weights: over the whole batch, skipped rows included
        total_tokens = float(sum(len(r.completion_ids) for r in rows))
        seen_tokens = float(sum(len(r.completion_ids) for r in active))
        max_len = max_completion_length or max(len(r.completion_ids) for r in rows)
        sums = Counter()
        lr = self.optimizer.param_groups[0]["lr"]
        grad_norm = 0.0
        for it in range(gc.num_iterations):
            for k, batch in enumerate(batches):
                mask = batch["completion_mask"]
                tokens = float(mask.sum())
                with self.accelerator.autocast():
                    logp, entropy = completion_logprobs(self.model, batch, gc.temperature,
                                                        with_entropy=it == 0)
                if it == 0:  # the policy before this update: the ratio's denominator
                    olds[k] = logp.detach()
                    if use_kl and self._at_reference:
                        refs[k] = olds[k]
                out = policy_loss(logp, olds[k], batch["advantages"], mask,
                                  ref_logp=refs[k], beta=gc.beta_kl, epsilon=gc.epsilon,
                                  epsilon_high=gc.epsilon_high, loss_type=gc.loss_type,
                                  max_completion_length=max_len)
                w = micro_weight(gc.loss_type, len(mask), tokens, total_rows, total_tokens)
                self.accelerator.backward(out.loss * w)
                sums["loss"] += float(out.loss.detach()) * w / gc.num_iterations
                sums["clip_low"] += out.clip_low * tokens / (seen_tokens * gc.num_iterations)
                sums["clip_high"] += out.clip_high * tokens / (seen_tokens * gc.num_iterations)
                with torch.no_grad():
                    d = logp.detach()
                    sums["ratio"] += float((torch.exp(d - olds[k]) * mask).sum()) / gc.num_iterations
                    if it == 0:
                        if refs[k] is not None:
                            sums["kl"] += float((k3_kl(d, refs[k]) * mask).sum())
                        sums["entropy"] += float((entropy * mask).sum())
                        sums["gap"] += float(((d - batch["sampler_logprobs"]).abs() * mask).sum())
            lr = self.engine.lr
            grad_norm = self.engine.clip_and_step(gc.max_grad_norm)
        # kl: 0 at the reference, not measured (NaN) when beta_kl is 0 (no reference forward)
        kl = 0.0 if self._at_reference else (sums["kl"] / seen_tokens if use_kl else float("nan"))
        self.version += 1
        self._at_reference = False
        metrics.update({"loss": sums["loss"], "kl": kl,
                        "entropy": sums["entropy"] / seen_tokens,
                        "clip_ratio/low_mean": sums["clip_low"], "clip_ratio/high_mean": sums["clip_high"],
                        "ratio/mean": sums["ratio"] / seen_tokens,
                        "sampler/logp_abs_diff": sums["gap"] / seen_tokens,
                        "rows/skipped": total_rows - len(active), "grad_norm": grad_norm, "lr": lr,
                        "time/learn": time.perf_counter() - t0, "updated": 1})
        return metrics

    def step(self) -> dict[str, float]:
        """Prompts -> rollout -> learn -> sync, for step ``self.step_index``."""
        t0 = time.perf_counter()
        tasks = self.tasks(self.step_index)
        groups = self.source.rollout(tasks, self.gc.group_size, seed=rollout_seed(self.gc.seed, self.step_index))
        groups = sorted(groups, key=lambda g: g.index)
        if [g.index for g in groups] != [t.index for t in tasks]:
            raise RuntimeError(f"rollout returned groups {[g.index for g in groups]} for tasks "
                               f"{[t.index for t in tasks]}")
        t_roll = time.perf_counter() - t0
        self.last_groups = groups
        metrics = group_metrics(groups)
        metrics["time/rollout"] = t_roll
        metrics.update(self.learn(groups, self.max_completion_length(tasks)))
        metrics["time/sync"] = self.sync() if metrics.pop("updated") else 0.0
        self.step_index += 1
        metrics["version"] = self.version
        metrics["time/step"] = time.perf_counter() - t0
        return metrics

    # -- checkpoints -----------------------------------------------------------------

    def save_checkpoint(self) -> Path | None:
        """Checkpoint the step and adapter version training goes on from."""
        return self.engine.save_checkpoint(
            self.step_index, self.peft,
            {"version": self.version, "at_reference": self._at_reference, "total_steps": self.gc.steps,
             "grpo": asdict(self.gc)}, self.gc.checkpoint_keep)

    def resume(self) -> Path | None:
        """Continue from the newest checkpoint, if any; the checkpoint, or None."""
        last = self.engine.latest_checkpoint()
        if last is None:
            return None
        state = self.engine.load_checkpoint(last, self.peft, GRPOError(
            f"resume: the checkpoint {last} holds other LoRA weights than this run's "
            "adapter (another adapter= or model?)"))
        self.step_index, self.version = int(state["step"]), int(state["version"])
        self._at_reference = bool(state.get("at_reference", self.version == 0))
        return last

    def _log_completions(self, step: int) -> None:
        """The first ``log_completions`` groups of the step, text and verdict per answer
        (``completions.jsonl``: what the policy writes, TRL's completions table)."""
        if not self.gc.log_completions:
            return
        with (self.out / "completions.jsonl").open("a") as handle:
            for g in self.last_groups[:self.gc.log_completions]:
                for text, reward, score, done in zip(g.texts, g.rewards, g.scores, g.finished, strict=True):
                    handle.write(json.dumps({"step": step, "scene_id": g.scene_id, "reward": reward,
                                             "finished": done, "violation": score.get("violation"),
                                             "parse_reason": score.get("parse_reason"), "text": text}) + "\n")

    # -- the loop --------------------------------------------------------------------

    def run(self, *, stop_after: int | None = None) -> GRPOResult:
        """Train to ``grpo.steps`` (``stop_after``: stop, checkpointing, after that many
        steps in this call: the tests' simulated kill)."""
        gc, out = self.gc, self.out
        out.mkdir(parents=True, exist_ok=True)
        if self.cfg.get("resume"):
            last = self.resume()
            if last is not None:
                print(f"grpo: resumed from {last} (step {self.step_index}, version {self.version})")
        self.engine.write_config(self.cfg, self.precision)
        log = self.engine.open_log(LOG_COLUMNS, resume_step=self.step_index if self.cfg.get("resume") else None)
        history = read_history(out / "history.jsonl", self.step_index)
        truncate_jsonl(out / "completions.jsonl", self.step_index)
        bar = self.engine.progress(gc.progress, total=gc.steps, initial=self.step_index, desc="grpo")
        started = time.perf_counter()
        done_here = 0
        finished = True
        try:
            self.open_source()
            self.sync(check=True)  # the workers hold the version the learner starts (or resumes) from
            while self.step_index < gc.steps:
                metrics = self.step()
                done_here += 1
                step = self.step_index
                row = {"step": step, **{k: finite_or_none(v) for k, v in metrics.items()}}
                history.append(row)
                with (out / "history.jsonl").open("a") as handle:
                    handle.write(json.dumps(row) + "\n")
                self._log_completions(step)
                if step % gc.log_every == 0 or step == gc.steps:
                    log.log(step, metrics)
                bar.update(1)
                bar.set_postfix(reward=f"{metrics['reward']:.3f}", kl=f"{metrics['kl']:.4f}")
                stopping = stop_after is not None and done_here >= stop_after and step < gc.steps
                if step == gc.steps or stopping or (gc.checkpoint_every and step % gc.checkpoint_every == 0):
                    self.save_checkpoint()
                if stopping:
                    finished = False
                    break
        finally:
            bar.close()
            log.close()
            self.close()
        adapter = None
        if finished:
            adapter = out / "adapter"
            self.peft.save_pretrained(str(adapter), selected_adapters=["default"], safe_serialization=True)
            write_card(adapter, self.cfg, trained_by="grpo", precision=self.precision)
        summary = run_summary(history, gc, finished=finished, step=self.step_index, version=self.version,
                              seconds=time.perf_counter() - started, adapter=adapter)
        self.engine.write_summary(summary)
        return GRPOResult(out=out, adapter=adapter, step=self.step_index, version=self.version,
                          finished=finished, summary=summary, history=history)


def train(cfg: Mapping[str, Any], *, source: Any = None, loaded: Any = None,
          stop_after: int | None = None) -> GRPOResult:
    """Run GRPO as the composed ``grpo_cmd`` config says (data, adapter, out, resume, grpo, ...).

    ``source`` overrides the rollout source built from the ``rollout`` / ``ray`` groups
    (tests); ``loaded`` is a preloaded base model (a LoadedModel without adapter).
    """
    learner = GRPOTrainer(cfg, source=source, loaded=loaded)
    try:
        return learner.run(stop_after=stop_after)
    finally:
        learner.close()


GRPOLearner = GRPOTrainer  # the name the tests and benchmarks drive ``learn()`` through


__all__ = ["GRPOLearner", "GRPOResult", "GRPOTrainer", "check_versions", "lora_weights", "rollout_seed",
           "step_scene_indices", "train"]
