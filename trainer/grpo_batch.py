"""A GRPO batch: the rows of a step's groups (one per completion), collated for the learner, their
per-token log-probs, the micro-batch weights and the statistics of the groups (what log.csv shows)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from geomjax.violations import VIOLATION_NAMES
from rollout_workers.types import RolloutGroup

# The kinds of outcome group_metrics counts: the verdict's violations, then a failed parse.
VIOLATIONS = (*VIOLATION_NAMES, "unparsed")

@dataclass(frozen=True)
class Row:
    """One completion of the batch: prompt ids, completion ids, the sampler's log-probs
    (a health check against the learner's own, not the ratio's denominator), advantage."""

    prompt_ids: list[int]
    completion_ids: list[int]
    sampler_logprobs: list[float]
    advantage: float
    token_advantages: list[float] | None = None  # grpo.block_credit: one per completion token

    @property
    def moves(self) -> bool:
        """Whether the surrogate has a gradient on this row (some advantage is not 0)."""
        if self.token_advantages is not None:
            return any(a != 0.0 for a in self.token_advantages)
        return self.advantage != 0.0


@dataclass(frozen=True)
class BlockCredit:
    """``grpo.block_credit``: per-opening advantages (prompts, G, blocks), their weight, and the
    answer line of each completion token (``token_lines``)."""

    values: Any
    weight: float
    token_lines: Callable[[Sequence[int]], list[int]]


def openings_passed_matrix(groups: Sequence[RolloutGroup]) -> tuple[torch.Tensor, int]:
    """(prompts, G) openings passed before the first failing waypoint (the worker's
    ``passed`` score, 0 unparsed), and the most openings of any prompt."""
    passed = torch.tensor([[int(s.get("passed") or 0) for s in g.scores] for g in groups], dtype=torch.int64)
    most = max((int(s.get("openings") or 1) for g in groups for s in g.scores), default=1)
    return passed, max(1, most)


def token_lines(decode: Callable[[list[int]], str], ids: Sequence[int]) -> list[int]:
    """The answer line each token is on: line breaks in the tokens before it (0: the header)."""
    out, line = [], 0
    for i in ids:
        out.append(line)
        line += decode([int(i)]).count("\n")
    return out


def batch_rows(groups: Sequence[RolloutGroup], advantages: Any, *, mask_truncated: bool = False,
               credit: BlockCredit | None = None) -> list[Row]:
    """The completions that enter the loss: kept groups, non-empty completions (and, with
    ``mask_truncated``, only finished ones), with their group-relative advantages (and, with
    ``credit``, per-token advantages mixing in each block's own)."""
    from trainer.grpo_algos import token_advantages

    rows = []
    for k, g in enumerate(groups):
        if not bool(advantages.keep[k]):
            continue
        for j in range(g.group_size):
            if not g.completion_ids[j] or (mask_truncated and not g.finished[j]):
                continue
            a = float(advantages.values[k, j])
            per_token = None
            if credit is not None:
                k_rows = int(g.scores[j].get("per_opening") or 1)
                n_open = int(g.scores[j].get("openings") or 1)
                per_token = token_advantages(credit.token_lines(g.completion_ids[j]), a,
                                             credit.values[k, j, :n_open].tolist(), k_rows, credit.weight)
            rows.append(Row(list(g.prompt_ids), list(g.completion_ids[j]),
                            list(g.sampling_logprobs[j]), a, per_token))
    return rows


def collate_rows(rows: Sequence[Row], pad_id: int, device: torch.device) -> dict[str, torch.Tensor]:
    """[left-padded prompt | right-padded completion]: every completion starts at the same
    column, so the logits of the last T + 1 positions hold all completion predictions."""
    p_width = max(len(r.prompt_ids) for r in rows)
    t_width = max(len(r.completion_ids) for r in rows)
    ids, attn, cmask, sampler, adv = [], [], [], [], []
    for r in rows:
        lp, lc = len(r.prompt_ids), len(r.completion_ids)
        ids.append([pad_id] * (p_width - lp) + r.prompt_ids + r.completion_ids + [pad_id] * (t_width - lc))
        attn.append([0] * (p_width - lp) + [1] * (lp + lc) + [0] * (t_width - lc))
        cmask.append([1.0] * lc + [0.0] * (t_width - lc))
        sampler.append(r.sampler_logprobs + [0.0] * (t_width - lc))
        adv.append(r.advantage)
    if any(r.token_advantages is not None for r in rows):  # (B, T): per token
        adv = [(r.token_advantages if r.token_advantages is not None else [r.advantage] * len(r.completion_ids))
               + [0.0] * (t_width - len(r.completion_ids)) for r in rows]
    attention = torch.tensor(attn, device=device)
    return {"input_ids": torch.tensor(ids, device=device), "attention_mask": attention,
            "position_ids": (attention.cumsum(-1) - 1).clamp(min=0),
            "completion_mask": torch.tensor(cmask, device=device),
            "sampler_logprobs": torch.tensor(sampler, dtype=torch.float32, device=device),
            "advantages": torch.tensor(adv, dtype=torch.float32, device=device),
            "width": torch.tensor(t_width)}


def selective_logprobs(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """log softmax(logits)[targets] without the full (B, T, V) log-softmax tensor: gather
    the chosen tokens' logits and subtract the logsumexp (what TRL and verl do).

    The full log-softmax keeps a second vocabulary-wide tensor alive for backward; here
    autograd keeps only the input and a (B, T) result.
    """
    chosen = logits.gather(-1, targets[..., None]).squeeze(-1)
    return chosen - torch.logsumexp(logits, dim=-1)


def completion_logprobs(model: Any, batch: Mapping[str, torch.Tensor], temperature: float,
                        *, with_entropy: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(B, T) log-probs of the completion tokens under ``model`` at ``temperature``, and
    (without grad) the per-token entropy of the same distributions when asked."""
    width = int(batch["width"])
    out = model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"],
                position_ids=batch["position_ids"], logits_to_keep=width + 1, use_cache=False)
    logits = out.logits[:, :-1, :].float()  # one fp32 copy (a no-op view for fp32 logits)
    if temperature != 1.0:
        logits = logits / temperature
    targets = batch["input_ids"][:, -width:]
    logp = selective_logprobs(logits, targets)
    entropy = None
    if with_entropy:
        with torch.no_grad():
            detached = logits.detach()
            probs = torch.softmax(detached, dim=-1)
            entropy = torch.logsumexp(detached, dim=-1) - (probs * detached).sum(-1)
    return logp, entropy


def micro_weight(loss_type: str, rows: int, tokens: float, total_rows: int, total_tokens: float) -> float:
    """The share of the step's loss one micro-batch carries: per-token means weigh by
    tokens, the per-completion aggregations by completions."""
    if loss_type == "token_mean":
        return tokens / max(1.0, total_tokens)
    return rows / max(1, total_rows)


def group_metrics(groups: Sequence[RolloutGroup]) -> dict[str, float]:
    """Reward and verdict statistics of a step's groups (TRL's metric names where they exist)."""
    rewards = [np.asarray(g.rewards, dtype=np.float64) for g in groups]
    flat = np.concatenate(rewards) if rewards else np.zeros(0)
    scores = [s for g in groups for s in g.scores]
    n = max(1, len(scores))
    kinds = Counter()
    for s in scores:
        if s.get("feasible"):
            continue
        kinds["unparsed" if not s.get("parse_ok") else (s.get("violation") or "unparsed")] += 1
    lengths = [len(c) for g in groups for c in g.completion_ids]
    finished = [f for g in groups for f in g.finished]
    out = {"reward": float(flat.mean()) if flat.size else 0.0,
           "reward_std": float(np.mean([r.std() for r in rewards])) if rewards else 0.0,
           "frac_reward_zero_std": float(np.mean([np.isclose(r.std(), 0.0) for r in rewards]))
           if rewards else 0.0,
           "completions/mean_length": float(np.mean(lengths)) if lengths else 0.0,
           "completions/clipped_ratio": float(1 - np.mean(finished)) if finished else 0.0,
           "parse_rate": sum(bool(s.get("parse_ok")) for s in scores) / n,
           "success_rate": sum(bool(s.get("feasible")) for s in scores) / n,
           "time/generate": float(sum(g.timings.get("generate_s", 0.0) for g in groups)),
           "time/score": float(sum(g.timings.get("score_s", 0.0) for g in groups))}
    out.update({f"violation/{v}": kinds.get(v, 0) / n for v in VIOLATIONS})
    # Guided rollouts (rollout.guided_budget): a found answer is not a sample of the policy,
    # so the policy's own success is reported apart (success_rate/sampled).
    sampled = [s for s in scores if not s.get("guided")]
    out["success_rate/sampled"] = sum(bool(s.get("feasible")) for s in sampled) / max(1, len(sampled))
    searched = [g for g in groups if "guided_found" in g.timings]
    if searched:  # absent (an empty CSV cell) when guided rollouts are off
        out["guided/found"] = float(np.mean([g.timings["guided_found"] for g in searched]))
        out["time/guided"] = float(sum(g.timings.get("guided_s", 0.0) for g in searched))
    return out
