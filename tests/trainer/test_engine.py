"""The shared trainer plumbing (trainer/engine.py) on a toy model: the learning-rate
schedule by hand, clip_and_step against torch's own clipping, a checkpoint round trip that
continues exactly as the uninterrupted run, and the helpers both trainers use."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from trainer.engine import (
    LRSchedule,
    TrainingEngine,
    epoch_order,
    load_trainable,
    plain,
    trainable_state,
    warmup_steps,
)


@dataclass
class Settings:
    lr: float = 0.1
    betas: tuple = (0.9, 0.999)
    weight_decay: float = 0.01
    schedule: str = "cosine"
    warmup_steps: int = 1
    warmup_ratio: float = 0.0


def toy() -> torch.nn.Module:
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 1))
    model[0].requires_grad_(False)  # a frozen "base" layer: not in the checkpoint
    return model


def engine_for(tmp_path, model, total=6, seed=0) -> tuple[TrainingEngine, torch.nn.Module]:
    engine = TrainingEngine(tmp_path, cpu=True, mixed_precision="no", seed=seed)
    params = [p for p in model.parameters() if p.requires_grad]
    return engine, engine.prepare(model, params, Settings(), total)


def backward(model, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    x, y = torch.randn(5, 3, generator=g), torch.randn(5, 1, generator=g)
    ((model(x) - y) ** 2).mean().backward()


def test_lr_schedule_by_hand():
    cos = LRSchedule("cosine", 2, 6)
    assert [cos(s) for s in range(2)] == [1 / 3, 2 / 3]
    assert cos(2) == 1.0 and cos(4) == pytest.approx(0.5) and cos(6) == pytest.approx(0.0)
    assert cos(9) == pytest.approx(0.0)  # past the end: the final value
    lin = LRSchedule("linear", 0, 4)
    assert [lin(s) for s in range(5)] == [1.0, 0.75, 0.5, 0.25, 0.0]
    assert [LRSchedule("constant", 1, 4)(s) for s in range(3)] == [0.5, 1.0, 1.0]
    assert LRSchedule("cosine", 0, 0)(0) == 1.0  # a zero-step run: no division by zero
    assert warmup_steps(Settings(warmup_ratio=0.25), 10) == 2 and warmup_steps(Settings(), 10) == 1


def test_clip_and_step_equals_torch_clipping(tmp_path):
    torch.manual_seed(0)
    mine = toy()
    theirs = toy()
    theirs.load_state_dict(mine.state_dict())
    engine, mine = engine_for(tmp_path, mine)
    params = [p for p in theirs.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=0.1, betas=(0.9, 0.999), weight_decay=0.01)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, LRSchedule("cosine", 1, 6))
    for step, max_norm in enumerate((0.05, 0.0, 0.05)):
        assert engine.lr == opt.param_groups[0]["lr"]
        backward(mine, step)
        backward(theirs, step)
        expected = float(torch.norm(torch.stack([p.grad.norm() for p in params])))
        if max_norm > 0:
            torch.nn.utils.clip_grad_norm_(params, max_norm)
        opt.step()
        sched.step()
        opt.zero_grad(set_to_none=True)
        assert engine.clip_and_step(max_norm) == pytest.approx(expected, rel=1e-6)
        assert all(p.grad is None for p in engine.params)
        for a, b in zip(mine.parameters(), theirs.parameters(), strict=True):
            assert torch.equal(a, b)


def test_checkpoint_round_trip_continues_the_uninterrupted_run(tmp_path):
    def run(engine, model, steps):
        for s in steps:
            backward(model, s)
            model[1].weight.grad += 1e-3 * torch.randn_like(model[1].weight)  # draws from the RNG
            engine.clip_and_step(1.0)

    torch.manual_seed(0)
    straight, straight_model = engine_for(tmp_path / "a", toy())
    run(straight, straight_model, range(4))

    torch.manual_seed(0)
    first, model = engine_for(tmp_path / "b", toy())
    run(first, model, range(2))
    saved = first.save_checkpoint(2, model, {"epoch": 1}, keep=1)
    assert saved == first.latest_checkpoint() and json.loads((saved / "state.json").read_text())["epoch"] == 1
    assert set(trainable_state(model)) == {"1.weight", "1.bias"}
    torch.manual_seed(0)
    again, resumed = engine_for(tmp_path / "b", toy(), seed=123)
    state = again.load_checkpoint(again.latest_checkpoint(), resumed, ValueError("not mine"))
    assert state["step"] == 2 and again.lr == first.lr
    run(again, resumed, range(2, 4))
    for a, b in zip(resumed.parameters(), straight_model.parameters(), strict=True):
        assert torch.equal(a, b)
    with pytest.raises(KeyError, match="other weights"):
        load_trainable(torch.nn.Linear(2, 2), trainable_state(resumed), KeyError("other weights"))


def test_run_files_and_helpers(tmp_path):
    engine, _ = engine_for(tmp_path, toy())
    engine.write_config({"out": str(tmp_path), "path": tmp_path}, {"dtype": "float32"})
    assert json.loads((tmp_path / "config.json").read_text()) == {
        "out": str(tmp_path), "path": str(tmp_path), "precision": {"dtype": "float32"}}
    log = engine.open_log(("loss", "lr"), resume_step=None)
    log.log(1, {"loss": 0.5, "lr": 0.1})
    log.close()
    assert (tmp_path / "log.csv").read_text().splitlines() == ["step,loss,lr", "1,0.5,0.1"]
    engine.write_summary({"step": 1})
    assert json.loads((tmp_path / "summary.json").read_text()) == {"step": 1}
    bar = engine.progress(False, total=3, initial=1, desc="toy")
    assert bar.disable and bar.n == 1
    bar.close()
    assert plain(OmegaConf.create({"a": "${b}", "b": 2})) == {"a": 2, "b": 2}
    order = epoch_order(10, 3, 1)
    assert sorted(order.tolist()) == list(range(10)) and np.array_equal(order, epoch_order(10, 3, 1))
    assert not np.array_equal(order, epoch_order(10, 3, 2))
    assert math.isclose(LRSchedule("linear", 0, 2)(1), 0.5)
