"""Canonical demonstrations (narrowpass/data/canonical.py): the anchors, the re-picked rows,
verification of every plan written, the prompt's passage pose equal to the rows that copy
it, and the augment/pipeline plumbing."""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from geomjax.errors import UsageError
from geomjax.scene import parse_scene
from narrowpass.data.augment import augment_file
from narrowpass.data.canonical import (
    DEFAULT_TURNS,
    DEFAULT_X,
    OPENING_FORMS,
    anchor_xs,
    anchored_indices,
    rounded,
)

DEMOS = Path(__file__).resolve().parents[2] / "conf" / "demo_data" / "demo_train.jsonl"


def _records(n: int) -> list[dict]:
    return [json.loads(line) for line in DEMOS.read_text().splitlines()[:n]]


@settings(max_examples=40, deadline=None)
@given(k=st.integers(1, 5), distance=st.floats(0.05, 2.0), walls=st.lists(
    st.tuples(st.floats(0.3, 2.0), st.floats(0.02, 0.4)), min_size=1, max_size=4))
def test_anchors_are_ordered_and_never_cross_a_gap_midpoint(k, distance, walls):
    x, openings = 1.0, []
    for gap, thick in walls:  # walls left to right, each `gap` after the last
        x += gap
        openings.append({"x": [x, x + thick], "y": [1.0, 1.6]})
        x += thick
    # anchor_xs reads the openings' x and K alone
    scene = SimpleNamespace(openings=[SimpleNamespace(**o) for o in openings], waypoints_per_opening=k)
    anchors = anchor_xs(scene, distance)
    flat = [a for xs in anchors for a in xs]
    assert len(anchors) == len(openings) and all(len(xs) == k for xs in anchors)
    assert all(b > a for a, b in zip(flat, flat[1:], strict=False))  # strictly left to right
    for i, (o, xs) in enumerate(zip(openings, anchors, strict=True)):
        centre = (o["x"][0] + o["x"][1]) / 2
        if k % 2 == 1:
            assert xs[k // 2] == pytest.approx(centre)
        if k > 1:
            previous_mid = (openings[i - 1]["x"][1] + o["x"][0]) / 2 if i else -np.inf
            assert xs[0] == pytest.approx(max(o["x"][0] - distance, previous_mid + 1e-3))
        if i + 1 < len(openings):  # this opening's rows end before the gap's middle
            assert xs[-1] < (o["x"][1] + openings[i + 1]["x"][0]) / 2


def test_anchored_indices_increase_and_skip_start_and_goal():
    states = np.stack([np.linspace(0, 10, 41), np.zeros(41), np.zeros(41)], axis=1)
    idx = anchored_indices(states, [[1.0, 2.0, 3.0], [5.0, 5.0, 9.99]])
    assert idx == [4, 8, 12, 20, 21, 39]  # a repeated x moves to the next state; never the goal (40)
    assert anchored_indices(states[:4], [[1.0, 2.0, 3.0]]) is None  # no room for three rows
    assert rounded([[1.234, -0.0001, 2.0]]).tolist() == [[1.23, 0.0, 2.0]]
    assert str(rounded([[-0.0001]])[0, 0]) == "0.0"  # never "-0.0" in the text


@pytest.fixture(scope="module")
def canonical_lines(tmp_path_factory):
    out = tmp_path_factory.mktemp("canon")
    manifest = augment_file(DEMOS, out, [], limit=3, canonical=True)
    return manifest, [json.loads(line) for line in (out / "train.jsonl").read_text().splitlines()]


PASSAGE_ROWS = {"passage": lambda k: range(k), "entry": lambda k: range(k // 2 + 1),
                "exit": lambda k: range(k // 2, k), "centre": lambda k: [k // 2], "expert": lambda k: []}
"""The rows of an opening each form puts on the passage pose."""


def check_canonical_lines(manifest, lines, originals, prompt="compact_anchor"):
    """Every plan verifies, the counts add up, and each form's rows copy the prompt's passage."""
    from omegaconf import OmegaConf

    from geomjax.certify import reverify
    from geomjax.densify import Densifier, DensifyConfig
    from lmpolicy.prompts import PromptBuilder
    from narrowpass.compose import compose

    assert manifest["canonical"] and manifest["train"] == len(lines) == len(originals)
    counts = manifest["canonical_openings"]
    assert set(counts) == {*OPENING_FORMS, "unanchored"} == {*PASSAGE_ROWS, "unanchored"}
    n_open = sum(len(r["scene"]["openings"]) for r in originals)
    assert sum(counts[f] for f in OPENING_FORMS) + sum(
        len(r["scene"]["openings"]) for r, line in zip(originals, lines, strict=True) if "canonical" not in line
    ) == n_open
    prompts = PromptBuilder(OmegaConf.to_container(compose("eval_cmd", [f"prompt={prompt}"]).prompt,
                                                   resolve=True))
    densifier = Densifier(DensifyConfig.local())
    for rec, orig in zip(lines, originals, strict=True):
        assert rec["scene"] == orig["scene"]  # the scene and its certificate untouched
        scene = parse_scene(rec["scene"])
        k = scene.waypoints_per_opening
        assert len(rec["waypoints"]) == k * len(scene.openings)
        cert = {**rec["scene"], "certificate": {**rec["scene"]["certificate"], "waypoints": rec["waypoints"]}}
        assert reverify(parse_scene(cert), densifier)["feasible"]  # every canonical plan verifies
        if "canonical" not in rec:
            assert rec["waypoints"] == orig["waypoints"]
            continue
        assert rec["canonical"]["turns"] == manifest["canonical_turns"]
        text = prompts.render(scene)
        passes = re.findall(r"pass ([^\s;]+)", text)
        assert len(passes) == len(scene.openings)
        answer = prompts.answer(rec["waypoints"]).splitlines()[1:]
        for i, form in enumerate(rec["canonical"]["openings"]):
            if form != "expert":
                assert answer[i * k + k // 2] == passes[i]  # the row is the prompt's text, digit for digit
            for r in PASSAGE_ROWS[form](k):
                assert answer[i * k + r].split(",")[1:] == passes[i].split(",")[1:]
    return counts


def test_canonical_plans_verify_and_copy_the_prompt_s_passage(canonical_lines):
    manifest, lines = canonical_lines
    counts = check_canonical_lines(manifest, lines, _records(3))
    assert manifest["canonical_turns"] == "joint" and counts["entry"] == counts["exit"] == 0
    assert counts["passage"] + counts["centre"] >= 1  # something was rewritten


def test_split_turns_put_each_half_on_the_passage_where_it_verifies(tmp_path):
    manifest = augment_file(DEMOS, tmp_path / "split", [], limit=3, canonical=True, canonical_x="exact",
                            canonical_turns="split")
    lines = [json.loads(line) for line in (tmp_path / "split" / "train.jsonl").read_text().splitlines()]
    counts = check_canonical_lines(manifest, lines, _records(3), prompt="compact_rows")
    assert manifest["canonical_turns"] == "split" and counts["entry"] + counts["exit"] >= 1
    with pytest.raises(UsageError, match=r"canonical_turns='both': one of joint, split"):
        augment_file(DEMOS, tmp_path / "bad", [], canonical=True, canonical_turns="both")
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("turns, k, fits, form", [
    ("split", 3, {0, 1, 2}, "passage"), ("split", 3, {0, 1}, "entry"), ("split", 3, {1, 2}, "exit"),
    ("split", 3, {1}, "centre"), ("split", 3, set(), "expert"), ("joint", 3, {0, 1}, "centre"),
    ("joint", 3, {1, 2}, "centre"), ("split", 5, {0, 1, 2}, "entry"), ("split", 5, {0, 1, 2, 3}, "entry"),
    ("split", 2, {0}, "expert"), ("split", 1, {0}, "passage"),
])
def test_the_most_rows_that_verify_go_on_the_passage(turns, k, fits, form):
    """Forms in order (all K, entry half, exit half, the middle row): the first that verifies,
    here under a stand-in verifier that accepts rows on the passage only at the ``fits`` rows."""
    from narrowpass.data.canonical import Canonicaliser

    y, phi = 9.0, 0.5
    can = Canonicaliser(None, None, x="exact", turns=turns)
    can.feasible = lambda scene, plan: all(  # every row on the passage is one that fits
        r in fits for r in range(k) if (plan[k + r, 1], plan[k + r, 2]) == (y, phi))
    scene = SimpleNamespace(waypoints_per_opening=k)
    base = np.zeros((2 * k, 3))
    xs = [float(r) for r in range(k)]
    plan, got = can._on_passage(scene, base, 1, xs, (y, phi))
    assert got == form
    on = {r for r in range(k) if (plan[k + r, 1], plan[k + r, 2]) == (y, phi)}
    assert on == set(PASSAGE_ROWS[form](k))
    assert (plan[:k] == 0).all()  # the other opening's rows untouched
    assert all(plan[k + r, 0] == xs[r] for r in on)


def test_canonical_bad_input(tmp_path):
    with pytest.raises(UsageError, match=r"transforms=\[\]: .*non-empty unless canonical=true"):
        augment_file(DEMOS, tmp_path / "a", [])
    assert not (tmp_path / "a").exists()


@settings(max_examples=40, deadline=None)
@given(xs=st.lists(st.floats(0.01, 0.3), min_size=3, max_size=12), ys=st.data(), t=st.floats(0.0, 1.0))
def test_poses_at_interpolates_the_path_at_the_anchor_x(xs, ys, t):
    from narrowpass.data.canonical import poses_at

    x = np.cumsum(xs)
    y = np.array(ys.draw(st.lists(st.floats(-2, 2), min_size=len(x), max_size=len(x))))
    phi = np.array(ys.draw(st.lists(st.floats(-3.1, 3.1), min_size=len(x), max_size=len(x))))
    states = np.stack([x, y, phi], axis=1)
    j = 1 + int(t * (len(x) - 3))  # an inner state
    target = x[j - 1] + t * (x[j] - x[j - 1])  # between j-1 and j
    pose = poses_at(states, [j], [[target]])[0]
    assert pose[0] == pytest.approx(target)
    f = (target - x[j - 1]) / (x[j] - x[j - 1])
    assert pose[1] == pytest.approx(y[j - 1] + f * (y[j] - y[j - 1]), abs=1e-9)
    turn = np.angle(np.exp(1j * (phi[j] - phi[j - 1])))  # the shorter way round
    assert np.cos(pose[2]) == pytest.approx(np.cos(phi[j - 1] + f * turn), abs=1e-9)
    assert -np.pi <= pose[2] < np.pi
    far = poses_at(states, [j], [[x[-1] + 5.0]])[0]  # no segment beside j spans it: the state itself
    assert far.tolist() == states[j].tolist()


def test_exact_x_rows_are_the_prompt_s_rows_x(tmp_path):
    from omegaconf import OmegaConf

    from geomjax.certify import reverify
    from geomjax.densify import Densifier, DensifyConfig
    from lmpolicy.prompts import PromptBuilder
    from narrowpass.compose import compose

    manifest = augment_file(DEMOS, tmp_path / "exact", [], limit=3, canonical=True, canonical_x="exact")
    assert manifest["canonical_x"] == "exact"
    lines = [json.loads(line) for line in (tmp_path / "exact" / "train.jsonl").read_text().splitlines()]
    prompts = PromptBuilder(OmegaConf.to_container(compose("eval_cmd", ["prompt=compact_rows"]).prompt,
                                                   resolve=True))
    densifier = Densifier(DensifyConfig.local())
    exact = 0
    for rec in lines:
        scene = parse_scene(rec["scene"])
        cert = {**rec["scene"], "certificate": {**rec["scene"]["certificate"], "waypoints": rec["waypoints"]}}
        assert reverify(parse_scene(cert), densifier)["feasible"]
        if (rec.get("canonical") or {}).get("x") != "exact":
            continue
        exact += 1
        k = scene.waypoints_per_opening
        rows_x = re.findall(r"rows x (\S+)", prompts.render(scene))
        answer = prompts.answer(rec["waypoints"]).splitlines()[1:]
        for i, text in enumerate(rows_x):  # every row's x is the prompt's text
            assert [row.split(",")[0] for row in answer[i * k:(i + 1) * k]] == text.split(",")
    assert exact >= 1
    with pytest.raises(UsageError, match=r"canonical_x='middle': one of nearest, exact"):
        augment_file(DEMOS, tmp_path / "bad", [], canonical=True, canonical_x="middle")
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("command", ["augment", "selftrain", "pipeline"])
def test_yaml_defaults_are_the_python_defaults(command):
    """The commands' YAML and the Python keyword defaults (augment_file, Augmenter, the pipeline's
    manifest check) name the same canonical modes: DEFAULT_X / DEFAULT_TURNS are the one source."""
    import inspect

    from omegaconf import OmegaConf

    from narrowpass.commands.pipeline import _augmented_ready
    from narrowpass.data.augment import Augmenter

    cfg = OmegaConf.load(Path(__file__).parents[2] / "conf" / f"{command}_cmd.yaml")
    assert (cfg.canonical_x, cfg.canonical_turns) == (DEFAULT_X, DEFAULT_TURNS)
    for fn in (augment_file, Augmenter.__init__, _augmented_ready):
        params = inspect.signature(fn).parameters
        assert (params["canonical_x"].default, params["canonical_turns"].default) == (DEFAULT_X, DEFAULT_TURNS)
