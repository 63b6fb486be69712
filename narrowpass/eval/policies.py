"""Policies for evaluation behind one interface: an LLM, the expert, classical planners.

The harness (:mod:`narrowpass.eval.harness`) asks a policy for a batch of scenes at once (an
LLM generates in batches; planners run one scene after another) and then does the same
thing with every answer: parse text, densify waypoints, verify dense states. So a policy
says *what* it produced, never whether it is feasible:

* text (``llm``): the raw answer, parsed strictly by the harness;
* waypoints (``expert``, ``straight``): K per opening, densified by the harness;
* dense states (``prm_subgoal``, ``astar_full``, ``rrtconnect``): verified as given.

A policy that produced nothing (a planner out of time) says why in ``reason``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from geomjax.errors import UsageError
from geomjax.scene import Scene
from geomjax.se2 import wrap


@dataclass
class PolicyOutput:
    """What a policy produced for one scene (exactly one of text / waypoints / states,
    or none of them with a ``reason``)."""

    text: str | None = None
    waypoints: np.ndarray | None = None
    states: np.ndarray | None = None
    reason: str | None = None
    plan_seconds: float = 0.0
    info: dict = field(default_factory=dict)


class Policy(Protocol):
    """``answer(scenes, notes)``: one output per scene, in order. ``notes[i]`` is the
    failure note of a previous attempt (verifier-feedback retries) or None."""

    name: str
    kind: str  # "text", "waypoints" or "states"

    def answer(self, scenes: Sequence[Scene], notes: Sequence[str | None]) -> list[PolicyOutput]:
        ...


# Interpolated steps use this fraction of the C4 limits, so float32 rounding can never
# turn a step at exactly the limit into a C4 failure.
STEP_FRACTION = 0.98


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def straight_waypoints(scene: Scene) -> np.ndarray:
    """K x openings poses evenly spaced on the segment start -> goal (heading wrapped).

    The lower bound of the table: it ignores the walls entirely.
    """
    n = scene.waypoints_per_opening * len(scene.openings)
    start, goal = np.asarray(scene.start, float), np.asarray(scene.goal, float)
    dphi = wrap(float(goal[2] - start[2]))
    fractions = np.arange(1, n + 1) / (n + 1)
    out = start[None, :] + fractions[:, None] * np.array([goal[0] - start[0],
                                                         goal[1] - start[1], dphi])
    out[:, 2] = wrap(out[:, 2])
    return out


class StraightPolicy:
    """The lower bound: the straight line from start to goal, ignoring the walls.

    By default the dense straight line at the step limit (``planner.through_densifier:
    false``), verified as is: success only where the line happens to thread every
    opening. With ``through_densifier: true`` it answers K x openings waypoints on the
    line instead and the densifier plans between them, which measures how much the
    densifier alone rescues an answer that ignores the scene.
    """

    name = "straight"

    def __init__(self, cfg: Mapping | None = None, **_: Any):
        pcfg = dict((cfg or {}).get("planner") or {})
        self.through_densifier = bool(pcfg.get("through_densifier", False))
        self.kind = "waypoints" if self.through_densifier else "states"

    def answer(self, scenes, notes):
        if self.through_densifier:
            return [PolicyOutput(waypoints=straight_waypoints(s)) for s in scenes]
        from geomjax.densify import straight_segment

        return [PolicyOutput(states=straight_segment(
            np.asarray(s.start, float), np.asarray(s.goal, float), s.limits.max_step_lin,
            s.limits.max_step_ang, STEP_FRACTION)) for s in scenes]


class OpeningPolicy:
    """Opening heuristics (geomjax.baselines.openings), answered as waypoints.

    ``opening_centres``: K waypoints across each corridor at its y-centre, one fixed heading
    (``planner.heading``, default 0). ``opening_best_heading``: per opening, independently,
    the heading that fits it best and K waypoints on a passage of it at that heading.
    """

    kind = "waypoints"

    def __init__(self, name: str, cfg: Mapping | None = None, **_: Any):
        self.name = name
        pcfg = dict((cfg or {}).get("planner") or {})
        self.heading = float(pcfg.get("heading", 0.0))

    def answer(self, scenes, notes):
        from geomjax.baselines.openings import (
            opening_best_heading_waypoints,
            opening_centres_waypoints,
        )

        outs = []
        for scene in scenes:
            if self.name == "opening_centres":
                wps, seconds = _timed(lambda s=scene: opening_centres_waypoints(s, self.heading))
            else:
                wps, seconds = _timed(lambda s=scene: opening_best_heading_waypoints(s))
            outs.append(PolicyOutput(waypoints=wps, plan_seconds=seconds))
        return outs


class ExpertPolicy:
    """The demonstrator itself (whole-scene A* + waypoint extraction): the upper bound."""

    name, kind = "expert", "waypoints"

    def __init__(self, cfg: Mapping | None = None, *, densifier=None, **_: Any):
        from geomjax.expert import Expert, ExpertConfig

        self.expert = Expert(ExpertConfig.from_cfg((cfg or {}).get("expert")), densifier)

    def answer(self, scenes, notes):
        outs = []
        for scene in scenes:
            result, seconds = _timed(lambda s=scene: self.expert.solve(s))
            if result.ok:
                outs.append(PolicyOutput(waypoints=result.waypoints, plan_seconds=seconds,
                                         info={"expansions": result.expansions}))
            else:
                outs.append(PolicyOutput(reason=f"expert: {result.reason}", plan_seconds=seconds,
                                         info={"expansions": result.expansions}))
        return outs


class CertificatePolicy:
    """The expert's certified plan stored with each scene (``narrowpass demos`` writes it):
    what ``policy=expert`` computes, deterministically, read instead of re-planned (~5 s a
    scene on 2 cores). Its seconds are the reading's, not the planning's."""

    name, kind = "certificate", "waypoints"

    def __init__(self, cfg: Mapping | None = None, **_: Any):
        pass

    def answer(self, scenes, notes):
        outs = []
        for scene in scenes:
            cert = scene.certificate or {}
            if cert.get("waypoints"):
                outs.append(PolicyOutput(waypoints=np.asarray(cert["waypoints"], dtype=np.float64),
                                         plan_seconds=0.0))
            else:
                outs.append(PolicyOutput(reason="certificate: the scene carries none "
                                                "(scenes from `narrowpass demos` do)"))
        return outs


class AStarFullPolicy:
    """Whole-scene SE(2) A* on the densifier's lattice, returned as dense states.

    The expert's planning step without waypoint extraction: what a classical planner
    with the whole scene in view does.
    """

    name, kind = "astar_full", "states"

    def __init__(self, cfg: Mapping | None = None, *, densifier=None, **_: Any):
        from geomjax.expert import Expert, ExpertConfig

        pcfg = dict((cfg or {}).get("planner") or {})
        self.weight = float(pcfg.get("heuristic_weight", 1.5))
        self.expert = Expert(ExpertConfig.from_cfg((cfg or {}).get("expert")), densifier)

    def answer(self, scenes, notes):
        from geomjax.densify import straight_segment

        outs = []
        for scene in scenes:
            (path, expansions, why), seconds = _timed(
                lambda s=scene: self.expert.plan(s, self.weight))
            if path is None:
                outs.append(PolicyOutput(reason=f"astar_full: {why}", plan_seconds=seconds,
                                         info={"expansions": expansions}))
                continue
            lim = scene.limits
            pieces = [path[:1]]
            for a, b in zip(path[:-1], path[1:], strict=True):
                pieces.append(straight_segment(a, b, lim.max_step_lin, lim.max_step_ang,
                                               STEP_FRACTION)[1:])
            outs.append(PolicyOutput(states=np.vstack(pieces), plan_seconds=seconds,
                                     info={"expansions": expansions}))
        return outs


class PlannerPolicy:
    """A planner of :mod:`geomjax.baselines` (``prm_subgoal``, ``rrtconnect``)."""

    kind = "states"

    def __init__(self, name: str, cfg: Mapping | None = None, *, kernel_cfg=None, **_: Any):
        self.name = name
        pcfg = (cfg or {}).get("planner")
        try:
            if name == "prm_subgoal":
                from geomjax.baselines.prm import PRMSubgoalPlanner as cls
            else:
                from geomjax.baselines.rrt import RRTConnectPlanner as cls
            self.planner = cls(pcfg, kernel_cfg=kernel_cfg)
        except ImportError as err:
            raise UsageError(f"policy={name}: not available here ({err})") from None
        self.seed = int(dict(pcfg or {}).get("seed", 0))

    def answer(self, scenes, notes):
        outs = []
        for scene in scenes:
            result = self.planner.plan(scene, seed=self.seed)
            # A planner that ran out of budget may still return the part it found plus a
            # straight line to the goal: it is verified and scored like any other plan,
            # so the failure shows as a violation; the reason is kept with it.
            outs.append(PolicyOutput(states=result.states, plan_seconds=result.seconds,
                                     reason=None if result.ok else f"{self.name}: {result.reason}",
                                     info=dict(result.info)))
        return outs


class LLMPolicy:
    """A causal LM (base, or with a LoRA adapter) answering the scene prompt.

    Greedy by default (generation.do_sample=false), so an evaluation is reproducible.
    The prompt carries the failure note when the harness retries.
    """

    kind = "text"

    def __init__(self, cfg: Mapping, *, loaded=None, scorer=None, **_: Any):
        import torch

        from lmpolicy.engines import EngineConfig, VLLMEngine, resolve_engine
        from lmpolicy.loading import load_model
        from lmpolicy.prompts import PromptBuilder

        self.prompts = PromptBuilder(cfg.get("prompt"))
        engine_cfg = EngineConfig.from_cfg(cfg.get("engine"))
        self.loaded = loaded if loaded is not None else load_model(cfg["model"])
        self.engine_name = resolve_engine(engine_cfg, self.loaded.device)
        # engine=vllm: one engine for the whole evaluation, serving the adapter's weights
        self.engine = (VLLMEngine.for_model(self.loaded, engine_cfg, threads=torch.get_num_threads())
                       if self.engine_name == "vllm" else None)
        self.gen_cfg = cfg.get("generation")
        adapter = (cfg.get("model") or {}).get("adapter")
        self.name = "llm" if not adapter else "llm+adapter"
        decoding = dict(cfg.get("decoding") or {"name": "plain"})
        self.guided = None
        if decoding.get("name", "plain") == "guided":
            from lmpolicy.answer_scoring import Scorer
            from lmpolicy.guided import GuidedConfig, GuidedDecoder

            self.guided = GuidedDecoder(GuidedConfig.from_cfg(decoding), self.prompts,
                                        scorer if scorer is not None else Scorer(prompts=self.prompts),
                                        loaded=self.loaded, engine=self.engine, generation=self.gen_cfg)
            self.name += "+guided"
        elif decoding.get("name", "plain") != "plain":
            raise UsageError(f"decoding={decoding.get('name')}: plain or guided")

    def answer(self, scenes, notes):
        from lmpolicy.generation import generate_detailed

        if self.guided is not None:  # one search per scene; its answer is scored like any other
            outs = []
            for scene, note in zip(scenes, notes, strict=True):
                found = self.guided.solve(scene, note)
                outs.append(PolicyOutput(text=found.text, plan_seconds=found.seconds,
                                         info={"new_tokens": found.tokens_sampled,
                                               "blocks_sampled": found.blocks_sampled,
                                               "search_feasible": found.feasible, "levels": found.levels}))
            return outs

        prompts = [self.prompts.messages(s, n) for s, n in zip(scenes, notes, strict=True)]
        rows = [self.prompts.expected_rows(s) for s in scenes]
        t0 = time.perf_counter()
        groups = generate_detailed(self.loaded, prompts, self.gen_cfg, 1, expected_rows=rows,
                                   engine=self.engine)
        per_scene = (time.perf_counter() - t0) / max(1, len(scenes))
        return [PolicyOutput(text=g[0].text, plan_seconds=per_scene,
                             info={"new_tokens": g[0].n_tokens, "finished": g[0].finished})
                for g in groups]


POLICIES = ("llm", "expert", "straight", "certificate", "prm_subgoal", "astar_full", "rrtconnect",
            "opening_centres", "opening_best_heading")


def make_policy(name: str, cfg: Mapping, *, densifier=None, loaded=None,
                kernel_cfg=None, scorer=None) -> Policy:
    """The policy called ``name`` (one of :data:`POLICIES`), configured from ``cfg``."""
    if name == "llm":
        return LLMPolicy(cfg, loaded=loaded, scorer=scorer)
    if name == "expert":
        return ExpertPolicy(cfg, densifier=densifier)
    if name == "straight":
        return StraightPolicy(cfg)
    if name == "certificate":
        return CertificatePolicy(cfg)
    if name == "astar_full":
        return AStarFullPolicy(cfg, densifier=densifier)
    if name in ("prm_subgoal", "rrtconnect"):
        return PlannerPolicy(name, cfg, kernel_cfg=kernel_cfg)
    if name in ("opening_centres", "opening_best_heading"):
        return OpeningPolicy(name, cfg)
    raise UsageError(f"policy={name}: unknown (one of {', '.join(POLICIES)})")
