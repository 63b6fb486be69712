"""Verifier-guided decoding (lmpolicy/guided.py): the search over per-opening blocks."""

from __future__ import annotations

import random
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import SFT_DEMO, sft_scene

from geomjax.scene import parse_scene
from lmpolicy.answer_scoring import Scorer
from lmpolicy.generation import Completion
from lmpolicy.guided import GuidedConfig, GuidedDecoder, GuidedError, level_pass_rates
from lmpolicy.parsing import parse_waypoints
from lmpolicy.prompts import PromptBuilder

SCENE = parse_scene(sft_scene(0))  # two walls, K = 1: a small lattice, so the tests stay quick
K = SCENE.waypoints_per_opening
GOOD = np.asarray(SFT_DEMO, float)


def block(rows: np.ndarray) -> str:
    return "".join(",".join(f"{v:.4f}" for v in r) + "\n" for r in rows)


class Planted:
    """A block sampler: at each level, sample j is the certificate's block when ``good(level, j)``,
    else that block moved into the wall's lower block (a pose collision)."""

    def __init__(self, good):
        self.good, self.calls = good, []

    def __call__(self, messages, prefill, rows, n, seed):
        level = rows // K - 1
        assert prefill.startswith("x,y,phi\n") and prefill.count("\n") - 1 == level * K
        self.calls.append((level, n, seed))
        out = []
        for j in range(n):
            rows_ = GOOD[level * K:(level + 1) * K].copy()
            if not self.good(level, j, len(self.calls)):
                wall = SCENE.obstacles[2 * level]
                rows_[K // 2, :2] = [sum(wall.x) / 2, (wall.y[0] + wall.y[1]) / 2]
            out.append(Completion(text=prefill + block(rows_), n_tokens=10 * K, finished=True))
        return out


@pytest.fixture(scope="module")
def scorer():
    return Scorer()


def decoder(scorer, sample, **cfg):
    return GuidedDecoder(GuidedConfig(**cfg), PromptBuilder(), scorer, sample=sample)


def test_the_search_finds_the_feasible_answer_and_stops_there(scorer):
    sample = Planted(lambda level, j, call: j == 3)  # one good block in each round of 8
    got = decoder(scorer, sample, n=8, beam=2, budget=48).solve(SCENE)
    assert got.feasible
    assert parse_waypoints(got.text, len(GOOD)).ok
    np.testing.assert_allclose(parse_waypoints(got.text, len(GOOD)).waypoints, GOOD, atol=1e-4)
    assert scorer.score_texts(SCENE, [got.text])[0].feasible  # the same scorer as every row
    # one round at level 1; at the last level the first beam's samples already hold the answer
    assert [c[0] for c in sample.calls] == [0, 1] and got.blocks_sampled == 16
    assert [lv["feasible"] for lv in got.levels] == [1, 1]
    assert got.tokens_sampled == 16 * 10 * K


def test_without_a_feasible_block_it_spends_the_level_budget_and_answers_anyway(scorer):
    sample = Planted(lambda level, j, call: level != 1 or call >= 6)  # level 2 good only late
    got = decoder(scorer, sample, n=4, beam=1, budget=40).solve(SCENE)
    levels = [c[0] for c in sample.calls]
    assert levels.count(1) >= 2  # level 2 was sampled again (a new round, new seeds)
    assert len({c[2] for c in sample.calls}) == len(sample.calls)
    assert got.blocks_sampled <= 40
    never = decoder(scorer, Planted(lambda *_: False), n=4, beam=2, budget=24).solve(SCENE)
    assert not never.feasible and never.blocks_sampled <= 24
    assert parse_waypoints(never.text, len(GOOD)).ok  # a complete CSV answer all the same
    rates = level_pass_rates([got, never])
    assert [r["level"] for r in rates] == [1, 2] and rates[0]["searches"] == 2


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 6), beam=st.integers(1, 3), budget=st.integers(2, 40), seed=st.integers(0, 99))
def test_the_budget_is_never_exceeded(n, beam, budget, seed):
    rng = random.Random(seed)
    beam = min(beam, n)

    class FakePlans:  # feasibility by coin flip: the search logic alone
        def score_groups(self, groups, to_goal=True):
            return [[SimpleNamespace(verdict={"feasible": rng.random() < 0.2, "cost": rng.random(),
                                              "first_fail_waypoint": 1}) for _ in plans]
                    for _, plans in groups]

    fake = SimpleNamespace(plans=FakePlans())
    sample = Planted(lambda *_: True)
    got = GuidedDecoder(GuidedConfig(n=n, beam=beam, budget=budget), PromptBuilder(), fake,
                        sample=sample).solve(SCENE)
    assert got.blocks_sampled == sum(c[1] for c in sample.calls) <= budget
    assert all(c[1] <= n for c in sample.calls)
    assert parse_waypoints(got.text, len(GOOD)).ok  # every level got a block


def test_bad_settings_name_the_setting():
    with pytest.raises(GuidedError, match="decoding.beam=0"):
        GuidedConfig(beam=0)
    with pytest.raises(GuidedError, match="decoding.temperature"):
        GuidedConfig.from_cfg({"name": "guided", "temperature": 0})
    with pytest.raises(GuidedError, match=r"decoding.beam=3: must be <= decoding.n=2"):
        GuidedConfig(n=2, beam=3)
    with pytest.raises(GuidedError, match=r"decoding.budget=1: smaller than one block per opening"):
        decoder(None, Planted(lambda *_: True), n=1, beam=1, budget=1).solve(SCENE)  # 2 openings
    bare = SCENE.model_copy(update={"openings": []})
    with pytest.raises(GuidedError, match="no openings"):
        decoder(None, Planted(lambda *_: True)).solve(bare)


def test_the_tiny_model_searches_end_to_end(scorer):
    """The model's own sampler (HF generate, one call per kept prefix and round)."""
    from support import tiny_model_cfg

    from lmpolicy.loading import load_model

    loaded = load_model(tiny_model_cfg())
    dec = GuidedDecoder(GuidedConfig(n=2, beam=1, budget=6), PromptBuilder(), scorer, loaded=loaded,
                        generation={"max_new_tokens": "auto", "tokens_per_row": 6, "margin_tokens": 2})
    got = dec.solve(SCENE)
    assert got.blocks_sampled == 6 and got.text.startswith("x,y,phi\n")  # noise: every level sampled
    # level 1: two rounds of 2 (nothing feasible), leaving one round of 2 for level 2
    assert [(lv["sampled"], lv["rounds"]) for lv in got.levels] == [(4, 2), (2, 1)] and got.tokens_sampled > 0
    assert not scorer.score_texts(SCENE, [got.text])[0].feasible


def test_eval_decoding_guided_is_a_row_of_its_own(tmp_path):
    """`narrowpass eval policy=llm decoding=guided`: the search's answer is scored like any
    other; the record keeps the blocks and tokens it sampled, the metrics their means."""
    import json

    from narrowpass.commands.eval import cmd_eval

    scenes = tmp_path / "s.jsonl"
    scenes.write_text(json.dumps(sft_scene(0)) + "\n" + json.dumps(sft_scene(1)) + "\n")
    cmd_eval(["policy=llm", "model=tiny", "decoding=guided", "decoding.n=2", "decoding.budget=4",
              "generation.max_new_tokens=auto", "generation.tokens_per_row=6", "generation.margin_tokens=2",
              f"scenes={scenes}", f"out={tmp_path / 'e'}", "eval.figures=0"])
    row = tmp_path / "e" / "llm+guided"
    records = [json.loads(line) for line in (row / "scenes.jsonl").read_text().splitlines()]
    assert len(records) == 2
    for rec in records:
        info = rec["attempts"][0]["info"]
        assert 1 <= info["blocks_sampled"] <= 4 and info["new_tokens"] > 0 and len(info["levels"]) >= 1
    metrics = json.loads((row / "metrics.json").read_text())["by_split"]["all"]
    assert metrics["blocks_per_scene"] == sum(r["attempts"][0]["info"]["blocks_sampled"] for r in records) / 2
    assert metrics["tokens_per_scene"] > 0
    with pytest.raises(Exception, match="decoding"):
        cmd_eval(["policy=llm", "model=tiny", "decoding=beam", f"scenes={scenes}", f"out={tmp_path / 'x'}"])
    from narrowpass.cli import main

    assert main(["eval", "policy=llm", "model=tiny", "decoding=guided", "decoding.budget=1",
                 f"scenes={scenes}", f"out={tmp_path / 'y'}"]) == 2  # one line, before the model loads
    assert not (tmp_path / "y").exists()


@given(seed=st.integers(0, 2**31), level=st.integers(0, 8), beam=st.integers(0, 8))
@settings(max_examples=50, deadline=None)
def test_block_seeds_fit_a_generation_seed_whatever_the_search_seed(seed, level, beam):
    """generation.seed is a signed 64-bit integer: a GRPO step's seed must not overflow it."""
    from lmpolicy.model_config import GenerationConfig

    decoder = GuidedDecoder(GuidedConfig(seed=seed), PromptBuilder(), None, sample=lambda *a: [])
    value = decoder._seed(parse_scene(sft_scene(0)), level, beam)
    assert 0 <= value < 2**40 and value * 1_000_003 + 64 < 2**63  # torch.manual_seed in generation
    assert GenerationConfig.from_cfg({"seed": value}).seed == value
    if seed == 0:  # small search seeds keep the seeds every measured guided row used
        digest = sum((i + 1) * ord(c) for i, c in enumerate(sft_scene(0)["id"])) % 1_000_003
        assert value == digest * 10_007 + level * 101 + beam
