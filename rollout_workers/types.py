"""What travels between the GRPO learner and the rollout workers (the contract).

The learner sends :class:`RolloutTask` lists and LoRA weights (:class:`AdapterWeights`);
a worker answers each task with a :class:`RolloutGroup`: the G completions of one prompt
as token ids, their sampling log-probs, rewards and verdicts from the shared scorer, the
adapter version they were sampled with, and timings. Everything is plain Python / NumPy
so that it pickles cheaply through Ray's object store and needs no torch on the wire.

A :class:`RolloutSource` is anything that turns tasks into groups: the Ray pool
(:mod:`rollout_workers.pool`) or an in-process one for tests and one-process runs.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class RolloutTask:
    """One prompt to answer G times.

    ``index`` is the task's position in the learner's step (groups come back keyed by
    it, in any order); ``scene`` is the scene as its JSON mapping (what the scorer
    verifies against); ``messages`` the chat messages the learner built with its prompt
    builder (the worker does not re-render them, so learner and worker cannot disagree
    on the prompt); ``expected_rows`` is K x openings (sizes ``max_new_tokens: auto``).
    """

    index: int
    scene: Mapping[str, Any]
    messages: Sequence[Mapping[str, str]]
    expected_rows: int


@dataclass(frozen=True)
class RolloutGroup:
    """The G sampled completions of one task, scored.

    * ``prompt_ids``: the prompt's token ids exactly as generation saw them (chat template,
      assistant header and any prefill), no padding.
    * ``completion_ids[g]``: the new tokens of completion g, no padding, ending with the
      end-of-turn token when the completion finished (so the learner trains the stop),
      cut at ``max_new_tokens`` otherwise (``finished[g]`` False).
    * ``sampling_logprobs[g][t]``: log-prob of ``completion_ids[g][t]`` under the policy
      that sampled it, from the logits divided by the sampling temperature (the learner
      recomputes with the same temperature, so at version lag 0 the ratio is 1).
    * ``rewards[g]``: the shared scorer's reward (0 for an unparsed answer).
    * ``scores[g]``: compact verdict of each answer: ``parse_ok``, ``parse_reason``,
      ``violation`` (None when feasible), ``first_index``, ``feasible``, ``reward``.
    * ``adapter_version``: the version of the LoRA weights that sampled the group.
    * ``timings``: seconds, at least ``generate_s`` and ``score_s``.
    """

    index: int
    scene_id: str
    prompt_ids: list[int]
    completion_ids: list[list[int]]
    sampling_logprobs: list[list[float]]
    finished: list[bool]
    texts: list[str]
    rewards: list[float]
    scores: list[dict]
    adapter_version: int
    worker_id: int
    timings: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        g = len(self.completion_ids)
        for name in ("sampling_logprobs", "finished", "texts", "rewards", "scores"):
            if len(getattr(self, name)) != g:
                raise ValueError(f"RolloutGroup.{name}: {len(getattr(self, name))} entries for {g} completions")
        for k, (ids, lps) in enumerate(zip(self.completion_ids, self.sampling_logprobs, strict=True)):
            if len(ids) != len(lps):
                raise ValueError(f"RolloutGroup completion {k}: {len(ids)} tokens, {len(lps)} log-probs")

    @property
    def group_size(self) -> int:
        return len(self.completion_ids)


@dataclass(frozen=True)
class AdapterWeights:
    """The LoRA tensors of one adapter version, as NumPy arrays (float32), by peft name.

    Names are those of ``peft.get_peft_model_state_dict(model)`` (adapter name stripped),
    so a worker loads them with ``set_peft_model_state_dict``. ``digest`` is a hash of the
    names, shapes and bytes: the learner and a worker compare digests after a sync.
    """

    version: int
    tensors: Mapping[str, np.ndarray]

    @property
    def digest(self) -> str:
        return tensors_digest(self.tensors)


def tensors_digest(tensors: Mapping[str, Any]) -> str:
    """sha256 over sorted names, shapes, dtypes and float32 bytes (torch or NumPy values)."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        value = tensors[name]
        if hasattr(value, "detach"):
            value = value.detach().float().cpu().numpy()
        arr = np.ascontiguousarray(np.asarray(value, dtype=np.float32))
        h.update(name.encode())
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()[:16]


class RolloutSource(Protocol):
    """Turns tasks into scored groups with the weights it was last synced to."""

    def sync(self, weights: AdapterWeights) -> None:
        """Send new LoRA weights to every worker; later rollouts use them."""

    def rollout(self, tasks: Sequence[RolloutTask], group_size: int, *, seed: int) -> list[RolloutGroup]:
        """G completions per task, scored; one group per task, sorted by ``task.index``."""

    def digests(self) -> list[tuple[int, str]]:
        """(adapter version, weights digest) of every live worker."""

    def close(self) -> None:
        """Stop the workers (and a Ray instance this source started)."""
