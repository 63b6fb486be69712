"""One GRPO rollout worker: the policy (base + LoRA), a sampler and the shared scorer.

A :class:`RolloutWorker` is a plain class, so the same code runs in-process
(:class:`rollout_workers.pool.LocalRolloutPool`) and inside a Ray actor
(:class:`rollout_workers.pool.RayRolloutPool`). It is built from a picklable
:class:`WorkerSpec`, which is all a Ray actor receives: it loads the model itself
(nothing heavy crosses the wire) and rebuilds the scorer from its
:class:`~geomjax.scoring.ScoringConfig`.

Weights: the worker holds a LoRA adapter of the learner's shape (loaded from the SFT
adapter folder, or created fresh from the same LoRA settings) and overwrites its tensors
with every :meth:`RolloutWorker.sync`; :meth:`RolloutWorker.digest` hashes what the model
actually holds (``get_peft_model_state_dict``), not what was sent, so a digest equal to
the learner's proves the load.

Determinism: each task's G samples draw from a generator seeded by (rollout seed, task
index) (:mod:`lmpolicy.sampling`), so a task gives the same completions whichever
worker runs it and whatever tasks share its batch: a dead worker's tasks re-run
identically on its replacement, and a resumed run redraws the same groups. With
``batch_size`` at most G (the default) every batch is one task and carries no padding,
so workers with the same thread count and CPU reproduce the samples bit for bit; larger
batches put several tasks side by side (left-padded), which changes logits only by
float rounding. Cross-task batching does not pay on a CPU: measured with SmolLM2-135M,
4 tasks x G=4, 32 new tokens, 1 thread (``bench/grpo_bench.py``, bench/results/grpo.json):
35.2 s one task per batch, 37.4 s all 16 rows in one batch, identical samples. The G rows
of one task already share one prefill, which is where the batch gain is.

Engines (``engine`` group, :mod:`lmpolicy.engines`): with ``engine=vllm`` the worker
starts a vLLM engine in its own process on the same base and, at every sync, serves the
adapter it now holds (merged weights pushed in, or a LoRA request); all tasks of a rollout
call go to the engine in one call, each seeded by (rollout seed, task index). The HF model
stays beside it: it receives the tensors, is what the merge is computed from, and is what
:meth:`RolloutWorker.digest` hashes.

Rewards and verdicts come from ONE :meth:`lmpolicy.answer_scoring.Scorer.score_text_groups` call
for all tasks of a rollout call (one kernel call, one lattice per scene). A user's
``reward_fn`` (``"module:function"``, ``(text, scene) -> float``) replaces the reward the
learner trains on; the scorer still parses and verifies, so the verdict statistics
(``scores``) stay the verifier's.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geomjax.config import check_fields, plain_config
from geomjax.errors import UserError
from geomjax.scene import Scene, parse_scene
from geomjax.scoring import ScoringConfig, openings_passed, progress_reward
from lmpolicy.model_config import GenerationConfig
from lmpolicy.sampling import sample_batch, task_generator, task_seed
from rollout_workers.types import AdapterWeights, RolloutGroup, RolloutTask, tensors_digest

FAULT_EXIT_CODE = 17  # the test hook's exit status (tells a planned death from a crash)


class RolloutConfigError(UserError):
    """A rollout setting is unusable; the message names the setting (``rollout.*``)."""


class WeightSyncError(RuntimeError):
    """The weights sent do not fit the worker's adapter (names or shapes differ)."""


@dataclass(frozen=True)
class WorkerSpec:
    """Everything a rollout worker needs, picklable (a Ray actor is built from it alone).

    * ``model``: the ``model`` group as for :func:`lmpolicy.loading.load_model`; its
      ``adapter`` is the SFT adapter folder, or None for a fresh adapter built from
      ``lora`` (the ``sft`` group's ``lora_r``, ``lora_alpha``, ``lora_dropout``,
      ``target_modules``, ``seed``: the learner's settings, so the shapes match and a
      version-0 digest equals the learner's).
    * sampling: ``temperature`` (> 0), ``top_p``, ``top_k`` (0: off); ``max_new_tokens``
      an integer or ``auto`` (header + expected_rows x ``tokens_per_row`` +
      ``margin_tokens``, as :func:`lmpolicy.chat.max_new_tokens_for`); ``prefill`` text
      put after the assistant header (part of ``prompt_ids`` and of the scored text).
    * ``batch_size``: sequences per decode batch; 0 means one task (its G samples) per
      batch. Several tasks share a batch only when ``batch_size >= 2 G``.
    * ``scoring``: the shared scorer's config; ``reward_fn``: optional
      ``"module:function"`` taking ``(text, scene)`` and returning the reward;
      ``progress_weight`` w: the reward is ``(1 - w) R + w * openings passed / openings``
      (:func:`geomjax.scoring.progress_reward`; 0: the paper's R alone).
    * ``threads``: torch CPU threads, set at start (Ray would otherwise leave 1).
    * ``compile_cache``: JAX's persistent compilation cache for the scorer, as
      ``runtime.compile_cache`` (``auto``, a folder, or None: off). A Ray actor is a new
      process and would otherwise compile the verifier again (~25 s on 2 cores).
    * ``fault_file``: a test hook for the pool's fault tolerance. While that file exists
      and reads ``exit <task index>`` or ``hang <task index>``, the worker (inside a Ray
      actor only) that is about to sample that task deletes the file, then exits its
      process or stops answering. Deleting first makes it fire once: the replacement
      carries on. A test arms it by writing the file before a rollout call.
    * ``engine``: the ``engine`` group (:class:`lmpolicy.engines.EngineConfig`):
      ``hf`` samples with :func:`lmpolicy.sampling.sample_batch`, ``vllm`` with a
      vLLM engine in the worker's process that serves every synced version.
    * ``guided``: ``{budget, n, beam}`` of guided rollouts (``rollout.guided_*``), or empty
      (off): per task one verifier-guided search (:class:`lmpolicy.guided.GuidedDecoder`,
      at the rollout temperature) whose feasible answer replaces the group's last sample.
    """

    model: Mapping[str, Any]
    lora: Mapping[str, Any] = field(default_factory=dict)
    temperature: float = GenerationConfig.temperature  # sampling defaults: the generation group's
    top_p: float = GenerationConfig.top_p
    top_k: int = GenerationConfig.top_k
    max_new_tokens: int | str = GenerationConfig.max_new_tokens
    tokens_per_row: int | None = GenerationConfig.tokens_per_row
    margin_tokens: int = GenerationConfig.margin_tokens
    prefill: str | None = None
    batch_size: int = 0
    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    threads: int = 1
    worker_id: int = 0
    reward_fn: str | None = None
    progress_weight: float = 0.0
    compile_cache: str | None = "auto"
    fault_file: str | None = None
    engine: Mapping[str, Any] = field(default_factory=dict)
    guided: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "guided", dict(plain_config(self.guided) or {}))
        object.__setattr__(self, "model", dict(plain_config(self.model) or {}))
        object.__setattr__(self, "lora", dict(plain_config(self.lora) or {}))
        object.__setattr__(self, "engine", dict(plain_config(self.engine) or {}))
        checks = [
            (self.temperature > 0 and math.isfinite(self.temperature), "temperature", "must be > 0"),
            (0 < self.top_p <= 1, "top_p", "must be in (0, 1]"),
            (self.top_k >= 0, "top_k", "must be >= 0 (0: off)"),
            (self.max_new_tokens == "auto" or (isinstance(self.max_new_tokens, int)
                                               and self.max_new_tokens >= 1),
             "max_new_tokens", "auto or an integer >= 1"),
            (self.tokens_per_row is None or self.tokens_per_row >= 1, "tokens_per_row", "null or >= 1"),
            (self.margin_tokens >= 0, "margin_tokens", "must be >= 0"),
            (self.batch_size >= 0, "batch_size", "must be >= 0 (0: one task per batch)"),
            (self.threads >= 1, "threads", "must be >= 1 (torch threads per worker)"),
            (self.reward_fn is None or ":" in self.reward_fn, "reward_fn",
             "a 'module:function' path, e.g. mypkg.rewards:toy"),
            (0.0 <= self.progress_weight <= 1.0, "progress_weight", "must be in [0, 1]"),
        ]
        check_fields(self, "rollout", checks, RolloutConfigError)
        if not isinstance(self.scoring, ScoringConfig):
            raise RolloutConfigError(f"rollout.scoring: a geomjax.scoring.ScoringConfig, "
                                     f"not {type(self.scoring).__name__}")

    def with_worker_id(self, worker_id: int) -> WorkerSpec:
        """The same spec for worker ``worker_id`` (a pool numbers its workers)."""
        from dataclasses import replace

        return replace(self, worker_id=int(worker_id))


def resolve_reward_fn(path: str) -> Callable[[str, Scene], float]:
    """Import ``"module:function"`` (``rollout.reward_fn``); a clear error if it is not there."""
    module_name, _, attr = path.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise RolloutConfigError(f"rollout.reward_fn={path}: cannot import {module_name}: {err}") from None
    fn = module
    for part in attr.split("."):
        fn = getattr(fn, part, None)
        if fn is None:
            raise RolloutConfigError(f"rollout.reward_fn={path}: {module_name} has no {attr}")
    if not callable(fn):
        raise RolloutConfigError(f"rollout.reward_fn={path}: {attr} is not callable")
    return fn


def lora_state(model: Any) -> dict[str, torch.Tensor]:
    """The LoRA tensors as peft names them (adapter name stripped): what sync and digest use."""
    from peft import get_peft_model_state_dict

    return dict(get_peft_model_state_dict(model))


def compact_score(answer: Any, scene: Any = None) -> dict:
    """The verdict fields a learner logs per completion (RolloutGroup.scores).

    ``first_index`` is the first failing waypoint (index into [start, w1..wn, goal]),
    None when feasible or when there was nothing to verify. With the scene: ``passed``
    (openings got through before it, 0 unparsed), ``openings`` and ``per_opening`` (K),
    which ``grpo.block_credit`` turns into per-block advantages.
    """
    verdict = answer.verdict
    out = {"parse_ok": bool(answer.parse_ok), "parse_reason": answer.parse_reason,
           "violation": answer.violation,
           "first_index": None if verdict is None else verdict.get("first_fail_waypoint"),
           "feasible": bool(answer.feasible), "reward": float(answer.reward)}
    if scene is not None:
        n_open, k = len(scene.openings), scene.waypoints_per_opening
        out.update({"passed": int(openings_passed(verdict, n_open, k) or 0) if answer.parse_ok else 0,
                    "openings": n_open, "per_opening": k})
    return out


@contextlib.contextmanager
def eval_mode(model: Any):
    """Every module in eval mode while sampling, each module's own mode restored after.

    A shared learner model is in train mode (gradient checkpointing turns the KV cache off
    there) with its dropouts frozen off; restoring module by module keeps both as they were.
    """
    modes = [(m, m.training) for m in model.modules()]
    model.eval()
    try:
        yield model
    finally:
        for module, training in modes:
            module.train(training)


class RolloutWorker:
    """Samples and scores GRPO groups with the LoRA weights it was last synced to."""

    def __init__(self, spec: WorkerSpec, *, allow_fault: bool = False, shared: Any = None) -> None:
        """``shared``: a loaded policy to sample with instead of loading one (the in-process
        worker gets the learner's own model: one base in memory, and every update is in the
        sampler the moment it is made; :meth:`sync` then only checks the digest)."""
        from lmpolicy.answer_scoring import Scorer
        from lmpolicy.chat import stop_token_ids
        from lmpolicy.loading import load_model
        from lmpolicy.model_config import GenerationConfig

        # Ray sets torch to 1 thread inside actors; an in-process worker would inherit the
        # learner's setting. Either way the spec decides.
        torch.set_num_threads(int(spec.threads))
        from geomjax.runtime import resolve_cache_dir, use_compilation_cache

        use_compilation_cache(resolve_cache_dir(spec.compile_cache))
        self.spec = spec
        self.worker_id = spec.worker_id
        self._allow_fault = allow_fault
        self._shared = shared is not None
        loaded = shared if self._shared else load_model(spec.model)
        from lmpolicy.precision import announce, report

        if not self._shared:  # the learner announced the shared model's precision
            announce(f"rollout worker {spec.worker_id}", report(loaded.device, model_dtype=loaded.dtype))
        if loaded.adapter is None and not self._shared:
            from lmpolicy.lora import LoRAConfig, add_lora

            try:
                lora = LoRAConfig.from_cfg(spec.lora, "rollout.lora")
            except UserError as err:
                raise RolloutConfigError(f"rollout.lora: {err}") from None
            loaded.model = add_lora(loaded.model, lora)
            loaded.model.eval()
        self.loaded = loaded
        self.tokenizer = loaded.tokenizer
        self.stop_ids = stop_token_ids(self.tokenizer)
        self.gen_cfg = GenerationConfig(do_sample=True, temperature=spec.temperature,
                                        top_p=spec.top_p, top_k=spec.top_k,
                                        max_new_tokens=spec.max_new_tokens,
                                        tokens_per_row=spec.tokens_per_row,
                                        margin_tokens=spec.margin_tokens, prefill=spec.prefill)
        self.scorer = Scorer(spec.scoring)
        self.reward_fn = resolve_reward_fn(spec.reward_fn) if spec.reward_fn else None
        self.version = 0
        self._names = sorted(lora_state(loaded.model))
        from lmpolicy.engines import EngineConfig, VLLMEngine, resolve_engine

        engine_cfg = EngineConfig.from_cfg(spec.engine)
        self.engine_name = resolve_engine(engine_cfg, loaded.device)
        self.engine = None
        if self.engine_name == "vllm":
            with eval_mode(loaded.model):
                self.engine = VLLMEngine.for_model(loaded, engine_cfg, threads=spec.threads,
                                                   seed=spec.worker_id)

    # -- weights ---------------------------------------------------------------------

    def sync(self, weights: AdapterWeights) -> tuple[int, str]:
        """Load the learner's LoRA tensors; later rollouts sample with them.

        Returns (version, digest) of what the model now holds.
        """
        from peft import set_peft_model_state_dict

        if self._shared:  # the learner's own tensors: nothing to copy, the digest proves it
            self.version = int(weights.version)
            self._serve()
            return self.digest()
        sent = sorted(weights.tensors)
        if sent != self._names:
            missing = sorted(set(self._names) - set(sent))[:3]
            extra = sorted(set(sent) - set(self._names))[:3]
            raise WeightSyncError(f"adapter version {weights.version}: tensor names differ from the "
                                  f"worker's adapter (missing {missing}, unexpected {extra}); "
                                  "are the learner's and the workers' LoRA settings the same?")
        current = lora_state(self.loaded.model)
        tensors = {}
        for name in sent:
            arr = np.asarray(weights.tensors[name])
            if tuple(arr.shape) != tuple(current[name].shape):
                raise WeightSyncError(f"adapter version {weights.version}: {name} has shape "
                                      f"{tuple(arr.shape)}, the worker's {tuple(current[name].shape)}")
            tensors[name] = torch.from_numpy(np.array(arr, dtype=np.float32, copy=True))
        result = set_peft_model_state_dict(self.loaded.model, tensors)
        unexpected = list(getattr(result, "unexpected_keys", []) or [])
        if unexpected:
            raise WeightSyncError(f"adapter version {weights.version}: peft did not load {unexpected[:3]}")
        self.version = int(weights.version)
        self._serve()
        return self.digest()

    def _serve(self) -> None:
        """The vLLM engine serves what the model now holds (merged push or a LoRA request)."""
        if self.engine is not None:
            with eval_mode(self.loaded.model):
                self.engine.serve(self.loaded.model, self.version)

    def digest(self) -> tuple[int, str]:
        """(version, digest of the LoRA tensors the model holds now).

        With the vLLM engine these are the tensors the engine's weights were merged from
        (or its LoRA request was written from) at the last sync."""
        return self.version, tensors_digest(lora_state(self.loaded.model))

    # -- rollout ---------------------------------------------------------------------

    def max_new_tokens(self, expected_rows: int) -> int:
        """The token budget of an answer of ``expected_rows`` rows (``rollout.max_new_tokens``)."""
        from lmpolicy.chat import max_new_tokens_for

        return max_new_tokens_for(self.tokenizer, int(expected_rows), self.gen_cfg)

    def prompt_ids(self, task: RolloutTask) -> list[int]:
        """The prompt exactly as sampling sees it: chat template, assistant header, prefill."""
        from lmpolicy.chat import prompt_ids

        return prompt_ids(self.tokenizer, task.messages, self.spec.prefill)

    def _check_lengths(self, tasks: Sequence[RolloutTask], prompts: Mapping[int, list[int]],
                       scenes: Mapping[int, Scene]) -> None:
        """Prompt + answer budget must fit the model's positions (else garbage, or a crash)."""
        limit = getattr(getattr(self.loaded.model, "config", None), "max_position_embeddings", None)
        if not limit:
            return
        for t in tasks:
            need = len(prompts[t.index]) + self.max_new_tokens(t.expected_rows)
            if need > int(limit):
                raise RolloutConfigError(
                    f"rollout.max_new_tokens: task {t.index} (scene {scenes[t.index].id}) "
                    f"needs {len(prompts[t.index])} prompt + {self.max_new_tokens(t.expected_rows)} new tokens, "
                    f"more than the model's {limit} positions (shorten the prompt or the budget)")

    def _batches(self, tasks: Sequence[RolloutTask], prompts: Mapping[int, list[int]],
                 group_size: int) -> list[list[RolloutTask]]:
        """Tasks cut into decode batches: similar prompt lengths together (little padding)."""
        per_batch = max(1, int(self.spec.batch_size) // group_size) if self.spec.batch_size else 1
        order = sorted(tasks, key=lambda t: (len(prompts[t.index]), t.index))
        return [order[i:i + per_batch] for i in range(0, len(order), per_batch)]

    def _maybe_fault(self, batch: Sequence[RolloutTask]) -> None:
        """The test hook (``fault_file``): exit or hang before sampling the armed task, once."""
        if not self._allow_fault or not self.spec.fault_file:
            return
        path = Path(self.spec.fault_file)
        try:
            mode, index = path.read_text().split()
        except (FileNotFoundError, ValueError):
            return
        if mode not in ("exit", "hang") or all(t.index != int(index) for t in batch):
            return
        try:
            path.unlink()  # consumed: the replacement worker must not fault again
        except FileNotFoundError:
            return
        if mode == "hang":
            while True:  # the pool's ray.timeout_s must notice and replace this worker
                time.sleep(60)
        os._exit(FAULT_EXIT_CODE)

    def rollout(self, tasks: Sequence[RolloutTask], group_size: int, seed: int) -> list[RolloutGroup]:
        """``group_size`` completions per task, scored in one call; groups sorted by index.

        ``timings`` of a group are its share of this call: ``generate_s`` its decode
        batch's time divided among the batch's tasks, ``score_s`` the one scorer call's
        time divided among all tasks; summed over groups they give the worker's totals.
        ``completion_tokens`` counts the group's new tokens.
        """
        if group_size < 1:
            raise RolloutConfigError(f"grpo.group_size={group_size}: must be >= 1")
        indices = [t.index for t in tasks]
        if len(set(indices)) != len(indices):
            raise ValueError(f"rollout: task indices repeat: {sorted(indices)}")
        if not tasks:
            return []
        # Scenes first: a malformed scene fails before any sampling time is spent.
        scenes = {t.index: t.scene if isinstance(t.scene, Scene)
                  else parse_scene(t.scene, where=f"rollout task {t.index}") for t in tasks}
        prompts = {t.index: self.prompt_ids(t) for t in tasks}
        self._check_lengths(tasks, prompts, scenes)
        sample = self._sample_engine if self.engine is not None else self._sample_hf
        samples, gen_share = sample(tasks, prompts, group_size, seed)
        stops = set(self.stop_ids)
        prefill = self.spec.prefill or ""
        texts = {t.index: [prefill + self._decode(c.ids, stops) for c in samples[t.index]] for t in tasks}
        ids = {t.index: [list(c.ids) for c in samples[t.index]] for t in tasks}
        logprobs = {t.index: [list(c.logprobs) for c in samples[t.index]] for t in tasks}
        finished = {t.index: [bool(c.finished) for c in samples[t.index]] for t in tasks}
        guided = self._guided(tasks, scenes, prompts, seed) if self.spec.guided else {}
        for index, (text, completion, lps, _) in guided.items():
            if completion is not None:  # the search's feasible answer takes the last sample's place
                texts[index][-1], ids[index][-1], logprobs[index][-1], finished[index][-1] = text, completion, lps, True
        rewards, scores, score_s = self.score_groups([scenes[t.index] for t in tasks],
                                                     [texts[t.index] for t in tasks])
        score_share = score_s / len(tasks)
        groups = []
        for k, task in enumerate(tasks):
            timings = {"generate_s": gen_share[task.index], "score_s": score_share,
                       "completion_tokens": float(sum(len(c) for c in ids[task.index]))}
            if task.index in guided:
                text, completion, _, result = guided[task.index]
                timings.update(guided_s=result.seconds, guided_blocks=float(result.blocks_sampled),
                               guided_found=float(completion is not None))
                if completion is not None:
                    scores[k][-1]["guided"] = True
            groups.append(RolloutGroup(
                index=task.index, scene_id=scenes[task.index].id, prompt_ids=prompts[task.index],
                completion_ids=ids[task.index], sampling_logprobs=logprobs[task.index],
                finished=finished[task.index], texts=texts[task.index],
                rewards=rewards[k], scores=scores[k],
                adapter_version=self.version, worker_id=self.worker_id, timings=timings))
        return sorted(groups, key=lambda g: g.index)

    def _guided(self, tasks: Sequence[RolloutTask], scenes: Mapping[int, Scene],
                prompts: Mapping[int, list[int]], seed: int) -> dict[int, tuple]:
        """One verifier-guided search per task: {index: (text, completion ids or None when
        nothing feasible was found, their log-probs, GuidedResult)}.

        Why: at T=1 whole answers almost never get through every opening (pass@16 was 0 of 400
        on validation) while a search over the same policy's blocks often does; its answer
        gives a group a feasible member to rank the samples against. The completion is the
        answer's text after the prefill, tokenised as SFT would, ending with the end of turn;
        its log-probs are the current policy's at the rollout temperature (one forward pass),
        so the sampler-versus-learner check stays meaningful.
        """
        from dataclasses import asdict

        from lmpolicy.guided import GuidedConfig, GuidedError

        g = self.spec.guided
        try:
            cfg = GuidedConfig(n=int(g["n"]), beam=int(g["beam"]), budget=int(g["budget"]),
                               temperature=self.spec.temperature, top_p=self.spec.top_p,
                               top_k=self.spec.top_k, seed=int(seed) % 1_000_003)
        except GuidedError as err:
            raise RolloutConfigError(f"rollout.guided_*: {err}") from None
        by_id = {scenes[t.index].id: t.messages for t in tasks}

        class _TaskPrompts:  # the decoder asks for messages by scene: the tasks' own
            @staticmethod
            def messages(scene: Scene, note: str | None = None) -> list:
                return by_id[scene.id]

        decoder = self._guided_decoder(cfg, _TaskPrompts(), asdict(self.gen_cfg))
        prefill = self.spec.prefill or ""
        out: dict[int, tuple] = {}
        with eval_mode(self.loaded.model):
            for t in tasks:
                try:  # the decoder's own scene check (a budget below one block per opening)
                    result = decoder.solve(scenes[t.index])
                except GuidedError as err:
                    raise RolloutConfigError(f"rollout.guided_*: {err}") from None
                text = result.text + "\n"
                if not result.feasible or not text.startswith(prefill):
                    out[t.index] = (text, None, None, result)
                    continue
                body = self.tokenizer.encode(text[len(prefill):], add_special_tokens=False)
                completion = [int(i) for i in body] + [int(self.stop_ids[0])]
                out[t.index] = (text, completion, self._policy_logprobs(prompts[t.index], completion), result)
        return out

    def _guided_decoder(self, cfg: Any, prompts: Any, generation: Mapping[str, Any]) -> Any:
        """The decoder of guided rollouts (tests plant a block sampler here)."""
        from lmpolicy.guided import GuidedDecoder

        return GuidedDecoder(cfg, prompts, self.scorer, loaded=self.loaded, engine=self.engine,
                             generation=generation)

    def _policy_logprobs(self, prompt: Sequence[int], completion: Sequence[int]) -> list[float]:
        """Log-probs of ``completion`` after ``prompt`` under the current adapter, logits
        divided by the rollout temperature (as the sampler's and the learner's)."""
        device = self.loaded.device
        ids = torch.tensor([list(prompt) + list(completion)], device=device)
        with torch.no_grad():
            logits = self.loaded.model(input_ids=ids, use_cache=False).logits[0, len(prompt) - 1:-1].float()
        logp = torch.log_softmax(logits / float(self.spec.temperature), dim=-1)
        target = torch.tensor(list(completion), device=device)[:, None]
        return logp.gather(-1, target)[:, 0].tolist()

    def _sample_hf(self, tasks: Sequence[RolloutTask], prompts: Mapping[int, list[int]],
                   group_size: int, seed: int) -> tuple[dict[int, list], dict[int, float]]:
        """Our sampler, batch by batch: (samples, generate seconds) per task index."""
        tok, device = self.tokenizer, self.loaded.device
        samples: dict[int, list] = {}
        gen_share: dict[int, float] = {}
        with eval_mode(self.loaded.model):
            for batch in self._batches(tasks, prompts, group_size):
                self._maybe_fault(batch)
                start = time.perf_counter()
                out = sample_batch(
                    self.loaded.model, [prompts[t.index] for t in batch], group_size,
                    [task_generator(seed, t.index, device) for t in batch],
                    [self.max_new_tokens(t.expected_rows) for t in batch],
                    temperature=self.spec.temperature, top_p=self.spec.top_p, top_k=self.spec.top_k,
                    stop_ids=self.stop_ids, pad_id=tok.pad_token_id, device=device)
                took = time.perf_counter() - start
                for task, group in zip(batch, out, strict=True):
                    samples[task.index] = group
                    gen_share[task.index] = took / len(batch)
        return samples, gen_share

    def _sample_engine(self, tasks: Sequence[RolloutTask], prompts: Mapping[int, list[int]],
                       group_size: int, seed: int) -> tuple[dict[int, list], dict[int, float]]:
        """The vLLM engine, every task in one call (it batches itself), seeded per task."""
        self._maybe_fault(tasks)
        start = time.perf_counter()
        out = self.engine.sample(
            [prompts[t.index] for t in tasks], group_size,
            max_tokens=[self.max_new_tokens(t.expected_rows) for t in tasks],
            temperature=self.spec.temperature, top_p=self.spec.top_p, top_k=self.spec.top_k,
            seeds=[task_seed(seed, t.index) for t in tasks], stop_ids=self.stop_ids)
        share = (time.perf_counter() - start) / len(tasks)
        return ({t.index: group for t, group in zip(tasks, out, strict=True)},
                {t.index: share for t in tasks})

    def score_groups(self, scenes: Sequence[Scene], texts: Sequence[Sequence[str]]
                     ) -> tuple[list[list[float]], list[list[dict]], float]:
        """Rewards and compact verdicts of every task's answers, from ONE scorer call.

        One call for the whole rollout: the verifier runs one kernel call over all G x
        tasks answers, and each scene's answers share one lattice. With ``reward_fn``
        the rewards are its values; the verdicts stay the scorer's. Returns
        (rewards, scores, seconds).
        """
        start = time.perf_counter()
        scored = self.scorer.score_text_groups(list(zip(scenes, texts, strict=True)))
        if self.reward_fn is not None:
            rewards = [[float(self.reward_fn(text, scene)) for text in group]
                       for scene, group in zip(scenes, texts, strict=True)]
        else:
            w = self.spec.progress_weight
            rewards = [[progress_reward(a.reward, a.verdict, len(scene.openings), scene.waypoints_per_opening, w)
                        for a in answers] for scene, answers in zip(scenes, scored, strict=True)]
        scores = [[compact_score(a, scene) for a in answers] for scene, answers in zip(scenes, scored, strict=True)]
        return rewards, scores, time.perf_counter() - start

    def _decode(self, ids: Sequence[int], stops: set[int]) -> str:
        body = list(ids[:-1]) if ids and ids[-1] in stops else list(ids)
        return self.tokenizer.decode(body, skip_special_tokens=False, clean_up_tokenization_spaces=False)


__all__ = ["FAULT_EXIT_CODE", "RolloutConfigError", "RolloutWorker", "WeightSyncError", "WorkerSpec",
           "compact_score", "lora_state", "resolve_reward_fn"]
