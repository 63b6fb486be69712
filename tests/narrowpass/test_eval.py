"""The evaluation harness end to end: policies, resume, retries, table, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from geomjax.generator import generate_scenes, load_ranges
from geomjax.scene import save_scenes
from lmpolicy.answer_scoring import Scorer
from narrowpass.cli import main
from narrowpass.compose import scene_ranges
from narrowpass.eval.harness import EvalSettings, evaluate, read_records
from narrowpass.eval.policies import PolicyOutput, StraightPolicy, make_policy


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    from narrowpass.compose import compose

    objects = compose("scenes_cmd", []).objects
    scenes = [s for split, n in (("id", 3), ("ood", 1))
              for s in generate_scenes(load_ranges(scene_ranges(split)), objects, n, seed=5)]
    path = tmp_path_factory.mktemp("eval") / "scenes.jsonl"
    save_scenes(scenes, path)
    return path, scenes


def test_expert_solves_all_straight_line_fails(scene_file, tmp_path):
    path, scenes = scene_file
    out = tmp_path / "out"
    assert main(["eval", "-m", "policy=expert,straight", f"scenes={path}", f"out={out}",
                 "eval.figures=1"]) == 0
    expert = json.loads((out / "expert" / "metrics.json").read_text())
    straight = json.loads((out / "straight" / "metrics.json").read_text())
    assert expert["by_split"]["all"]["success_pct"] == 100.0
    assert expert["by_split"]["id"]["n"] == 3 and expert["ood_success_pct"] == 100.0
    assert straight["by_split"]["all"]["success_pct"] <= 25.0
    records = read_records(out / "expert" / "scenes.jsonl")
    assert [r["scene_id"] for r in records] == [s.id for s in scenes]
    for r in records:
        rows = scenes[0].waypoints_per_opening * len(r["scene"]["openings"])
        assert len(r["waypoints"]) == rows and r["verdict"]["feasible"]
    table = (out / "table.md").read_text()
    assert "| expert |" in table and "| straight |" in table
    assert (out / "expert" / "best.png").exists() and (out / "straight" / "worst.png").exists()


class CountingStraight(StraightPolicy):
    """The straight line, counting the scenes it was asked about."""

    def __init__(self):
        super().__init__({})
        self.asked = []

    def answer(self, scenes, notes):
        self.asked += [s.id for s in scenes]
        return super().answer(scenes, notes)


def test_resume_after_a_kill_keeps_records_and_drops_a_torn_line(scene_file, tmp_path):
    _, scenes = scene_file
    scorer = Scorer()
    settings = EvalSettings(batch_size=2, figures=0)
    out = tmp_path / "straight"
    evaluate(CountingStraight(), scenes[:2], out, scorer, settings, progress=False)
    path = out / "scenes.jsonl"
    good = path.read_text()
    path.write_text(good + '{"scene_id": "id-torn", "split"')  # killed mid-write
    policy = CountingStraight()
    metrics = evaluate(policy, scenes, out, scorer, settings, progress=False, log=lambda *_: None)
    assert policy.asked == [s.id for s in scenes[2:]]  # only the missing scenes
    ids = [r["scene_id"] for r in read_records(path)]
    assert ids == [s.id for s in scenes]
    assert path.read_text().startswith(good)
    assert metrics["by_split"]["all"]["n"] == len(scenes)


class ScriptedText:
    """A text policy with canned answers: first a malformed one, then a valid CSV."""

    name, kind = "scripted", "text"

    def __init__(self):
        self.notes = []

    def answer(self, scenes, notes):
        self.notes += list(notes)
        outs = []
        for scene, note in zip(scenes, notes, strict=True):
            if note is None:
                outs.append(PolicyOutput(text="Sure! Here are the waypoints:\nx,y,phi\n1,2,3"))
            else:
                rows = scene.waypoints_per_opening * len(scene.openings)
                line = ",".join(f"{v:.3f}" for v in scene.start)
                outs.append(PolicyOutput(text="x,y,phi\n" + "\n".join([line] * rows)))
        return outs


def test_retries_carry_the_failure_note_and_are_kept_apart(scene_file, tmp_path):
    _, scenes = scene_file
    scorer = Scorer()
    policy = ScriptedText()
    metrics = evaluate(policy, scenes[:2], tmp_path / "s", scorer,
                       EvalSettings(retries=2, figures=0), progress=False)
    records = read_records(tmp_path / "s" / "scenes.jsonl")
    for r in records:
        assert r["parse_reason"] == "missing_header"  # the single-shot answer
        assert r["attempts"][1]["parse_ok"] is True
        assert "could not be parsed" in r["attempts"][1]["note"]
        assert r["attempts"][1]["verdict"] is not None
    entry = metrics["by_split"]["all"]
    assert entry["parse_pct"] == 0.0 and entry["parse_pct_retries"] == 100.0
    assert metrics["retries_used"]
    # The plot command draws unparsed answers as panels that say so.
    fig = tmp_path / "unparsed.png"
    assert main(["plot", f"plans={tmp_path / 's' / 'scenes.jsonl'}", f"out={fig}"]) == 0
    assert fig.exists()


def test_llm_policy_tiny_model_answers_every_scene_in_order(scene_file):
    from omegaconf import OmegaConf

    from narrowpass.compose import compose

    _, scenes = scene_file
    cfg = OmegaConf.to_container(compose("eval_cmd", ["policy=llm", "model=tiny",
                                                      "generation.max_new_tokens=8"]))
    policy = make_policy("llm", cfg)
    outs = policy.answer(scenes[:3], [None, "Note: try again.", None])
    assert len(outs) == 3 and all(isinstance(o.text, str) for o in outs)
    again = policy.answer(scenes[:3], [None, "Note: try again.", None])
    assert [o.text for o in outs] == [o.text for o in again]  # greedy: reproducible
    alone = policy.answer(scenes[2:3], [None])
    assert alone[0].text == outs[2].text  # batching (left padding) does not change answers


@pytest.mark.parametrize("args, needle", [
    (["eval", "policy=expert"], "scenes="),
    (["eval", "policy=nope", "scenes=x.jsonl"], "policy"),
    (["eval", "policy=straight", "scenes=/no/such.jsonl"], "no/such"),
    (["eval", "policy=straight", "scenes=S", "eval.retries=-1"], "eval.retries"),
    (["eval", "policy=straight", "scenes=S", "eval.label=a/b"], "eval.label"),
])
def test_bad_input_is_one_line_exit_2(args, needle, scene_file, capsys, tmp_path):
    path, _ = scene_file
    args = [a.replace("scenes=S", f"scenes={path}") for a in args] + [f"out={tmp_path}"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_straight_waypoints_are_on_the_line(scene_file):
    from narrowpass.eval.policies import straight_waypoints

    _, scenes = scene_file
    s = scenes[0]
    w = straight_waypoints(s)
    assert len(w) == s.waypoints_per_opening * len(s.openings)
    d = np.asarray(s.goal[:2]) - np.asarray(s.start[:2])
    rel = w[:, :2] - np.asarray(s.start[:2])
    assert np.allclose(rel[:, 0] * d[1] - rel[:, 1] * d[0], 0, atol=1e-9)


def test_eval_sets_torch_threads_explicitly():
    import torch

    from narrowpass.commands.eval import set_threads

    before = torch.get_num_threads()
    try:
        assert set_threads(1) == 1 and torch.get_num_threads() == 1
        every = set_threads(0)
        assert every >= 1 and torch.get_num_threads() == every
    finally:
        torch.set_num_threads(before)
