"""Plain helpers shared by several test modules (``import support`` from any test folder).

tests/conftest.py puts tests/ on ``sys.path`` (pytest's default "prepend" import mode), so
this module and ``reference`` import by name from every subfolder. Test modules import
helpers from here, never from one another; the fixtures built on these helpers
(``sft_files``, ``grpo_files``, ``ref``, the bench modules) live in tests/conftest.py.

Sections:

* SFT (tests/trainer/test_sft.py, tests/lmpolicy/test_frozen_prefix.py,
  tests/lmpolicy/test_precision.py): a two-opening scene, a hand-written demonstration, a
  short prompt template, the ``sft_cmd`` config of a tiny run;
* GRPO (tests/trainer/test_grpo.py, tests/trainer/test_grpo_sweep.py,
  tests/lmpolicy/test_precision.py): one-opening scenes, a one-line template, the tiny
  model's config, the ``grpo_cmd`` config of a tiny run, a fixed rollout source;
* scoring (tests/geomjax/test_scoring.py, tests/trainer/test_rewards.py): wall scenes, plans
  that pass or fail in each way, and their CSV answers.
"""

from __future__ import annotations

import math

import numpy as np
from omegaconf import OmegaConf

from geomjax.config import conf_dir
from geomjax.scene import Scene
from narrowpass.compose import (
    compose,
    config_node,  # noqa: F401 - shared with the benchmarks
)

# ----------------------------------------------------------------------------------- SFT

SFT_TEMPLATE = "Plan {{ rows }} rows for the {{ object_name }}.\n{% if note %}\n{{ note }}\n{% endif %}\n"


def sft_scene(i: int = 0) -> dict:
    """Two walls with an opening each; a square object; K = 1 waypoint per opening."""
    return {
        "id": f"t-{i}", "split": "id",
        "workspace": {"x": [0.0, 10.0], "y": [0.0, 4.0]},
        "obstacles": [{"x": [3.0, 3.4], "y": [0.0, 1.5]}, {"x": [3.0, 3.4], "y": [2.5, 4.0]},
                      {"x": [6.0, 6.4], "y": [0.0, 1.5]}, {"x": [6.0, 6.4], "y": [2.5, 4.0]}],
        "openings": [{"x": [3.0, 3.4], "y": [1.5, 2.5]}, {"x": [6.0, 6.4], "y": [1.5, 2.5]}],
        "object": {"name": "O", "vertices": [[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2]]},
        "start": [1.0, 2.0, 0.0], "goal": [9.0, 2.0, 0.0],
        "waypoints_per_opening": 1,
        "limits": {"max_step_lin": 0.2, "max_step_ang": 0.2},
    }


# The demonstration of sft_scene: one waypoint in the middle of each opening.
SFT_DEMO = [[3.2, 2.0, 0.0], [6.2, 2.0, 0.0]]


def sft_cfg(files, out, *extra) -> dict:
    """The resolved ``sft_cmd`` config of a tiny CPU run on ``files`` (the ``sft_files``
    fixture, or a dict with the same ``data`` and ``template`` keys)."""
    overrides = [f"data={files['data']}", f"out={out}", "model=tiny",
                 f"prompt.template={files['template']}", "prompt.system=null",
                 "sft.threads=1", "sft.lora_r=4", "sft.lora_alpha=8", "sft.grad_accum=2",
                 "sft.batch_size=1", "sft.epochs=2", "sft.lr=0.01", "sft.progress=false",
                 "sft.mixed_precision=no", "generation.max_new_tokens=24", *extra]
    return OmegaConf.to_container(compose("sft_cmd", overrides), resolve=True)


# ---------------------------------------------------------------------------------- GRPO

GRPO_TEMPLATE = "Plan {{ rows }} rows for the {{ object_name }}.\n"


def grpo_scene(i: int) -> dict:
    """One wall with one opening; a square object; K = 1 waypoint."""
    return {"id": f"t-{i}", "split": "id", "workspace": {"x": [0.0, 10.0], "y": [0.0, 4.0]},
            "obstacles": [{"x": [3.0, 3.4], "y": [0.0, 1.5]}, {"x": [3.0, 3.4], "y": [2.5, 4.0]}],
            "openings": [{"x": [3.0, 3.4], "y": [1.5, 2.5]}],
            "object": {"name": "O", "vertices": [[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2]]},
            "start": [1.0, 2.0, 0.0], "goal": [9.0, 2.0, 0.0], "waypoints_per_opening": 1,
            "limits": {"max_step_lin": 0.2, "max_step_ang": 0.2}}


def tiny_model_cfg() -> dict:
    """conf/model/tiny.yaml as a plain dict (the tiny random Llama)."""
    return OmegaConf.to_container(OmegaConf.load(conf_dir() / "model" / "tiny.yaml"))


def grpo_cfg(files, out, *extra) -> dict:
    """The resolved ``grpo_cmd`` config of a tiny in-process run on ``files`` (the
    ``grpo_files`` fixture, or a dict with the same ``data``, ``adapter`` and ``template``)."""
    overrides = [f"data={files['data']}", f"adapter={files['adapter']}", f"out={out}", "model=tiny",
                 f"prompt.template={files['template']}", "prompt.system=null", "rollout.num_workers=0",
                 "grpo.group_size=4", "grpo.prompts_per_step=2", "grpo.steps=2", "grpo.max_new_tokens=6",
                 "grpo.threads=1", "grpo.progress=false", "grpo.mixed_precision=no",
                 "grpo.checkpoint_every=0", *extra]
    return OmegaConf.to_container(compose("grpo_cmd", overrides), resolve=True)


class FixedSource:
    """A RolloutSource that hands back the groups it is given (for learn-level tests)."""

    def __init__(self, groups=()):
        self.groups, self.synced = list(groups), []

    def sync(self, weights):
        self.synced.append(weights.version)

    def rollout(self, tasks, group_size, *, seed):
        return self.groups

    def digests(self):
        return []

    def close(self):
        pass


# ------------------------------------------------------------------------------- scoring

BAR = [[-0.5, -0.1], [0.5, -0.1], [0.5, 0.1], [-0.5, 0.1]]
L_SHAPE = [[-0.5, -0.3], [0.5, -0.3], [0.5, -0.1], [-0.3, -0.1], [-0.3, 0.3], [-0.5, 0.3]]


def wall_scene(scene_id: str, gap: tuple[float, float], verts=BAR, split: str = "id") -> Scene:
    """8 x 4 workspace, walls at x = 3 and x = 5 with openings ``gap`` (y range)."""
    y0, y1 = gap
    return Scene.model_validate({
        "id": scene_id, "split": split,
        "workspace": {"x": [0.0, 8.0], "y": [0.0, 4.0]},
        "obstacles": [{"x": [2.9, 3.1], "y": [0.0, y0]}, {"x": [2.9, 3.1], "y": [y1, 4.0]},
                      {"x": [4.9, 5.1], "y": [0.0, y0 + 0.2]}, {"x": [4.9, 5.1], "y": [y1 + 0.2, 4.0]}],
        "openings": [{"x": [2.9, 3.1], "y": [y0, y1]}, {"x": [4.9, 5.1], "y": [y0 + 0.2, y1 + 0.2]}],
        "object": {"name": "L" if verts is L_SHAPE else "bar", "vertices": verts},
        "start": [1.0, 2.0, 0.0], "goal": [7.0, 2.0, 0.0],
        "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618},
        "waypoints_per_opening": 1,
    })


SCORING_SCENES = [wall_scene("s-1", (1.6, 2.4)), wall_scene("s-2", (1.2, 2.2)),
                  wall_scene("s-3", (1.5, 2.7), L_SHAPE)]


def answers(scene: Scene) -> list[np.ndarray]:
    """Plans that pass, hit a wall, leave the workspace, or take a sharp turn."""
    a, b = scene.openings
    mid = lambda o, dy=0.0, phi=0.0: [sum(o.x) / 2, sum(o.y) / 2 + dy, phi]  # noqa: E731
    return [np.array([mid(a), mid(b)]), np.array([mid(a, 1.5), mid(b)]),
            np.array([[3.0, 3.95, 0.0], mid(b)]), np.array([mid(a, 0.0, 1.2), mid(b, 0.0, -1.0)])]


def csv(waypoints: np.ndarray) -> str:
    """A plan as the policy's CSV answer (header, 4 decimals)."""
    return "x,y,phi\n" + "\n".join(",".join(f"{v:.4f}" for v in row) for row in waypoints)


def save_random_b_adapter(model_cfg: dict, folder, lora_dropout: float = 0.05) -> str:
    """A tiny "SFT" adapter saved to ``folder``: LoRA r=4 on the model, B drawn at random
    (seeded), so the adapter changes the policy (a fresh LoRA's B is 0) and KL can grow."""
    import torch

    from lmpolicy.loading import load_model
    from lmpolicy.lora import add_lora
    from trainer.sft_config import SFTConfig

    peft = add_lora(load_model(model_cfg).model, SFTConfig(lora_r=4, lora_alpha=8, lora_dropout=lora_dropout))
    with torch.no_grad():
        gen = torch.Generator().manual_seed(1)
        for name, p in peft.named_parameters():
            if "lora_B" in name:
                p.copy_(torch.randn(p.shape, generator=gen) * 0.05)
    peft.save_pretrained(str(folder), safe_serialization=True)
    return str(folder)


def line(a, b, step: float = 0.2) -> np.ndarray:
    """Dense states from pose a to pose b, steps well inside the C4 limits."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(1, math.ceil(np.linalg.norm(b[:2] - a[:2]) / step))
    return a + np.linspace(0, 1, n + 1)[:, None] * (b - a)


class StraightDensifier:
    """A fake with the densifier's API: straight segments at 0.2 m per step, each marked
    planned (no fallback), so figure and GUI tests need no lattice."""

    def densify_many(self, scene, waypoint_sets, *, to_goal: bool = True):
        return [self.densify(scene, w, to_goal=to_goal) for w in waypoint_sets]

    def densify(self, scene, waypoints, *, to_goal: bool = True):
        from types import SimpleNamespace

        poses = [np.asarray(scene.start), *np.asarray(waypoints).reshape(-1, 3)]
        poses += [np.asarray(scene.goal)] if to_goal else []
        states, segment = [poses[0]], [0]  # the start belongs to "segment 0" (docs/densifier.md#segments)
        for j in range(len(poses) - 1):
            part = line(poses[j], poses[j + 1])[1:]
            states.extend(part)
            segment.extend([j + 1] * len(part))
        return SimpleNamespace(states=np.asarray(states), segment=np.asarray(segment),
                               fallback=np.zeros(len(poses) - 1, bool))


def tiny_scene(scene_id: str = "t-000001", goal_y: float = 2.0, k: int = 1) -> Scene:
    """6 x 4 workspace, one wall at x = 3 with an opening at y in [1.6, 2.4], a bar; K = k."""
    return Scene.model_validate({
        "id": scene_id, "split": "id",
        "workspace": {"x": [0.0, 6.0], "y": [0.0, 4.0]},
        "obstacles": [{"x": [2.8, 3.2], "y": [0.0, 1.6]}, {"x": [2.8, 3.2], "y": [2.4, 4.0]}],
        "openings": [{"x": [2.8, 3.2], "y": [1.6, 2.4]}],
        "object": {"name": "bar", "vertices": BAR},
        "start": [1.0, 2.0, 0.0], "goal": [5.0, goal_y, 0.0],
        "limits": {"max_step_lin": 0.25, "max_step_ang": 0.2618},
        "waypoints_per_opening": k,
    })
