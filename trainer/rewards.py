"""The narrowpass reward as public API for other RL trainers: TRL and verl.

Both wrap the one shared scorer (:mod:`lmpolicy.answer_scoring`): strict parse, densify, verify,
R = 1 / (1 + alpha C), 0 for an unparsed answer. The scene rides along as a data-set
column (TRL) or as the ``ground_truth`` (verl), as its JSON.

TRL (``GRPOTrainer(reward_funcs=[NarrowpassReward()], ...)``; the data set has a ``scene``
column holding each prompt's scene JSON)::

    from trainer.rewards import NarrowpassReward
    reward = NarrowpassReward()                      # default verifier, reward, densifier
    reward(prompts=[p, p], completions=["x,y,phi\\n...", "oops"], scene=[s_json, s_json])

verl (``custom_reward_function.path=trainer/rewards.py``, ``name=compute_score``; each
row's ``reward_model.ground_truth`` is the scene JSON)::

    compute_score("narrowpass", solution_str, ground_truth=scene_json)

A TRL batch holds each prompt G times; completions of one scene are scored as a group
(one lattice, and one kernel call for the whole batch).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

from geomjax.scene import Scene, parse_scene
from geomjax.scoring import ScoringConfig
from lmpolicy.answer_scoring import Scorer


def _scene(value: Any) -> Scene:
    if isinstance(value, Scene):
        return value
    if isinstance(value, str):
        value = json.loads(value)
    return parse_scene(value.get("scene", value) if isinstance(value, Mapping) else value)


def _text(completion: Any) -> str:
    """A completion as TRL passes it: a string, or a conversation (a list of messages)."""
    if isinstance(completion, str):
        return completion
    if isinstance(completion, Sequence) and completion and isinstance(completion[-1], Mapping):
        return str(completion[-1].get("content", ""))
    return str(completion)


class NarrowpassReward:
    """A TRL ``reward_funcs`` callable: ``(prompts, completions, scene, **columns) -> rewards``."""

    __name__ = "narrowpass_reward"  # TRL logs each reward under its function's name

    def __init__(self, cfg: ScoringConfig | None = None):
        self.scorer = Scorer(cfg or ScoringConfig())

    def __call__(self, prompts=None, completions=(), scene=None, **columns) -> list[float]:
        if scene is None:
            raise ValueError("narrowpass_reward needs a 'scene' column (each prompt's scene JSON)")
        texts = [_text(c) for c in completions]
        if len(scene) != len(texts):
            raise ValueError(f"{len(texts)} completions but {len(scene)} scenes")
        groups: dict[str, tuple[Scene, list[int]]] = {}
        for k, value in enumerate(scene):
            key = value if isinstance(value, str) else json.dumps(value, sort_keys=True, default=str)
            if key not in groups:
                groups[key] = (_scene(value), [])
            groups[key][1].append(k)
        order = list(groups.values())
        scored = self.scorer.score_text_groups([(s, [texts[k] for k in idx]) for s, idx in order])
        rewards = [0.0] * len(texts)
        for (_, idx), group in zip(order, scored, strict=True):
            for k, answer in zip(idx, group, strict=True):
                rewards[k] = answer.reward
        return rewards


_DEFAULT: NarrowpassReward | None = None


def compute_score(data_source: str, solution_str: str, ground_truth: Any,
                  extra_info: Mapping | None = None) -> float:
    """verl's custom reward signature: the reward of ``solution_str`` on the scene
    ``ground_truth`` (scene JSON, a dict, or ``{"scene": ...}``)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = NarrowpassReward()
    scene = _scene(ground_truth)
    return _DEFAULT.scorer.score_texts(scene, [solution_str])[0].reward
