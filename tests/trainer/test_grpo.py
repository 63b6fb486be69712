"""The GRPO learner on the tiny model: the KL reference, the direction of one update, only
LoRA moving, stale groups, a toy reward that the loop raises, resume, the final adapter
in ``eval``, the configs, and 2 Ray workers giving what the in-process worker gives.

Inputs: hand-built one-opening scenes and a one-line prompt template (tests/support.py),
the real SmolLM2 chat template and tokenizer, the tiny random Llama, and a tiny "SFT"
adapter (random LoRA B, so that it differs from the base model) saved by the
``grpo_files`` fixture of tests/conftest.py.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict

import pytest
import torch
from omegaconf import OmegaConf
from support import FixedSource, config_node, grpo_cfg, grpo_scene, tiny_model_cfg

from geomjax.errors import UserError
from lmpolicy.chat import prompt_ids
from lmpolicy.loading import load_model
from narrowpass.compose import compose
from rollout_workers.types import RolloutGroup
from trainer.grpo import GRPOLearner, step_scene_indices, train
from trainer.grpo_batch import Row
from trainer.grpo_config import GRPOConfig, GRPOError, RolloutConfig

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:Converting a tensor with requires_grad")


def space_share(text: str, scene) -> float:
    """The toy reward: the share of spaces in the answer. A random model's near-uniform
    tokens carry no learnable class structure; at temperature 0.3 its samples repeat a
    few favourite tokens, and GRPO must move the mass towards the space-heavy ones."""
    return text.count(" ") / max(1, len(text))


# rollout.reward_fn is imported by name (module:function) by the rollout worker: this module
# is importable as ``test_grpo`` in-process (pytest's prepend mode put its folder on
# sys.path) and in the Ray workers (the Ray test adds its folder to PYTHONPATH).
TOY_REWARD = f"{__name__}:space_share"


@pytest.fixture(scope="module")
def files(grpo_files) -> dict:
    """The tiny GRPO inputs and SFT adapter (tests/conftest.py's ``grpo_files``)."""
    return grpo_files


def _group(learner, texts, rewards, version=0) -> RolloutGroup:
    """A group of hand-written completions with their sampling log-probs under the learner."""
    tok = learner.tokenizer
    task = learner.tasks(0)[0]
    pids = prompt_ids(tok, task.messages)
    comps = [tok(t + "<|im_end|>", add_special_tokens=False).input_ids for t in texts]
    lps = learner.policy_logprobs([Row(pids, c, [0.0] * len(c), 0.0) for c in comps])
    n = len(texts)
    return RolloutGroup(index=0, scene_id="t-0", prompt_ids=pids, completion_ids=comps,
                        sampling_logprobs=lps, finished=[True] * n, texts=list(texts),
                        rewards=list(rewards), scores=[{"parse_ok": False, "feasible": False}] * n,
                        adapter_version=version, worker_id=0)


TEXTS = ["x,y,phi\n3.2,2,0", "hello there", "x,y,phi\n1,1,1", "zzz"]


def _seq_logps(learner, group):
    rows = [Row(group.prompt_ids, c, [0.0] * len(c), 0.0) for c in group.completion_ids]
    return [sum(lp) for lp in learner.policy_logprobs(rows)]


def test_yaml_defaults_equal_the_dataclasses():
    from rollout_workers.ray_session import RayConfig

    for cls, group in ((GRPOConfig, "grpo"), (RolloutConfig, "rollout"), (RayConfig, "ray")):
        yaml = config_node(group)  # the ConfigStore node: the dataclass's own defaults
        assert set(yaml) == set(asdict(cls())), group
        assert cls.from_cfg(yaml) == cls(), group
    for preset, workers in (("cpu", 2), ("gpu", 0)):
        cfg = OmegaConf.to_container(compose("grpo_cmd", ["data=x", f"grpo={preset}"]), resolve=True)
        assert set(cfg["grpo"]) == set(asdict(GRPOConfig()))  # inherits every field
        GRPOConfig.from_cfg(cfg["grpo"])
        assert RolloutConfig.from_cfg(cfg["rollout"]).num_workers == workers
    # a preset's rollout.* values give way to the user's overrides
    cfg = compose("grpo_cmd", ["data=x", "grpo=cpu", "rollout.num_workers=0", "grpo.steps=3"])
    assert cfg.rollout.num_workers == 0 and cfg.grpo.steps == 3 and cfg.grpo.group_size == 4


@pytest.mark.parametrize("key, value, match", [
    ("group_size", 1, r"grpo.group_size=1: must be >= 2"),
    ("loss_type", "bnpo", r"grpo.loss_type='bnpo': sequence_sum, grpo, token_mean, dr_grpo"),
    ("scale_rewards", "std", r"grpo.scale_rewards"),
    ("max_new_tokens", "many", r"grpo.max_new_tokens"),
    ("steps", "3", r"grpo.steps: bad value '3'"),
    ("bogus", 1, r"grpo.bogus: unknown setting"),
])
def test_bad_settings_name_the_field(key, value, match):
    with pytest.raises(GRPOError, match=match):
        GRPOConfig.from_cfg({key: value})
    with pytest.raises(GRPOError, match="grpo.reference='sft': sft needs an SFT adapter"):
        GRPOConfig(init="fresh")


def test_bad_inputs_are_one_line_errors(files, tmp_path, capsys):
    from narrowpass.cli import main

    base = [f"out={tmp_path}", "model=tiny", "rollout.num_workers=0"]
    cases = [([f"data={tmp_path}/none.jsonl", f"adapter={files['adapter']}"], "data=.*none.jsonl: no such file"),
             ([f"data={files['data']}"], "adapter=DIR: required"),
             ([f"data={files['data']}", f"adapter={tmp_path}"], "not a peft adapter folder"),
             ([f"data={files['data']}", f"adapter={files['adapter']}", f"model.adapter={files['adapter']}"],
              "model.adapter: leave it null"),
             ([f"data={files['data']}", f"adapter={files['adapter']}", "rollout.threads=0"],
              r"rollout.threads=0: must be >= 1"),
             ([f"adapter={files['adapter']}"], "missing required setting.*data=")]
    for args, match in cases:
        assert main(["grpo", *base, *args]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("narrowpass grpo: error:"), err
        assert __import__("re").search(match, err), err
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps(grpo_scene(0)) + "\n" + json.dumps({**grpo_scene(1), "openings": []}) + "\n")
    with pytest.raises(UserError, match=r"bad.jsonl:2"):
        train(grpo_cfg(files, tmp_path / "r", f"data={bad}"))


def test_step_scenes_depend_on_seed_and_step_alone():
    steps = [step_scene_indices(5, 2, 7, s) for s in range(5)]  # 10 picks = 2 epochs
    flat = [i for s in steps for i in s]
    assert sorted(flat[:5]) == sorted(flat[5:]) == list(range(5))
    assert steps == [step_scene_indices(5, 2, 7, s) for s in range(5)]
    assert steps != [step_scene_indices(5, 2, 8, s) for s in range(5)]


def test_kl_reference_is_the_sft_adapter(files, tmp_path):
    """At the start the policy IS the SFT adapter: KL exactly 0, and after an update it is
    not; with reference=base the KL to the bare base model is positive from the start."""
    learner = GRPOLearner(grpo_cfg(files, tmp_path / "a", "grpo.beta_kl=0.1", "grpo.lr=0.01"), source=FixedSource())
    # equal rewards at the reference: no advantage and no KL gradient, so no update at all
    idle = learner.learn([_group(learner, TEXTS, [0.5] * 4)])
    assert learner.version == 0 and idle["kl"] == 0.0 and idle["updated"] == 0
    group = _group(learner, TEXTS, [1.0, 0.0, 0.5, 0.0])
    first = learner.learn([group])
    assert first["kl"] == 0.0 and first["ratio/mean"] == pytest.approx(1.0, abs=1e-5)
    second = learner.learn([_group(learner, TEXTS, [1.0, 0.0, 0.5, 0.0], version=1)])
    assert second["kl"] > 1e-6
    base_ref = GRPOLearner(grpo_cfg(files, tmp_path / "b", "grpo.reference=base"), source=FixedSource())
    assert base_ref.learn([_group(base_ref, TEXTS, [1.0, 0.0, 0.5, 0.0])])["kl"] > 1e-4


def test_one_step_moves_only_lora_towards_the_better_completions(files, tmp_path):
    learner = GRPOLearner(grpo_cfg(files, tmp_path / "a", "grpo.beta_kl=0.0", "grpo.lr=1e-3"), source=FixedSource())
    rewards = [1.0, 0.0, 0.6, 0.1]
    group = _group(learner, TEXTS, rewards)
    before_params = {n: p.detach().clone() for n, p in learner.peft.named_parameters()}
    before = _seq_logps(learner, group)
    metrics = learner.learn([group])
    after = _seq_logps(learner, group)
    changed = {n for n, p in learner.peft.named_parameters() if not torch.equal(p, before_params[n])}
    assert changed and all(".default." in n and "lora_" in n for n in changed)  # base and ref bitwise equal
    # ratio 1: the surrogate's value is -mean_g A_g |Y_g| (sequence_sum), 0 for equal lengths ...
    r = torch.tensor(rewards, dtype=torch.float64)
    adv = (r - r.mean()) / (r.std(unbiased=False) + 1e-4)
    lengths = torch.tensor([len(c) for c in group.completion_ids], dtype=torch.float64)
    assert learner.version == 1 and metrics["loss"] == pytest.approx(float(-(adv * lengths).mean()), rel=1e-4)
    delta = [a - b for a, b in zip(after, before, strict=True)]
    assert float((adv * torch.tensor(delta, dtype=torch.float64)).sum()) > 0  # ... its gradient moved log p along A
    assert delta[0] > 0 > delta[1] and delta[0] == max(delta) and delta[1] == min(delta)


def test_num_iterations_reuses_the_rollouts_with_ratio_and_clipping(files, tmp_path):
    learner = GRPOLearner(grpo_cfg(files, tmp_path / "it", "grpo.num_iterations=3", "grpo.lr=0.05",
                               "grpo.epsilon=0.05"), source=FixedSource())
    metrics = learner.learn([_group(learner, TEXTS, [1.0, 0.0, 0.5, 0.0])])
    assert learner.version == 1 and learner.scheduler.last_epoch == 3  # 1 version, 3 optimizer steps
    assert metrics["clip_ratio/low_mean"] + metrics["clip_ratio/high_mean"] > 0  # later passes moved off ratio 1


def test_a_stale_group_is_refused_at_lag_0_and_accepted_at_lag_1(files, tmp_path):
    for lag in (0, 1):
        learner = GRPOLearner(grpo_cfg(files, tmp_path / str(lag), f"grpo.max_version_lag={lag}"),
                              source=FixedSource())
        learner.learn([_group(learner, TEXTS, [1.0, 0.0, 0.5, 0.0])])  # version 0 -> 1
        stale = _group(learner, TEXTS, [0.0, 1.0, 0.5, 0.0], version=0)
        if lag == 0:
            with pytest.raises(GRPOError, match=r"adapter version 0, the learner is at version 1: "
                                                r"lag 1 > grpo.max_version_lag=0"):
                learner.learn([stale])
        else:
            assert learner.learn([stale])["version_lag"] == 1 and learner.version == 2


TOY = ("rollout.reward_fn=" + TOY_REWARD, "grpo.temperature=0.3", "grpo.lr=0.005", "grpo.beta_kl=0.0",
       "grpo.group_size=8", "grpo.max_new_tokens=8")


def test_the_loop_raises_a_toy_reward_and_the_adapter_loads_in_eval(files, tmp_path):
    learner = GRPOLearner(grpo_cfg(files, tmp_path / "toy", *TOY, "grpo.steps=6"))
    result = learner.run()
    rewards = [h["reward"] for h in result.history]
    assert len(rewards) == 6 and sum(rewards[-2:]) / 2 > 2 * rewards[0], rewards
    assert (tmp_path / "toy" / "log.csv").read_text().count("\n") == 7 and any((tmp_path / "toy" / "tb").iterdir())
    assert result.summary["reward"] == pytest.approx(sum(rewards) / 6)  # summary_steps 10 > 6 steps
    # the adapter's card: the run's prompt and base, for eval to reuse (lmpolicy/adapter_card.py)
    from lmpolicy.adapter_card import read_card

    card = read_card(result.adapter)
    assert card["trained_by"] == "grpo" and card["prompt"]["template"] == files["template"]
    assert card["model"]["source"] == "tiny" and card["precision"]["model_dtype"] == "float32"
    # what `narrowpass eval policy=llm model.adapter=OUT/adapter` loads is the trained policy
    from trainer.grpo_batch import collate_rows, completion_logprobs

    group = _group(learner, TEXTS, [0.0] * 4)
    rows = [Row(group.prompt_ids, c, [0.0] * len(c), 0.0) for c in group.completion_ids]
    evald = load_model({**tiny_model_cfg(), "adapter": str(result.adapter)})
    with torch.no_grad():
        theirs, _ = completion_logprobs(evald.model, collate_rows(rows, evald.tokenizer.pad_token_id,
                                                                  evald.device), 0.3)
    ours = learner.policy_logprobs(rows)
    for k, r in enumerate(rows):
        assert theirs[k, :len(r.completion_ids)].tolist() == pytest.approx(ours[k], abs=1e-5)


def test_resume_gives_the_uninterrupted_adapter(files, tmp_path):
    from safetensors.torch import load_file

    extra = (*TOY, "grpo.steps=3", "grpo.beta_kl=0.05", "grpo.checkpoint_every=1")
    whole = train(grpo_cfg(files, tmp_path / "whole", *extra))
    part = train(grpo_cfg(files, tmp_path / "part", *extra), stop_after=2)
    assert not part.finished and part.step == 2 and part.adapter is None
    resumed = train(grpo_cfg(files, tmp_path / "part", *extra, "resume=true"))
    assert resumed.finished and resumed.step == 3 and resumed.version == 3
    a = load_file(str(whole.adapter / "adapter_model.safetensors"))
    b = load_file(str(resumed.adapter / "adapter_model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert [h["reward"] for h in resumed.history] == [h["reward"] for h in whole.history]


def test_two_ray_workers_give_what_the_in_process_worker_gives(files, tmp_path, monkeypatch):
    """The same step on 2 local Ray actors and in-process: same groups, same adapter."""
    import os
    from pathlib import Path

    pytest.importorskip("ray")
    # The workers import TOY_REWARD's module (this file) and what it imports (tests/support.py);
    # the repository root comes first, so its packages win over tests/' like-named folders.
    here = Path(__file__).resolve().parent
    paths = [str(here), str(here.parents[1]), str(here.parent), os.environ.get("PYTHONPATH", "")]
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(paths))
    extra = (*TOY, "grpo.steps=1")
    local = train(grpo_cfg(files, tmp_path / "local", *extra))
    ray_run = train(grpo_cfg(files, tmp_path / "ray", *extra, "rollout.num_workers=2",
                         "rollout.cpus_per_worker=0.5", f"ray.temp_dir=/tmp/rgt{os.getpid()}"))
    assert [h["reward"] for h in ray_run.history] == [h["reward"] for h in local.history]
    from safetensors.torch import load_file

    a = load_file(str(local.adapter / "adapter_model.safetensors"))
    b = load_file(str(ray_run.adapter / "adapter_model.safetensors"))
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)


# -- the learner's correctness fixes (issue 17) ---------------------------------------


def _shifted(group, offset: float) -> RolloutGroup:
    """The same group as a sampler at another precision or engine would report it."""
    from dataclasses import replace

    return replace(group, sampling_logprobs=[[lp + offset for lp in lps] for lps in group.sampling_logprobs])


def _lora(learner) -> dict:
    return {n: p.detach().clone() for n, p in learner.peft.named_parameters() if ".default." in n}


def test_the_ratio_divides_by_the_learners_own_logprobs_not_the_samplers(files, tmp_path):
    """A sampler whose log-probs are off by 0.5 (fp32 workers against a bf16 learner, or
    another engine) changes nothing at num_iterations=1: the ratio is exactly 1 and nothing
    is clipped; the gap is logged as sampler/logp_abs_diff."""
    updates = []
    for offset in (0.0, 0.5):
        learner = GRPOLearner(grpo_cfg(files, tmp_path / f"o{offset}", "grpo.beta_kl=0.0", "grpo.lr=1e-2"),
                              source=FixedSource())
        metrics = learner.learn([_shifted(_group(learner, TEXTS, [1.0, 0.0, 0.5, 0.1]), offset)])
        assert metrics["ratio/mean"] == pytest.approx(1.0, abs=1e-6)
        assert metrics["clip_ratio/low_mean"] == metrics["clip_ratio/high_mean"] == 0.0
        assert metrics["sampler/logp_abs_diff"] == pytest.approx(offset, abs=1e-4)
        updates.append(_lora(learner))
    assert updates[0].keys() == updates[1].keys()
    assert all(torch.allclose(updates[0][n], updates[1][n], atol=1e-7) for n in updates[0])


def test_later_iterations_take_the_first_pass_as_the_old_policy(files, tmp_path):
    """num_iterations=3: the first pass is the old policy (ratio 1 there), the later passes
    move off it; the sampler's offset still changes nothing."""
    updates = []
    for offset in (0.0, -0.4):
        learner = GRPOLearner(grpo_cfg(files, tmp_path / f"it{offset}", "grpo.num_iterations=3", "grpo.lr=0.05",
                                   "grpo.epsilon=0.05"), source=FixedSource())
        metrics = learner.learn([_shifted(_group(learner, TEXTS, [1.0, 0.0, 0.5, 0.0]), offset)])
        assert metrics["clip_ratio/low_mean"] + metrics["clip_ratio/high_mean"] > 0
        updates.append(_lora(learner))
    assert all(torch.allclose(updates[0][n], updates[1][n], atol=1e-6) for n in updates[0])


def test_the_reference_forward_runs_only_when_the_kl_term_counts(files, tmp_path, monkeypatch):
    calls = []
    for beta, expected in ((0.0, [0, 0]), (0.1, [0, 1])):
        learner = GRPOLearner(grpo_cfg(files, tmp_path / f"b{beta}", f"grpo.beta_kl={beta}", "grpo.lr=0.01"),
                              source=FixedSource())
        real = learner.reference_logprobs
        counted = []
        monkeypatch.setattr(learner, "reference_logprobs", lambda b, real=real, c=counted: (c.append(1), real(b))[1])
        per_learn = []
        for version in (0, 1):
            before = len(counted)
            metrics = learner.learn([_group(learner, TEXTS, [1.0, 0.0, 0.5, 0.0], version=version)])
            per_learn.append(len(counted) - before)
        calls.append(per_learn)
        # at the reference the KL is 0 without a reference forward; after an update it is
        # measured (beta > 0) or not at all (beta 0: NaN, no forward)
        assert (metrics["kl"] > 1e-6) if beta else (metrics["kl"] != metrics["kl"])
        assert (per_learn[0] == 0) and ((per_learn[1] > 0) == bool(expected[1]))


@pytest.mark.parametrize("loss_type", ["sequence_sum", "token_mean", "grpo", "dr_grpo"])
def test_zero_advantage_rows_are_skipped_with_exact_loss_weights(files, tmp_path, monkeypatch, loss_type):
    """Rewards [1, 0, .5, .5]: two rows have advantage exactly 0. With beta 0 they are not
    run, and the update equals the one with every row in the loss."""
    results = []
    for skip in (True, False):
        learner = GRPOLearner(grpo_cfg(files, tmp_path / f"{loss_type}{skip}", "grpo.beta_kl=0.0", "grpo.lr=1e-2",
                                   f"grpo.loss_type={loss_type}", "grpo.micro_batch=2"), source=FixedSource())
        if not skip:
            monkeypatch.setattr(learner, "loss_rows", lambda rows: list(rows))
        group = _group(learner, TEXTS, [1.0, 0.0, 0.5, 0.5])
        metrics = learner.learn([group])
        assert metrics["rows/skipped"] == (2 if skip else 0)
        results.append((_lora(learner), metrics["loss"]))
    (a, loss_a), (b, loss_b) = results
    assert loss_a == pytest.approx(loss_b, rel=1e-5, abs=1e-7)
    assert all(torch.allclose(a[n], b[n], atol=1e-7) for n in a)
    # with a KL term that has a gradient (after the first update), every row runs
    learner = GRPOLearner(grpo_cfg(files, tmp_path / f"{loss_type}kl", "grpo.beta_kl=0.1", "grpo.lr=1e-2",
                               f"grpo.loss_type={loss_type}"), source=FixedSource())
    assert learner.learn([_group(learner, TEXTS, [1.0, 0.0, 0.5, 0.5])])["rows/skipped"] == 2  # at the reference
    assert learner.learn([_group(learner, TEXTS, [1.0, 0.0, 0.5, 0.5], version=1)])["rows/skipped"] == 0


def test_the_in_process_worker_samples_with_the_learners_model(files, tmp_path):
    """rollout.num_workers=0: no second base in memory; the worker's digest is the learner's."""
    learner = GRPOLearner(grpo_cfg(files, tmp_path / "shared", *TOY, "grpo.steps=1"))
    source = learner.open_source()
    worker = source.worker
    assert worker.loaded.model is learner.peft
    ours = {p.data_ptr() for p in learner.peft.parameters()}
    assert all(p.data_ptr() in ours for p in worker.loaded.model.parameters())
    learner.step()
    assert learner.version == 1 and worker.digest() == (1, learner.weights().digest)
    assert learner.peft.training  # sampling left the learner's modes as they were
    assert not any(m.training for m in learner.peft.modules() if isinstance(m, torch.nn.Dropout))
    learner.close()


def test_block_credit_learns_from_the_opening_passed_when_the_rewards_tie(files, tmp_path):
    """grpo.block_credit: four answers with equal rewards (no scalar signal) of which two got
    through the first opening: the per-opening advantage alone moves the adapter, and only the
    first block's tokens (and the end of turn after the last) carry it."""
    texts = ["x,y,phi\n1.0,1.0,0.0\n2.0,2.0,0.0", "x,y,phi\n1.5,1.0,0.0\n2.0,2.5,0.0",
             "x,y,phi\n1.0,1.5,0.0\n2.5,2.0,0.0", "x,y,phi\n1.5,1.5,0.0\n2.5,2.5,0.0"]
    ran = {}
    for w in (0.0, 0.5):
        learner = GRPOLearner(grpo_cfg(files, tmp_path / f"w{w}", "grpo.beta_kl=0.0", "grpo.lr=1e-2",
                                       f"grpo.block_credit={w}"), source=FixedSource())
        group = dataclasses.replace(_group(learner, texts, [0.2] * 4), scores=[
            {"parse_ok": True, "feasible": False, "passed": p, "openings": 2, "per_opening": 1} for p in (1, 0, 1, 0)])
        before = _lora(learner)
        metrics = learner.learn([group])
        ran[w] = (metrics["updated"], any(not torch.equal(before[n], t) for n, t in _lora(learner).items()))
        lines = learner.token_lines(group.completion_ids[0])
        assert lines[0] == 0 and lines[-1] == 2  # header ... the last row; the end of turn stays on it
    assert ran[0.0] == (0, False) and ran[0.5] == (1, True)
