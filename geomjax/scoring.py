"""The geometry half of the one scoring pipeline: plans in, densified states and verdicts out.

docs/scoring.md: answer text (or waypoints, or dense states) -> parse -> densify ->
verify -> a typed result. This module is everything after the parse; the text front
(:mod:`lmpolicy.answer_scoring`) adds parsing, reward 0 for unparsed answers and failure notes.
``narrowpass verify``, ``densify``, ``plot``, ``record``, evaluation, SFT notes and the
GRPO reward all come through here, so they cannot disagree.

Grouping is the point: the G answers to one scene are densified together (one lattice,
:meth:`Densifier.densify_many`, identical segments planned once) and every plan of a
call, whatever its scene, is verified in one kernel call. The whole thing is built from
one picklable :class:`ScoringConfig`, so a Ray actor rebuilds the same scorer from the
run's config (a scorer pickles as its config; caches are rebuilt on the other side).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from geomjax.config import plain_config
from geomjax.densify import DenseTrajectory, DensifyConfig
from geomjax.kernels import KernelConfig
from geomjax.scene import Scene
from geomjax.verifier import Case, RewardConfig, Verifier, VerifierConfig, kernel_config

NO_PLAN = "no plan"


@dataclass(frozen=True, eq=False)
class PlanInput:
    """One plan to score: ``waypoints`` (n, 3), densified first, or ``states`` (T, 3),
    verified as given; neither means the policy produced nothing (``reason`` says why)."""

    waypoints: np.ndarray | None = None
    states: np.ndarray | None = None
    reason: str | None = None

    def __post_init__(self) -> None:
        if self.waypoints is not None and self.states is not None:
            raise ValueError("a plan is waypoints or dense states, not both")


def as_plan(plan) -> PlanInput:
    """A PlanInput from a PlanInput, a (n, 3) waypoint array, or None (no plan)."""
    if isinstance(plan, PlanInput):
        return plan
    if plan is None:
        return PlanInput(reason=NO_PLAN)
    return PlanInput(waypoints=np.asarray(plan, dtype=np.float64).reshape(-1, 3))


@dataclass(frozen=True, eq=False)
class PlanScore:
    """A scored plan: what was given, the dense states it became, and the verdict.

    ``verdict`` is the verdict dict (docs/design.md#verdict) (``first_fail_waypoint`` present for waypoint plans),
    None when there was no plan; ``reward`` is then 0.
    """

    waypoints: np.ndarray | None
    states: np.ndarray | None
    verdict: dict | None
    dense: DenseTrajectory | None = None
    reason: str | None = None

    @property
    def feasible(self) -> bool:
        return bool(self.verdict is not None and self.verdict["feasible"])

    @property
    def reward(self) -> float:
        return 0.0 if self.verdict is None else float(self.verdict["reward"])

    def to_json(self, decimals: int = 5, with_states: bool = False) -> dict:
        """JSON-ready fields: waypoints, verdict, reason (and dense states on request)."""
        out = {"waypoints": _round(self.waypoints, decimals), "verdict": self.verdict,
               "reason": self.reason}
        if with_states:
            out["states"] = _round(self.states, decimals)
        return out


def _round(a: np.ndarray | None, decimals: int) -> list | None:
    return None if a is None else np.round(np.asarray(a, float), decimals).tolist()


def openings_passed(verdict: Mapping | None, n_openings: int, per_opening: int) -> int | None:
    """Openings a waypoint plan got through before its first failure (docs/densifier.md:
    ``first_fail_waypoint`` i means rows 1..i-1 were reached); None for a plan of dense
    states, which names no waypoint; 0 for no plan."""
    if verdict is None:
        return 0
    if verdict.get("feasible"):
        return n_openings
    fail = verdict.get("first_fail_waypoint")
    if fail is None:
        return None
    return min(n_openings, max(0, int(fail) - 1) // max(1, per_opening))


def progress_reward(reward: float, verdict: Mapping | None, n_openings: int, per_opening: int,
                    weight: float) -> float:
    """``(1 - weight) R + weight * passed / n_openings``: the paper's reward R = 1 / (1 + alpha C)
    blended with the share of openings passed before the first failing waypoint (GRPO's
    ``rollout.progress_weight``). A feasible plan scores 1 either way, and an answer that
    gets one opening further always scores more at the same violation cost."""
    if weight <= 0 or n_openings <= 0:
        return float(reward)
    passed = openings_passed(verdict, n_openings, per_opening) or 0
    return float((1.0 - weight) * reward + weight * passed / n_openings)


@dataclass(frozen=True)
class ScoringConfig:
    """Everything that decides a score: verifier, reward, densifier, parsing.

    One dtype: ``verifier.dtype`` is also the densifier's (one setting: docs/design.md#scoring).
    """

    verifier: VerifierConfig = field(default_factory=VerifierConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    densify: DensifyConfig = field(default_factory=DensifyConfig.local)  # the commands' default
    tolerant_parse: bool = False

    def __post_init__(self) -> None:
        if self.densify.dtype != self.verifier.dtype:
            object.__setattr__(self, "densify", replace(self.densify, dtype=self.verifier.dtype))

    @classmethod
    def from_cfg(cls, cfg: Mapping, tolerant_parse: bool | None = None) -> ScoringConfig:
        """From a composed command config holding ``verifier``, ``reward`` and ``densify``
        groups (each optional: defaults otherwise)."""
        plain = dict(plain_config(cfg))
        verifier = VerifierConfig.from_cfg(plain.get("verifier"))
        from dataclasses import asdict

        # Without a densify group: the commands' default, the local connector.
        densify = dict(plain.get("densify") or asdict(DensifyConfig.local()))
        densify["dtype"] = verifier.dtype
        return cls(verifier=verifier, reward=RewardConfig.from_cfg(plain.get("reward")),
                   densify=DensifyConfig.from_cfg(densify),
                   tolerant_parse=bool(tolerant_parse) if tolerant_parse is not None else False)

    def kernel_config(self) -> KernelConfig:
        return kernel_config(self.verifier, self.reward)


class PlanScorer:
    """Densify + verify groups of plans; one kernel call per :meth:`score_groups` call."""

    def __init__(self, cfg: ScoringConfig | None = None, densifier=None):
        self.cfg = cfg or ScoringConfig()
        self.kernel_cfg = self.cfg.kernel_config()
        self.verifier = Verifier(self.kernel_cfg, dtype=self.cfg.verifier.dtype)
        self._densifier = densifier

    def __getstate__(self) -> dict:  # a scorer travels as its config (Ray actors, workers)
        return {"cfg": self.cfg}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["cfg"])

    @property
    def densifier(self):
        """The densifier, built on first use (a lattice per scene is costly; states need none)."""
        if self._densifier is None:
            from geomjax.densify import Densifier

            self._densifier = Densifier(self.cfg.densify, self.kernel_cfg)
        return self._densifier

    def score_plans(self, scene: Scene, plans: Sequence) -> list[PlanScore]:
        """Score a group of plans of one scene (PlanInputs, waypoint arrays, or None)."""
        return self.score_groups([(scene, plans)])[0]

    def score_groups(self, groups: Sequence[tuple[Scene, Sequence]], *, to_goal: bool = True
                     ) -> list[list[PlanScore]]:
        """Score many groups: each scene's waypoint plans densified together, then every
        plan of every group verified in a single kernel call. ``to_goal=False`` scores
        waypoint plans as prefixes: start -> their last waypoint, no segment to the goal."""
        prepared: list[list[tuple[PlanInput, DenseTrajectory | None, np.ndarray | None]]] = []
        cases: list[Case] = []
        for scene, plans in groups:
            inputs = [as_plan(p) for p in plans]
            wanted = [k for k, p in enumerate(inputs) if p.waypoints is not None]
            denses = dict(zip(wanted, self.densifier.densify_many(
                scene, [inputs[k].waypoints for k in wanted], to_goal=to_goal), strict=True)) if wanted else {}
            rows = []
            for k, plan in enumerate(inputs):
                dense = denses.get(k)
                states = dense.states if dense is not None else (
                    None if plan.states is None else np.asarray(plan.states, np.float64).reshape(-1, 3))
                if states is not None:
                    cases.append(Case(scene, states, None if dense is None else dense.segment))
                rows.append((plan, dense, states))
            prepared.append(rows)
        verdicts = iter(self.verifier.verify(cases))
        out = []
        for rows in prepared:
            scored = []
            for plan, dense, states in rows:
                verdict = next(verdicts) if states is not None else None
                scored.append(PlanScore(waypoints=plan.waypoints, states=states, verdict=verdict,
                                        dense=dense, reason=plan.reason if verdict is None else None))
            out.append(scored)
        return out
