"""The one scoring pipeline: every route agrees, groups take one kernel call, dtype reaches
the kernels from every command, unparsed answers score 0, free split labels evaluate."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from support import SCORING_SCENES, answers, csv, wall_scene

import geomjax.verifier as verifier_module
from geomjax.scoring import PlanInput, PlanScorer, ScoringConfig
from geomjax.verifier import VerifierConfig
from lmpolicy.answer_scoring import Scorer
from narrowpass.cli import main
from narrowpass.eval.harness import EvalSettings, evaluate, read_records
from narrowpass.eval.policies import PolicyOutput
from narrowpass.gui.record import RecordSession
from narrowpass.viz.plot import Plan, complete_plans


@pytest.fixture(scope="module", params=["exact", "vertex"])
def scoring(request) -> ScoringConfig:
    return ScoringConfig(verifier=VerifierConfig(collision=request.param))


def test_every_route_gives_the_same_verdict(scoring, tmp_path):
    """verify (CLI), eval (harness), plot's plan completion and record's check agree."""
    plans = {(s.id, k): np.round(w, 4) for s in SCORING_SCENES for k, w in enumerate(answers(s))}
    expected = {}
    scorer = PlanScorer(scoring)
    for scene in SCORING_SCENES:
        got = scorer.score_plans(scene, [plans[scene.id, k] for k in range(4)])
        expected.update({(scene.id, k): g.verdict for k, g in enumerate(got)})
    assert {v["violation"] for v in expected.values()} - {None}  # failures are in the mix
    assert any(v["feasible"] for v in expected.values())
    mode = [f"verifier.collision={scoring.verifier.collision}"]

    cases = tmp_path / "cases.jsonl"
    keys = list(plans)
    by_id = {s.id: s for s in SCORING_SCENES}
    cases.write_text("".join(json.dumps({"scene": by_id[i].model_dump(mode="json"),
                                         "waypoints": plans[i, k].tolist()}) + "\n" for i, k in keys))
    assert main(["verify", f"input={cases}", f"output={tmp_path / 'v.jsonl'}", *mode]) == 0
    verdicts = [json.loads(line) for line in (tmp_path / "v.jsonl").read_text().splitlines()]
    for key, verdict in zip(keys, verdicts, strict=True):
        assert {k: v for k, v in verdict.items() if k != "id"} == expected[key]

    drawn = complete_plans([Plan(by_id[i], waypoints=plans[i, k]) for i, k in keys], PlanScorer(scoring))
    assert [p.verdict for p in drawn] == [expected[k] for k in keys]

    for i, k in keys:
        session = RecordSession([by_id[i]], scoring=scoring, out_dir=tmp_path / "rec")
        session.state.waypoints = [tuple(row) for row in plans[i, k]]
        assert session.check().verdict == expected[i, k]

    class Fixed:
        name, kind = "fixed", "text"

        def __init__(self, k):
            self.k = k

        def answer(self, scenes, notes):
            return [PolicyOutput(text=csv(plans[s.id, self.k])) for s in scenes]

    for k in range(4):
        out = tmp_path / f"eval{k}"
        evaluate(Fixed(k), SCORING_SCENES, out, Scorer(scoring), EvalSettings(figures=0), progress=False)
        for record in read_records(out / "scenes.jsonl"):
            assert record["verdict"] == expected[record["scene_id"], k]
            assert record["reward"] == expected[record["scene_id"], k]["reward"]


def test_a_group_is_one_kernel_call_and_equals_one_at_a_time(monkeypatch):
    calls = []
    real = verifier_module.verify

    def counting(batch, cfg):
        calls.append(batch.states.shape)
        return real(batch, cfg)

    monkeypatch.setattr(verifier_module, "verify", counting)
    scene = SCORING_SCENES[0]
    texts = [csv(w) for w in answers(scene)] + ["Sure! x,y,phi", "x,y,phi\n1,2"]
    scorer = Scorer()
    alone = [scorer.score_texts(scene, [t])[0] for t in texts]
    calls.clear()
    group = scorer.score_texts(scene, texts)
    assert len(calls) == 1  # one kernel call for the group (the unparsed ones need none)
    for a, b in zip(alone, group, strict=True):
        assert a.verdict == b.verdict and a.reward == b.reward and a.parse_reason == b.parse_reason
    assert [g.reward for g in group[-2:]] == [0.0, 0.0]  # unparsed: reward 0, decided here
    assert group[-2].parse_reason == "missing_header" and group[-2].verdict is None
    assert "could not be parsed" in group[-2].note()
    failed = next(g for g in group if g.verdict and not g.feasible)
    assert str(failed.verdict["first_fail_waypoint"]) in failed.note() or "start" in failed.note() \
        or "goal" in failed.note()
    calls.clear()
    many = scorer.score_text_groups([(s, [csv(w) for w in answers(s)]) for s in SCORING_SCENES])
    assert len(calls) == 1 and [len(g) for g in many] == [4, 4, 4]
    assert json.loads(json.dumps(group[0].to_json()))["reward"] == group[0].reward


def test_scorer_pickles_as_its_config_and_rebuilds():
    scorer = Scorer(ScoringConfig(verifier=VerifierConfig(collision="vertex", substeps=4)))
    clone = pickle.loads(pickle.dumps(scorer))
    assert clone.cfg == scorer.cfg and clone.plans.kernel_cfg == scorer.plans.kernel_cfg
    scene = SCORING_SCENES[1]
    texts = [csv(w) for w in answers(scene)]
    assert [a.verdict for a in clone.score_texts(scene, texts)] == \
        [a.verdict for a in scorer.score_texts(scene, texts)]


def test_states_and_no_plan_inputs():
    scene = SCORING_SCENES[0]
    line = np.linspace(scene.start, [7.0, 0.5, 0.0], 40)  # crosses the first wall below its opening
    states, none = PlanScorer().score_plans(scene, [PlanInput(states=line), None])
    assert states.dense is None and not states.feasible and "first_fail_waypoint" not in states.verdict
    assert none.verdict is None and none.reward == 0.0 and none.reason == "no plan"


def test_other_split_labels_evaluate_and_are_reported(tmp_path):
    scenes = [wall_scene("v-1", (1.6, 2.4), split="val"), wall_scene("l-1", (1.6, 2.4), split="lab-2026"),
              wall_scene("o-1", (1.2, 2.2), split="ood")]
    path = tmp_path / "scenes.jsonl"
    path.write_text("".join(s.to_json() + "\n" for s in scenes))
    assert main(["eval", "policy=straight", f"scenes={path}", f"out={tmp_path / 'e'}", "eval.figures=0"]) == 0
    metrics = json.loads((tmp_path / "e" / "straight" / "metrics.json").read_text())
    assert set(metrics["by_split"]) == {"all", "val", "lab-2026", "ood"}
    assert metrics["ood_success_pct"] == metrics["by_split"]["ood"]["success_pct"]
    assert "Splits present: all, lab-2026, ood, val" in (tmp_path / "e" / "table.md").read_text()


DTYPE_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import geomjax.verifier as V
    seen = []
    real = V.verify
    def spy(batch, cfg):
        seen.append(str(batch.states.dtype))
        return real(batch, cfg)
    V.verify = spy
    from narrowpass.cli import main
    from narrowpass.compose import compose_command
    from narrowpass.gui.record import RecordSession
    from geomjax.scene import parse_scene
    from geomjax.scoring import ScoringConfig
    tmp, cases, plans = sys.argv[1:4]
    d64 = ["verifier.dtype=float64", "runtime.compile_cache=null"]
    out = {}
    def run(name, argv):
        seen.clear()
        assert main(argv + d64) == 0, name
        out[name] = sorted(set(seen))
    run("verify", ["verify", f"input={cases}", f"output={tmp}/v.jsonl"])
    run("densify", ["densify", f"input={cases}", f"output={tmp}/d.jsonl"])
    run("eval", ["eval", "policy=straight", "policy.planner.through_densifier=true", f"scenes={cases}",
                 f"out={tmp}/e", "eval.figures=0"])
    run("plot", ["plot", f"plans={plans}", f"out={tmp}/p.png"])
    seen.clear()
    cfg = compose_command("record_cmd", ["scenes=x"] + d64)
    scene = parse_scene(json.loads(open(cases).readline())["scene"])
    session = RecordSession([scene], scoring=ScoringConfig.from_cfg(cfg), out_dir=tmp + "/r")
    session.state.waypoints = [(3.0, 2.0, 0.0), (5.0, 2.2, 0.0)]
    session.check()
    out["record"] = sorted(set(seen))
    print(json.dumps(out))
""")


def test_float64_reaches_the_kernels_from_every_command(tmp_path):
    """In a fresh process (x64 is process-wide): every command's kernel batches are float64."""
    cases = tmp_path / "cases.jsonl"
    scene = SCORING_SCENES[0]
    cases.write_text(json.dumps({"scene": scene.model_dump(mode="json"),
                                 "waypoints": answers(scene)[0].tolist()}) + "\n")
    plans = tmp_path / "plans.jsonl"
    plans.write_text(json.dumps({"scene": scene.model_dump(mode="json"),
                                 "waypoints": answers(scene)[1].tolist()}) + "\n")
    result = subprocess.run([sys.executable, "-c", DTYPE_SCRIPT, str(tmp_path), str(cases), str(plans)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    seen = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(seen) == {"verify", "densify", "eval", "plot", "record"}
    for name, dtypes in seen.items():
        assert dtypes == ["float64"], (name, dtypes)


# ---- the progress term (GRPO's rollout.progress_weight) --------------------------------------

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@given(reward=st.floats(0.0, 1.0), weight=st.floats(0.0, 1.0), n_open=st.integers(1, 5),
       per=st.integers(1, 4), fail=st.integers(1, 30))
def test_progress_reward_is_a_blend_that_rewards_getting_further(reward, weight, n_open, per, fail):
    from geomjax.scoring import openings_passed, progress_reward

    failed = {"feasible": False, "first_fail_waypoint": fail, "violation": "collision"}
    got = progress_reward(reward, failed, n_open, per, weight)
    passed = openings_passed(failed, n_open, per)
    assert got == pytest.approx((1 - weight) * reward + weight * passed / n_open)
    assert 0.0 <= got <= 1.0 + 1e-12
    further = {**failed, "first_fail_waypoint": fail + per}  # one opening further, same cost
    assert progress_reward(reward, further, n_open, per, weight) >= got
    assert progress_reward(1.0, {"feasible": True}, n_open, per, weight) == pytest.approx(1.0)
    assert progress_reward(reward, failed, n_open, per, 0.0) == reward  # weight 0: the paper's R
    assert progress_reward(0.0, None, n_open, per, weight) == 0.0  # no plan: nothing passed
