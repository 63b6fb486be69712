"""The reward as TRL and verl callables: the same numbers as the shared scorer."""

from __future__ import annotations

import json

import numpy as np
from support import SCORING_SCENES, answers, csv

from lmpolicy.answer_scoring import Scorer
from trainer.rewards import NarrowpassReward, compute_score


def test_trl_callable_and_verl_function_agree_with_the_scorer():
    texts, scenes = [], []
    for scene in SCORING_SCENES[:2]:
        for w in answers(scene):
            texts.append(csv(np.round(w, 4)))
            scenes.append(scene.to_json())
    texts.append("no csv here")
    scenes.append(SCORING_SCENES[0].to_json())
    expected = []
    for text, scene_json in zip(texts, scenes, strict=True):
        scene = next(s for s in SCORING_SCENES if s.to_json() == scene_json)
        expected.append(Scorer().score_texts(scene, [text])[0].reward)
    reward = NarrowpassReward()
    conversational = [[{"role": "assistant", "content": t}] for t in texts]
    assert reward(prompts=["p"] * len(texts), completions=texts, scene=scenes) == expected
    assert reward(prompts=None, completions=conversational, scene=scenes) == expected
    assert expected[-1] == 0.0 and max(expected) == 1.0
    verl = [compute_score("narrowpass", t, s) for t, s in zip(texts, scenes, strict=True)]
    assert verl == expected
    assert compute_score("narrowpass", texts[0], json.loads(scenes[0])) == expected[0]
