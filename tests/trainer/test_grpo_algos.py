"""GRPO arithmetic against hand computations on fixed numbers, for every option."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from trainer.grpo_algos import (
    block_advantages,
    group_advantages,
    k3_kl,
    policy_loss,
    token_advantages,
)

R = torch.tensor([[1.0, 0.0, 0.5, 0.5], [0.2, 0.2, 0.2, 0.2]])


def test_group_scaling_matches_hand_numbers():
    adv = group_advantages(R, "group", eps=0.0)
    # group 0: mean 0.5, population std sqrt((0.25 + 0.25 + 0 + 0) / 4) = sqrt(0.125)
    s = math.sqrt(0.125)
    assert torch.allclose(adv.values[0], torch.tensor([0.5 / s, -0.5 / s, 0.0, 0.0], dtype=torch.float64))
    assert torch.equal(adv.values[1], torch.zeros(4, dtype=torch.float64))  # zero spread: advantage 0
    assert adv.zero_std.tolist() == [False, True] and adv.keep.tolist() == [True, True]


def test_batch_and_none_scaling_and_dropping_zero_std_groups():
    flat = R.flatten().to(torch.float64)
    batch_std = math.sqrt(((flat - flat.mean()) ** 2).mean().item())
    adv = group_advantages(R, "batch", eps=0.0)
    assert torch.allclose(adv.values[0], torch.tensor([0.5, -0.5, 0, 0], dtype=torch.float64) / batch_std)
    none = group_advantages(R, "none", zero_std_groups="drop")
    assert torch.allclose(none.values[0], torch.tensor([0.5, -0.5, 0, 0], dtype=torch.float64))
    assert none.keep.tolist() == [True, False]
    with pytest.raises(ValueError, match="scale_rewards"):
        group_advantages(R, "median")


def test_k3_is_zero_at_the_reference_and_positive_elsewhere():
    logp = torch.tensor([-1.0, -2.0])
    assert torch.equal(k3_kl(logp, logp), torch.zeros(2))
    ref = torch.tensor([-1.5, -1.0])
    d = ref - logp
    assert torch.allclose(k3_kl(logp, ref), torch.exp(d) - d - 1) and (k3_kl(logp, ref) > 0).all()


LOGP = torch.tensor([[-1.0, -2.0, -0.5], [-0.3, -0.7, 0.0]])
MASK = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
ADV = torch.tensor([1.0, -1.0])


@pytest.mark.parametrize("loss_type, expected", [
    # on-policy (ratio 1): per-token loss = -A; sequence 0 has 3 tokens, sequence 1 has 2
    ("sequence_sum", ((-1.0) * 3 + (1.0) * 2) / 2),
    ("grpo", (-1.0 + 1.0) / 2),
    ("token_mean", (-3.0 + 2.0) / 5),
    ("dr_grpo", (-3.0 + 2.0) / (2 * 3)),
])
def test_on_policy_loss_values_per_aggregation(loss_type, expected):
    out = policy_loss(LOGP, LOGP.detach(), ADV, MASK, loss_type=loss_type)
    assert out.loss.item() == pytest.approx(expected)
    assert out.clip_low == 0.0 and out.clip_high == 0.0


def test_gradient_is_advantage_times_grad_logp_even_when_the_loss_is_zero():
    logp = LOGP.clone().requires_grad_(True)
    out = policy_loss(logp, logp.detach(), ADV, MASK, loss_type="grpo")
    assert out.loss.item() == pytest.approx(0.0)
    out.loss.backward()
    # d/dlogp of -(A r)/n_tokens / B with r = 1: -A / (n_i * B)
    expected = torch.tensor([[-1 / 6, -1 / 6, -1 / 6], [1 / 4, 1 / 4, 0.0]])
    assert torch.allclose(logp.grad, expected)


def test_clipping_and_kl_term_by_hand():
    old = torch.zeros(1, 2)
    logp = torch.tensor([[math.log(1.5), math.log(0.5)]])  # ratios 1.5 and 0.5
    mask = torch.ones(1, 2)
    ref = torch.tensor([[0.0, 0.0]])
    pos = policy_loss(logp, old, torch.tensor([2.0]), mask, ref_logp=ref, beta=0.1, epsilon=0.2,
                      loss_type="sequence_sum")
    kl = k3_kl(logp, ref)
    # A > 0: min(1.5 A, 1.2 A) = 2.4 and min(0.5 A, 0.8 A) = 1.0
    assert pos.loss.item() == pytest.approx(-(2.4 + 1.0) + 0.1 * kl.sum().item())
    assert pos.clip_high == pytest.approx(0.5) and pos.clip_low == 0.0
    assert pos.kl == pytest.approx(kl.mean().item())
    neg = policy_loss(logp, old, torch.tensor([-2.0]), mask, epsilon=0.2, epsilon_high=0.3,
                      loss_type="sequence_sum")
    # A < 0: min(-3, -2.6) = -3 and min(-1, -1.6) = -1.6
    assert neg.loss.item() == pytest.approx(3.0 + 1.6)
    assert neg.clip_low == pytest.approx(0.5) and neg.clip_high == 0.0


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 3), st.integers(1, 5), st.integers(2, 40), st.floats(0.1, 30.0), st.integers(0, 2**31 - 1))
def test_selective_logprobs_equal_the_full_log_softmax(batch, length, vocab, scale, seed):
    """gather - logsumexp is log_softmax's chosen entries, in value and gradient, at any
    logit scale (large logits included)."""
    from trainer.grpo_batch import selective_logprobs

    gen = torch.Generator().manual_seed(seed)
    logits = (torch.randn(batch, length, vocab, generator=gen, dtype=torch.float64) * scale).requires_grad_(True)
    targets = torch.randint(0, vocab, (batch, length), generator=gen)
    ours = selective_logprobs(logits, targets)
    ref_logits = logits.detach().clone().requires_grad_(True)
    ref = torch.log_softmax(ref_logits, dim=-1).gather(-1, targets[..., None]).squeeze(-1)
    assert torch.allclose(ours, ref, atol=1e-10)
    weights = torch.randn(batch, length, generator=gen, dtype=torch.float64)
    (ours * weights).sum().backward()
    (ref * weights).sum().backward()
    assert torch.allclose(logits.grad, ref_logits.grad, atol=1e-10)


# ---- per-opening credit (grpo.block_credit) ------------------------------------------------

def _block_reference(passed: np.ndarray, n_blocks: int, eps: float) -> np.ndarray:
    """NumPy: per (prompt, block), the G indicators 'passed > b', centred and divided by
    their population std + eps; a column without spread is 0."""
    p, g = passed.shape
    out = np.zeros((p, g, n_blocks))
    for i in range(p):
        for b in range(n_blocks):
            v = (passed[i] > b).astype(float)
            std = v.std()
            out[i, :, b] = 0.0 if np.isclose(std, 0.0) else (v - v.mean()) / (std + eps)
    return out


@settings(max_examples=40, deadline=None)
@given(p=st.integers(1, 4), g=st.integers(1, 6), n_blocks=st.integers(1, 5), seed=st.integers(0, 10**6))
def test_block_advantages_match_numpy(p, g, n_blocks, seed):
    passed = np.random.default_rng(seed).integers(0, n_blocks + 1, size=(p, g))
    got = block_advantages(torch.tensor(passed), n_blocks, "group", 1e-4).numpy()
    np.testing.assert_allclose(got, _block_reference(passed, n_blocks, 1e-4), atol=1e-9)
    # blocks past every answer's progress carry nothing
    assert np.all(got[:, :, passed.max():] == 0.0) if passed.max() < n_blocks else True


def test_block_advantages_credit_the_opening_a_sibling_failed():
    adv = block_advantages(torch.tensor([[2, 1, 0, 2]]), 3)  # two answers passed both openings
    assert torch.all(adv[0, :, 2] == 0)  # nobody passed a third
    assert adv[0, 1, 0] > 0 > adv[0, 2, 0]  # answer 1 passed opening 1 where answer 2 failed
    assert adv[0, 1, 1] < 0 < adv[0, 0, 1]  # ... but not opening 2
    with pytest.raises(ValueError, match="n_blocks=0"):
        block_advantages(torch.zeros(1, 2), 0)


def test_token_advantages_follow_the_answer_lines():
    # header (line 0), rows 1-4 with K = 2: blocks 0, 0, 1, 1; the end of turn after row 4
    lines = [0, 0, 1, 1, 2, 3, 4, 5]
    got = token_advantages(lines, 1.0, [0.5, -2.0], 2, 0.25)
    assert got[:2] == [1.0, 1.0]
    assert got[2:5] == [0.75 + 0.125] * 3 and got[5:] == [0.75 - 0.5] * 3
    assert token_advantages(lines, 0.3, [9.0, 9.0], 2, 0.0) == [0.3] * len(lines)  # weight 0: the paper's


def test_per_token_advantages_reduce_to_the_sequence_loss_when_constant():
    logp = LOGP.clone().requires_grad_(True)
    flat = policy_loss(logp, logp.detach(), ADV, MASK, loss_type="sequence_sum")
    wide = policy_loss(logp, logp.detach(), ADV[:, None].expand_as(LOGP), MASK, loss_type="sequence_sum")
    assert flat.loss.item() == pytest.approx(wide.loss.item())
