"""GRPO's arithmetic: group-relative advantages, the clipped surrogate, the k3 KL, and how
per-token terms are aggregated into a loss. Small registries (verl's ``core_algos``
habit) so that a variant is a named function, not an if-chain in the learner.

Names follow TRL's ``GRPOConfig`` where the meaning is the same (``scale_rewards``,
``loss_type``, ``beta``, ``epsilon``, ``epsilon_high``); the paper's names (alpha, beta_KL,
G) stay the sweep axes of the run config.

Why the logged loss is near 0 at ``num_iterations = 1`` while the gradient is not: the
rollouts were sampled from the current policy, so the importance ratio
r_t = exp(logp_t - logp_old_t) is exactly 1 in value, and the surrogate's value is the
advantage-weighted mean of ones: the mean advantage, which group normalisation makes 0
for ``grpo`` and ``token_mean`` (for ``sequence_sum`` it is -mean_g A_g |Y_g|, non-zero
only through unequal completion lengths), plus beta times a KL that starts at 0 when the
policy equals the reference.
Its gradient is A * grad(logp_t) (grad r_t = r_t grad logp_t with r_t = 1): the paper's
mean_g A_g grad log p(Y_g). So watch reward and KL, not the loss value.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

ADVANTAGE_SCALINGS: dict[str, Callable[..., torch.Tensor]] = {}
LOSS_AGGREGATIONS: dict[str, Callable[..., torch.Tensor]] = {}


def register_scaling(name: str):
    def deco(fn):
        ADVANTAGE_SCALINGS[name] = fn
        return fn
    return deco


def register_aggregation(name: str):
    def deco(fn):
        LOSS_AGGREGATIONS[name] = fn
        return fn
    return deco


@register_scaling("group")
def _scale_group(centred: torch.Tensor, eps: float, rewards: torch.Tensor) -> torch.Tensor:
    """The paper and DeepSeekMath: divide by each group's std, A = (R - mean) / (std + eps)."""
    return centred / (group_std(rewards)[:, None] + eps)


@register_scaling("batch")
def _scale_batch(centred: torch.Tensor, eps: float, rewards: torch.Tensor) -> torch.Tensor:
    """One std over the whole batch (TRL ``scale_rewards="batch"``; less noisy for small G)."""
    std = rewards.flatten().std(unbiased=False) if rewards.numel() > 1 else rewards.new_zeros(())
    return centred / (std + eps)


@register_scaling("none")
def _scale_none(centred: torch.Tensor, eps: float, rewards: torch.Tensor) -> torch.Tensor:
    """Dr. GRPO (Liu et al., 2025): no std division, which biases towards easy/hard prompts."""
    return centred


def group_std(rewards: torch.Tensor) -> torch.Tensor:
    """Population std per group (row) of a (prompts, G) reward matrix."""
    return rewards.std(dim=1, unbiased=False) if rewards.shape[1] > 1 else rewards.new_zeros(len(rewards))


@dataclass(frozen=True)
class Advantages:
    """(prompts, G) advantages, which groups are kept, and which had zero reward spread."""

    values: torch.Tensor
    keep: torch.Tensor
    zero_std: torch.Tensor


def group_advantages(rewards: torch.Tensor, scale_rewards: str = "group", eps: float = 1e-4,
                     zero_std_groups: str = "keep") -> Advantages:
    """A = (R - mean_group) / (std + eps) per prompt's group of G completions.

    ``zero_std_groups``: ``keep`` (advantage 0: no signal, but the KL term still acts) or
    ``drop`` (the group leaves the loss altogether, as DAPO's dynamic sampling filter).
    """
    if rewards.ndim != 2:
        raise ValueError(f"rewards must be (prompts, G), got shape {tuple(rewards.shape)}")
    if scale_rewards not in ADVANTAGE_SCALINGS:
        raise ValueError(f"scale_rewards={scale_rewards!r}: one of {', '.join(ADVANTAGE_SCALINGS)}")
    if zero_std_groups not in ("keep", "drop"):
        raise ValueError(f"zero_std_groups={zero_std_groups!r}: keep or drop")
    rewards = rewards.to(torch.float64)
    centred = rewards - rewards.mean(dim=1, keepdim=True)
    values = ADVANTAGE_SCALINGS[scale_rewards](centred, eps, rewards)
    zero = torch.isclose(group_std(rewards), torch.zeros(len(rewards), dtype=rewards.dtype))
    values = torch.where(zero[:, None], torch.zeros_like(values), values)
    keep = ~zero if zero_std_groups == "drop" else torch.ones_like(zero)
    return Advantages(values=values, keep=keep, zero_std=zero)


def block_advantages(passed: torch.Tensor, n_blocks: int, scale_rewards: str = "group",
                     eps: float = 1e-4) -> torch.Tensor:
    """(prompts, G, n_blocks) per-opening advantages from the openings each answer passed.

    Block b of completion g is verified (1) when g got through more than b openings before
    its first failing waypoint, else 0. Each (prompt, block) column of G indicators is made
    group-relative like the scalar reward (same ``scale_rewards``; a column with no spread
    gets 0), so a block is credited only against the other answers' same block: the rows
    that passed opening b where its siblings failed are pushed up, whatever came after.
    """
    if passed.ndim != 2:
        raise ValueError(f"passed must be (prompts, G), got shape {tuple(passed.shape)}")
    if n_blocks < 1:
        raise ValueError(f"n_blocks={n_blocks}: must be >= 1")
    p, g = passed.shape
    verified = (passed.to(torch.int64)[..., None] > torch.arange(n_blocks)).to(torch.float64)  # (P, G, B)
    columns = verified.permute(0, 2, 1).reshape(p * n_blocks, g)
    values = group_advantages(columns, scale_rewards, eps).values
    return values.reshape(p, n_blocks, g).permute(0, 2, 1)


def token_advantages(lines: list[int], sequence: float, blocks: torch.Tensor | list[float],
                     per_opening: int, weight: float) -> list[float]:
    """Per completion token: ``(1 - weight) A + weight A_block`` for the block its row is in.

    ``lines[t]``: the answer line token t is on (0 the header, i >= 1 row i); rows
    (b K + 1 .. (b + 1) K) are block b; tokens past the last block (the end of turn) belong
    to it. Header tokens keep the sequence advantage A.
    """
    blocks = [float(b) for b in blocks]
    last = len(blocks) - 1
    out = []
    for line in lines:
        if line <= 0:
            out.append(float(sequence))
            continue
        b = min((line - 1) // max(1, per_opening), last)
        out.append((1.0 - weight) * float(sequence) + weight * blocks[b])
    return out


def k3_kl(logp: torch.Tensor, ref_logp: torch.Tensor) -> torch.Tensor:
    """Per-token k3 estimator of KL(p || p_ref) (Schulman 2020): exp(d) - d - 1, d = ref - logp.

    Unbiased, never negative, exactly 0 where the policy equals the reference."""
    d = ref_logp - logp
    return torch.exp(d) - d - 1


@register_aggregation("sequence_sum")
def _agg_sequence_sum(per_token: torch.Tensor, mask: torch.Tensor, max_len: int) -> torch.Tensor:
    """The paper: sum over each completion's tokens (log p(Y) is a sum), mean over completions."""
    return (per_token * mask).sum(-1).mean()


@register_aggregation("grpo")
def _agg_grpo(per_token: torch.Tensor, mask: torch.Tensor, max_len: int) -> torch.Tensor:
    """DeepSeekMath / TRL ``loss_type="grpo"``: mean over each completion's tokens, then over completions."""
    return ((per_token * mask).sum(-1) / mask.sum(-1).clamp(min=1)).mean()


@register_aggregation("token_mean")
def _agg_token_mean(per_token: torch.Tensor, mask: torch.Tensor, max_len: int) -> torch.Tensor:
    """DAPO / TRL ``loss_type="bnpo"``: every token of the batch weighs the same."""
    return (per_token * mask).sum() / mask.sum().clamp(min=1)


@register_aggregation("dr_grpo")
def _agg_dr_grpo(per_token: torch.Tensor, mask: torch.Tensor, max_len: int) -> torch.Tensor:
    """Dr. GRPO / TRL ``loss_type="dr_grpo"``: sum over tokens / (completions x max length)."""
    return (per_token * mask).sum() / (per_token.shape[0] * max_len)


@dataclass(frozen=True)
class LossOutput:
    loss: torch.Tensor
    kl: float
    clip_low: float
    clip_high: float


def policy_loss(logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor,
                mask: torch.Tensor, *, ref_logp: torch.Tensor | None = None, beta: float = 0.0,
                epsilon: float = 0.2, epsilon_high: float | None = None,
                loss_type: str = "sequence_sum", max_completion_length: int | None = None) -> LossOutput:
    """Clipped surrogate plus beta * k3 KL, aggregated by ``loss_type``.

    logp / old_logp / ref_logp: (B, T) per-token log-probs of the sampled tokens under the
    policy being trained, the policy that sampled them, and the frozen SFT reference;
    advantages: (B,), or (B, T) per token (``grpo.block_credit``); mask: (B, T), 1 on completion tokens. per-token loss
    = -min(r A, clip(r, 1 - epsilon, 1 + epsilon_high) A) + beta * KL_t.
    """
    if loss_type not in LOSS_AGGREGATIONS:
        raise ValueError(f"loss_type={loss_type!r}: one of {', '.join(LOSS_AGGREGATIONS)}")
    hi = epsilon if epsilon_high is None else epsilon_high
    mask = mask.to(logp.dtype)
    adv = advantages.to(logp.dtype)
    adv = adv[:, None] if adv.ndim == 1 else adv  # (B,): one per completion; (B, T): per token
    ratio = torch.exp(logp - old_logp)
    clipped = torch.clamp(ratio, 1 - epsilon, 1 + hi)
    per_token = -torch.min(ratio * adv, clipped * adv)
    kl_mean = 0.0
    if ref_logp is not None and beta != 0.0:
        kl = k3_kl(logp, ref_logp)
        per_token = per_token + beta * kl
        kl_mean = float((kl.detach() * mask).sum() / mask.sum().clamp(min=1))
    max_len = max_completion_length or int(mask.shape[1])
    loss = LOSS_AGGREGATIONS[loss_type](per_token, mask, max_len)
    with torch.no_grad():
        n = mask.sum().clamp(min=1)
        low = float((((ratio < 1 - epsilon) & (adv < 0)).to(mask.dtype) * mask).sum() / n)
        high = float((((ratio > 1 + hi) & (adv > 0)).to(mask.dtype) * mask).sum() / n)
    return LossOutput(loss=loss, kl=kl_mean, clip_low=low, clip_high=high)
