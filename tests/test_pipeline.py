"""`narrowpass demo`'s own pieces: its config and GRPO's reward-curve figure.

The demo itself is the real commands at small sizes (each tested on its own); `make demo`
runs it end to end.
"""

from __future__ import annotations

from pathlib import Path

from geomjax.compose import compose
from trainer.pipeline_cmd import reward_curve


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

