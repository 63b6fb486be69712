"""`narrowpass demo`'s own pieces: its config and GRPO's reward-curve figure.

The demo itself is the real commands at small sizes (each tested on its own); `make demo`
runs it end to end.
"""

from __future__ import annotations

import json
from pathlib import Path

from narrowpass.commands.demo import reward_curve
from narrowpass.compose import compose


def test_demo_config_names_a_prompt_every_model_row_shares():
    cfg = compose("demo_cmd", [])
    assert int(cfg.grpo_steps) >= 1 and int(cfg.sft_epochs) >= 1
    # the prompt the SFT / GRPO adapters are trained with is the one they are evaluated with
    prompt = compose("eval_cmd", [f"prompt={cfg.llm_prompt}"]).prompt
    assert prompt.template.endswith(".jinja")


def test_reward_curve_draws_the_logged_steps(tmp_path: Path):
    log = tmp_path / "log.csv"
    log.write_text("step,reward,reward_std,parse_rate\n1,0.0,0.0,0.0\n2,0.25,0.1,0.5\n")
    figure = tmp_path / "curve.png"
    reward_curve(log, figure)
    assert figure.stat().st_size > 1000
    from matplotlib.image import imread

    pixels = imread(figure)
    assert pixels.shape[0] > 100 and pixels.shape[1] > 100


def test_reward_curve_of_an_empty_log_writes_nothing(tmp_path: Path):
    log = tmp_path / "log.csv"
    log.write_text("step,reward,reward_std\n")
    reward_curve(log, tmp_path / "curve.png")
    assert not (tmp_path / "curve.png").exists()



def test_demo_stages_leave_precision_to_the_hardware_and_chain_the_adapters(tmp_path: Path):
    from narrowpass.commands.demo import caption, demo_stages

    cfg = compose("demo_cmd", [f"out={tmp_path}"])
    stages, llm = demo_stages(cfg)
    argvs = [argv for stage in stages for argv in stage.commands]
    assert not any("dtype" in arg or "mixed_precision" in arg for argv in argvs for arg in argv)
    assert [label for label, _ in llm] == ["llm", "sft", "fd-sft", "fd-sft+grpo"]
    fd = next(a for a in argvs if a[0] == "sft" and "sft.failure_notes=true" in a)
    plain = next(a for a in argvs if a[0] == "sft" and "sft.failure_notes=true" not in a)
    assert [x for x in fd if x.startswith("sft.epochs=")] == [x for x in plain if x.startswith("sft.epochs=")]
    # failure-driven SFT branches from the plain run, which keeps the checkpoint it starts from
    branch = int(cfg.fd_branch_epoch)
    assert f"sft.branch_from={tmp_path / 'runs' / 'sft'}" in fd and f"sft.branch_epoch={branch}" in fd
    assert f"sft.checkpoint_keep={int(cfg.sft_epochs) - branch + 1}" in plain
    scratch = [a for s in demo_stages(compose("demo_cmd", [f"out={tmp_path}", "fd_branch_epoch=0"]))[0]
               for a in s.commands if a[0] == "sft"]
    assert not any(x.startswith(("sft.branch", "sft.checkpoint_keep")) for a in scratch for x in a)
    import pytest

    from geomjax.errors import UsageError

    with pytest.raises(UsageError, match="fd_branch_epoch=8: 0 .* or an epoch inside the plain run's 8"):
        demo_stages(compose("demo_cmd", [f"out={tmp_path}", "fd_branch_epoch=8", "sft_epochs=8"]))
    grpo = next(a for a in argvs if a[0] == "grpo")
    assert f"adapter={tmp_path / 'runs' / 'fd-sft' / 'adapter'}" in grpo
    evals = [a for a in argvs if a[:2] == ["eval", "policy=llm"]]
    assert len(evals) == 4 and not any(arg.startswith("eval.limit=") for a in evals for arg in a)
    # the data set is as big as the issue asks: >= 20 ID + 10 OOD scenes, planners on all
    assert int(cfg.n_eval_id) >= 20 and int(cfg.n_eval_ood) >= 10
    assert "20 ID + 10 OOD" in caption(cfg, llm) and "2 GRPO steps" in caption(cfg, llm)


def test_demo_without_model_rows_is_planners_only(tmp_path: Path):
    from narrowpass.commands.demo import demo_stages

    stages, llm = demo_stages(compose("demo_cmd", [f"out={tmp_path}", "llm_rows=false"]))
    assert llm == [] and [s.name for s in stages] == ["data", "planners and heuristics"]


def test_shipped_demonstrations_are_the_demo_training_set():
    """conf/data/demo_train.jsonl: 60 ID demonstrations with K x openings waypoints each."""
    from geomjax.config import conf_path
    from lmpolicy.prompts import PromptBuilder
    from narrowpass.commands.demo import SHIPPED_TRAIN
    from trainer.sft_data import load_demos

    cfg = compose("demo_cmd", [])
    path = conf_path(*SHIPPED_TRAIN)
    demos = load_demos(path, PromptBuilder(compose("eval_cmd", ["prompt=compact"]).prompt))
    assert len(demos) == int(cfg.n_train) == 60
    assert len({d.id for d in demos}) == 60 and all(d.id.startswith("id-train-") for d in demos)
    for demo in demos:
        rows = demo.answer.strip().splitlines()
        assert rows[0] == "x,y,phi"
        assert len(rows) - 1 == demo.scene.waypoints_per_opening * len(demo.scene.openings)
        assert demo.scene.certificate is not None


def test_demo_stage_steps_run_in_order(tmp_path: Path):
    """Shipped data: copy, mix, then verify every certificate (train and evaluation) and
    check each verdict; data=build runs `narrowpass demos` instead."""
    import pytest

    from geomjax.errors import UsageError
    from narrowpass.commands import demo as pipeline_cmd

    stages, _ = pipeline_cmd.demo_stages(compose("demo_cmd", [f"out={tmp_path}"]))
    data = stages[0]
    kinds = [s[0] if isinstance(s, list) else s.__name__ for s in data.steps]
    assert kinds == ["<lambda>", "<lambda>", "verify", "<lambda>", "verify", "<lambda>"]
    assert not any(s[0] == "demos" for s in data.commands)
    built = pipeline_cmd.demo_stages(compose("demo_cmd", [f"out={tmp_path}", "data_source=build"]))[0][0]
    assert built.commands[0][0] == "demos" and "n_train=60" in built.commands[0]
    with pytest.raises(UsageError, match="data_source=maybe"):
        pipeline_cmd.demo_stages(compose("demo_cmd", [f"out={tmp_path}", "data_source=maybe"]))
    verdicts = tmp_path / "v.jsonl"
    verdicts.write_text('{"feasible": true}\n{"feasible": false}\n')
    with pytest.raises(UsageError, match=r"records \[1\]"):
        pipeline_cmd._check_all_feasible(verdicts)


def test_shipped_data_prefixes_and_limits(tmp_path: Path):
    import pytest

    from geomjax.errors import UsageError
    from narrowpass.commands import demo as pipeline_cmd

    sizes = {"train.jsonl": 5, "eval_id.jsonl": 3, "eval_ood.jsonl": 2}
    pipeline_cmd._copy_shipped(tmp_path / "d", sizes)
    for name, n in sizes.items():
        assert len((tmp_path / "d" / name).read_text().splitlines()) == n
    mixed = pipeline_cmd._mix(tmp_path / "d")
    splits = [json.loads(line)["scene"]["split"] for line in mixed.read_text().splitlines()]
    assert splits == ["id"] * 3 + ["ood"] * 2
    with pytest.raises(UsageError, match="n_eval_ood"):
        pipeline_cmd._copy_shipped(tmp_path / "e", {**sizes, "eval_ood.jsonl": 11})
