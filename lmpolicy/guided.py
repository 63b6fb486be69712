"""Verifier-guided decoding: an answer searched block by block, each prefix checked by geometry.

An answer is a header and one block of K rows per opening. Every prefix of blocks is itself
a checkable partial plan (start -> the waypoints so far, through the local connector:
:meth:`geomjax.scoring.PlanScorer.score_groups` with ``to_goal=False``), and since the
connector plans each segment on its own, a prefix that fails fails every answer that
continues it. So the decoder samples ``n`` candidate blocks for each kept prefix, verifies
all candidates of a level in one scorer call, keeps the ``beam`` best (feasible first, then
the lowest violation cost, then the furthest first failure), and continues from them. It
stops at the first fully feasible answer, or when the budget of sampled blocks is spent;
the answer it returns is an ordinary CSV answer, scored by the same scorer as every other
row (guided rows never replace the plain-decoding rows of Table 1).

Each block is sampled with the answer so far as the prefill and exactly K more rows
(``generation.exact_rows`` for the block: the row count is the search's, the rows' numbers
the model's). Sampling seeds depend on (seed, scene, level, beam), so a search is
reproducible and independent of its batch mates.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from geomjax.config import config_from_mapping, setting
from geomjax.errors import UserError
from geomjax.scene import Scene
from lmpolicy.parsing import HEADER, parse_waypoints


class GuidedError(UserError):
    """Guided-decoding settings that cannot work; the message names the setting."""


@dataclass(frozen=True)
class GuidedConfig:
    """Guided decoding (lmpolicy/guided.py), the ``decoding`` group's ``guided`` option."""

    name: str = setting("guided", "the decoding group's option (plain: one answer from `generation`)")
    n: int = setting(8, "candidate blocks (K rows) sampled for each kept prefix at each level")
    beam: int = setting(2, "prefixes kept after each level (feasible first, then lowest violation cost)")
    budget: int = setting(64, "sampled blocks per scene at most (the search stops there)")
    temperature: float = setting(1.0, "sampling temperature of the candidate blocks")
    top_p: float = setting(1.0, "nucleus sampling of the candidate blocks (1: off)")
    top_k: int = setting(0, "keep the k most likely tokens when sampling (0: off)")
    seed: int = setting(0, "sampling seed: block samples depend on (seed, scene, level, beam)")

    def __post_init__(self) -> None:
        for key, ok, want in (("n", self.n >= 1, ">= 1"), ("beam", self.beam >= 1, ">= 1"),
                              ("budget", self.budget >= 1, ">= 1"),
                              ("temperature", self.temperature > 0, "> 0"),
                              ("top_p", 0 < self.top_p <= 1, "in (0, 1]"), ("top_k", self.top_k >= 0, ">= 0")):
            if not ok:
                raise GuidedError(f"decoding.{key}={getattr(self, key)!r}: must be {want}")
        if self.beam > self.n:
            raise GuidedError(f"decoding.beam={self.beam}: must be <= decoding.n={self.n} (a level keeps "
                              "at most the blocks one prefix samples)")

    def check_scene(self, scene: Scene) -> None:
        """A search needs one block per opening at least: refused, naming the setting or scene."""
        n_open = len(scene.openings)
        if n_open == 0:
            raise GuidedError(f"scene {scene.id}: no openings (decoding=guided searches one block per "
                              "opening; use decoding=plain)")
        if self.budget < n_open:
            raise GuidedError(f"decoding.budget={self.budget}: smaller than one block per opening "
                              f"(scene {scene.id} has {n_open})")

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> GuidedConfig:
        return config_from_mapping(cls, cfg, "decoding", GuidedError)


@dataclass
class Candidate:
    """A prefix: the answer text so far (header and whole blocks) and its partial verdict."""

    text: str
    feasible: bool = True
    cost: float = 0.0
    first_fail: int | None = None

    def rank(self) -> tuple:
        return (not self.feasible, self.cost, -(self.first_fail or 10**9))


@dataclass
class GuidedResult:
    """What one search returns: the answer and how it was found."""

    text: str
    feasible: bool
    blocks_sampled: int
    tokens_sampled: int
    seconds: float
    levels: list[dict] = field(default_factory=list)  # per level: sampled, parsed, feasible prefixes


def _block_sampler(loaded: Any, engine: Any, gen_base: Mapping[str, Any]):
    """(messages, prefill, total rows, n, seed) -> n completions of exactly the remaining rows."""
    from lmpolicy.generation import generate_detailed

    def sample(messages, prefill: str, rows: int, n: int, seed: int):
        gen = {**gen_base, "do_sample": True, "exact_rows": True, "seed": int(seed), "prefill": prefill,
               "batch_size": max(int(gen_base.get("batch_size") or 1), n)}
        return generate_detailed(loaded, [messages], gen, n, expected_rows=rows, prefill=prefill,
                                 engine=engine)[0]

    return sample


class GuidedDecoder:
    """Searches one answer per scene (see the module docstring).

    ``scorer`` is an :class:`lmpolicy.answer_scoring.Scorer`; ``prompts`` the
    :class:`lmpolicy.prompts.PromptBuilder` the policy was trained with; ``sample`` a block
    sampler (tests plant one; by default the model's, on its engine when one is given).
    """

    def __init__(self, cfg: GuidedConfig, prompts: Any, scorer: Any, *, loaded: Any = None,
                 engine: Any = None, generation: Mapping[str, Any] | None = None, sample=None):
        self.cfg, self.prompts, self.scorer = cfg, prompts, scorer
        gen = {k: v for k, v in dict(generation or {}).items()}
        gen.update(temperature=cfg.temperature, top_p=cfg.top_p, top_k=cfg.top_k)
        self.sample = sample or _block_sampler(loaded, engine, gen)

    def _seed(self, scene: Scene, level: int, beam: int) -> int:
        digest = sum((i + 1) * ord(c) for i, c in enumerate(scene.id)) % 1_000_003
        # below 2**40: the sampler seeds torch with seed * 1_000_003 + batch, which must stay a
        # signed 64-bit integer (search seeds below ~100 give the same values as without the bound)
        return ((self.cfg.seed * 1_000_003 + digest) * 10_007 + level * 101 + beam) % (2**40)

    def _check(self, scene: Scene, texts: Sequence[str], rows: int, last: bool) -> list[Candidate]:
        """Verify candidate prefixes of ``rows`` rows (the whole answer at the last level)."""
        parsed = [parse_waypoints(t, rows) for t in texts]
        out = [Candidate(t, feasible=False, cost=float("inf")) for t in texts]
        ok = [k for k, p in enumerate(parsed) if p.ok]
        if not ok:
            return out
        plans = [parsed[k].waypoints for k in ok]
        scored = self.scorer.plans.score_groups([(scene, plans)], to_goal=last)[0]
        for k, s in zip(ok, scored, strict=True):
            v = s.verdict or {}
            out[k] = Candidate(texts[k], feasible=bool(v.get("feasible")), cost=float(v.get("cost", 0.0)),
                               first_fail=v.get("first_fail_waypoint"))
        return out

    def solve(self, scene: Scene, note: str | None = None) -> GuidedResult:
        """Search one answer for ``scene``. A level samples rounds of ``n`` blocks per kept
        prefix until one of its candidates is feasible or its share of the budget is spent
        (enough stays for one round at each later level); the last level stops at the first
        feasible answer. Candidates are verified as they come, one scorer call per prefix's
        samples."""
        t0 = time.perf_counter()
        cfg, k = self.cfg, scene.waypoints_per_opening
        cfg.check_scene(scene)
        n_open = len(scene.openings)
        messages = self.prompts.messages(scene, note)
        beams = [Candidate(HEADER + "\n")]
        sampled = tokens = 0
        levels: list[dict] = []
        final: Candidate | None = None
        for level in range(n_open):
            last = level == n_open - 1
            rows = (level + 1) * k
            reserve = (n_open - level - 1) * cfg.n * cfg.beam
            seen: dict[str, Candidate] = {}
            drawn = rounds = 0
            while True:
                allowed = cfg.budget - sampled - reserve
                if rounds == 0:  # every level gets at least one block while any budget is left
                    allowed = max(allowed, min(1, cfg.budget - sampled))
                if allowed < 1:
                    break
                texts: list[str] = []
                for b, prefix in enumerate(beams):
                    n = min(cfg.n, allowed - len(texts))
                    if n < 1:
                        break
                    outs = self.sample(messages, prefix.text, rows, n,
                                       self._seed(scene, level, b) + 7919 * rounds)
                    sampled += n
                    drawn += n
                    tokens += sum(int(o.n_tokens) for o in outs)
                    block = [o.text.rstrip("\n") + "\n" for o in outs]
                    texts += block
                    fresh = [t for t in dict.fromkeys(block) if t not in seen]
                    for cand in self._check(scene, fresh, rows, last):
                        seen[cand.text] = cand
                    if last and any(c.feasible for c in seen.values()):
                        break  # a whole feasible answer: the search is over
                rounds += 1
                if any(c.feasible for c in seen.values()):
                    break
            cands = sorted(seen.values(), key=Candidate.rank)
            levels.append({"level": level + 1, "sampled": drawn, "rounds": rounds, "unique": len(cands),
                           "parsed": sum(c.cost != float("inf") for c in cands),
                           "feasible": sum(c.feasible for c in cands)})
            if last:
                final = cands[0] if cands else None
                break
            beams = [c for c in cands[: cfg.beam] if c.cost != float("inf")] or beams[:1]
        text = (final.text if final is not None else beams[0].text).rstrip("\n")
        return GuidedResult(text=text, feasible=bool(final is not None and final.feasible),
                            blocks_sampled=sampled, tokens_sampled=tokens,
                            seconds=time.perf_counter() - t0, levels=levels)


def level_pass_rates(results: Sequence[GuidedResult]) -> list[dict]:
    """Per level over many searches: candidates sampled, parsed and feasible (their share)."""
    depth = max((len(r.levels) for r in results), default=0)
    out = []
    for i in range(depth):
        rows = [r.levels[i] for r in results if len(r.levels) > i]
        sampled = sum(r["unique"] for r in rows)
        feasible = sum(r["feasible"] for r in rows)
        out.append({"level": i + 1, "searches": len(rows), "candidates": sampled, "feasible": feasible,
                    "feasible_share": feasible / sampled if sampled else None,
                    "searches_with_a_feasible_prefix": sum(r["feasible"] > 0 for r in rows)})
    return out


__all__ = ["GuidedConfig", "GuidedDecoder", "GuidedError", "GuidedResult", "level_pass_rates"]
