"""The one scoring pipeline for answers: text in, typed result with verdict and reward out.

answer text -> strict parse (:mod:`lmpolicy.parsing`) -> densify + verify
(:mod:`geomjax.scoring`, grouped: one lattice per scene, one kernel call per call) ->
:class:`ScoredAnswer`. Reward 0 for an unparsed answer is decided here, once, and every
consumer reads ``ScoredAnswer.reward``: evaluation, ``plot``/``record`` (through the
geometry half), SFT failure notes and the GRPO reward. Build a :class:`Scorer` from one
picklable :class:`~geomjax.scoring.ScoringConfig`; Ray workers rebuild it from the same.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from geomjax.scene import Scene
from geomjax.scoring import NO_PLAN, PlanInput, PlanScore, PlanScorer, ScoringConfig, as_plan


@dataclass(frozen=True, eq=False)
class ScoredAnswer:
    """One scored answer. ``text`` is None for plans given as waypoints or states.

    ``parse_ok`` is False for text that did not parse (``parse_reason`` says why, with a
    ``parse_detail``) and for a policy that returned no plan; ``plan`` holds the geometry
    (waypoints, dense states, verdict of docs/design.md#verdict) when there was something to verify.
    """

    text: str | None
    parse_ok: bool
    parse_reason: str | None
    parse_detail: str | None
    plan: PlanScore | None
    expected_rows: int

    @property
    def waypoints(self) -> np.ndarray | None:
        return None if self.plan is None else self.plan.waypoints

    @property
    def states(self) -> np.ndarray | None:
        return None if self.plan is None else self.plan.states

    @property
    def verdict(self) -> dict | None:
        return None if self.plan is None else self.plan.verdict

    @property
    def feasible(self) -> bool:
        return self.plan is not None and self.plan.feasible

    @property
    def reward(self) -> float:
        """The verifier's reward; 0 for an unparsed answer or no plan (docs/scoring.md)."""
        return 0.0 if self.plan is None else self.plan.reward

    @property
    def violation(self) -> str | None:
        """The first violation, or ``unparsed`` / ``no_plan``; None when feasible."""
        if self.verdict is not None:
            return self.verdict["violation"]
        return "unparsed" if self.text is not None else "no_plan"

    def note(self, prompts=None) -> str:
        """The failure note of this answer, as failure-driven SFT and retries write it.

        ``prompts`` (a PromptBuilder) supplies the configured note texts (``prompt.notes``).
        """
        from lmpolicy.prompts import failure_note

        write = prompts.failure_note if prompts is not None else failure_note
        if self.text is not None and not self.parse_ok:
            return write(parse_reason=self.parse_reason or "unparsed")
        if self.verdict is None:
            return write(parse_reason=(self.plan.reason if self.plan else None) or NO_PLAN)
        return write(self.verdict, n_waypoints=self.expected_rows)

    def to_json(self, decimals: int = 5, with_states: bool = False) -> dict:
        """The JSON fields evaluation records carry (answer, parse, waypoints, verdict, reward)."""
        out = {"answer": self.text, "parse_ok": self.parse_ok, "parse_reason": self.parse_reason,
               "parse_detail": self.parse_detail, "reward": self.reward}
        geometry = self.plan.to_json(decimals, with_states) if self.plan is not None else {
            "waypoints": None, "verdict": None, "reason": None}
        if with_states and self.plan is None:
            geometry["states"] = None
        out.update(geometry)
        return out


def expected_rows(scene: Scene) -> int:
    """K x openings: the rows a model must write for ``scene``."""
    return scene.waypoints_per_opening * len(scene.openings)


class Scorer:
    """Parse + densify + verify groups of answers; see the module docstring."""

    def __init__(self, cfg: ScoringConfig | None = None, prompts=None, plans: PlanScorer | None = None):
        self.cfg = cfg or ScoringConfig()
        self.plans = plans or PlanScorer(self.cfg)
        self.prompts = prompts

    def __getstate__(self) -> dict:
        return {"cfg": self.cfg, "prompts": self.prompts}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["cfg"], state["prompts"])

    @property
    def kernel_calls(self) -> int:
        return self.plans.verifier.kernel_calls

    def parse(self, scene: Scene, text: str):
        from lmpolicy.parsing import parse_waypoints

        return parse_waypoints(text, expected_rows(scene), tolerant=self.cfg.tolerant_parse)

    def score_texts(self, scene: Scene, texts: Sequence[str]) -> list[ScoredAnswer]:
        """The G answers to one scene: parsed, densified together, verified in one call."""
        return self.score_text_groups([(scene, texts)])[0]

    def score_plans(self, scene: Scene, plans: Sequence) -> list[ScoredAnswer]:
        """Plans (waypoint arrays, PlanInputs, or None) of one scene, scored as a group."""
        return self.score_items([(scene, [_Item(plan=p) for p in plans])])[0]

    def score_text_groups(self, groups: Sequence[tuple[Scene, Sequence[str]]]) -> list[list[ScoredAnswer]]:
        """Many scenes' answer groups in one call (one kernel call in all)."""
        return self.score_items([(scene, [_Item(text=t) for t in texts]) for scene, texts in groups])

    def score_outputs(self, groups: Sequence[tuple[Scene, Sequence]]) -> list[list[ScoredAnswer]]:
        """PolicyOutputs (text, waypoints, states, or nothing with a reason) per scene."""
        items = []
        for scene, outs in groups:
            row = []
            for out in outs:
                if out.text is not None:
                    row.append(_Item(text=out.text))
                elif out.waypoints is not None:
                    row.append(_Item(plan=PlanInput(waypoints=np.asarray(out.waypoints, float))))
                elif out.states is not None:
                    row.append(_Item(plan=PlanInput(states=np.asarray(out.states, float))))
                else:
                    row.append(_Item(plan=PlanInput(reason=out.reason or NO_PLAN)))
            items.append((scene, row))
        return self.score_items(items)

    def score_items(self, groups: Sequence[tuple[Scene, Sequence[_Item]]]) -> list[list[ScoredAnswer]]:
        parsed_groups, plan_groups = [], []
        for scene, items in groups:
            rows, plans = [], []
            for item in items:
                if item.text is not None:
                    result = self.parse(scene, item.text)
                    rows.append((item.text, result.ok, None if result.ok else str(result.reason),
                                 result.detail or None))
                    plans.append(PlanInput(waypoints=result.waypoints) if result.ok else None)
                else:
                    plan = as_plan(item.plan)
                    rows.append((None, plan.waypoints is not None or plan.states is not None, None, None))
                    plans.append(plan)
            parsed_groups.append(rows)
            plan_groups.append((scene, plans))
        live = [(scene, [p for p in plans if p is not None]) for scene, plans in plan_groups]
        scored = self.plans.score_groups(live)
        out = []
        for (scene, plans), rows, group in zip(plan_groups, parsed_groups, scored, strict=True):
            it = iter(group)
            answers = []
            for (text, ok, reason, detail), plan in zip(rows, plans, strict=True):
                score = next(it) if plan is not None else None
                answers.append(ScoredAnswer(text=text, parse_ok=ok, parse_reason=reason,
                                            parse_detail=detail, plan=score,
                                            expected_rows=expected_rows(scene)))
            out.append(answers)
        return out


@dataclass(frozen=True)
class _Item:
    text: str | None = None
    plan: object = None


def scorer_from_cfg(cfg: Mapping, tolerant_parse: bool | None = None) -> Scorer:
    """A Scorer from a composed command config (verifier, reward, densify, prompt groups)."""
    from lmpolicy.prompts import PromptBuilder

    scoring = ScoringConfig.from_cfg(cfg, tolerant_parse=tolerant_parse)
    prompt = cfg.get("prompt") if hasattr(cfg, "get") else None
    if prompt is not None:
        from omegaconf import DictConfig, OmegaConf

        prompt = OmegaConf.to_container(prompt, resolve=True) if isinstance(prompt, DictConfig) else prompt
    return Scorer(scoring, PromptBuilder(prompt) if prompt is not None else None)
