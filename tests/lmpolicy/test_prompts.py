"""The prompt builder: every number the verifier uses is in the prompt, rendering is
deterministic, the template is swappable, and failure notes say what
docs/design.md#prompt-and-failure-notes says."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from support import config_node

from geomjax.config import conf_dir
from geomjax.generator import generate_scenes, load_ranges
from lmpolicy.parsing import ParseReason, parse_waypoints
from lmpolicy.prompts import PromptBuilder, PromptError, failure_note, note_for
from narrowpass.compose import scene_ranges

DEFAULT_CFG = config_node("prompt")  # PromptConfig's defaults (the ConfigStore node)


@pytest.fixture(scope="module")
def scenes():
    """A few ID and OOD scenes covering every object model and opening count."""
    objects = OmegaConf.to_container(OmegaConf.load(conf_dir() / "objects" / "default.yaml"))
    out = []
    for split in ("id", "ood"):
        ranges = OmegaConf.to_container(scene_ranges(split))
        out += list(generate_scenes(load_ranges(ranges), objects, 8, seed=3))
    assert {s.object.name for s in out} >= {"I", "T", "L", "bar"}
    return out


def _scene_json(text: str) -> dict:
    line = next(ln for ln in text.splitlines() if ln.startswith('{"workspace"'))
    return json.loads(line)


def _assert_close(got, want, decimals: int):
    np.testing.assert_allclose(np.asarray(got, float), np.asarray(want, float),
                               atol=0.5 * 10 ** -decimals + 1e-9, rtol=0)


@pytest.mark.parametrize("decimals", [3, 4])
def test_prompt_holds_every_number_the_verifier_uses(scenes, decimals):
    builder = PromptBuilder({**DEFAULT_CFG, "decimals": decimals})
    for scene in scenes:
        text = builder.render(scene)
        data = _scene_json(text)
        _assert_close(data["workspace"]["x"], scene.workspace.x, decimals)
        _assert_close(data["workspace"]["y"], scene.workspace.y, decimals)
        assert len(data["obstacles"]) == len(scene.obstacles)
        for got, want in zip(data["obstacles"], scene.obstacles, strict=True):
            _assert_close([got["x"], got["y"]], [want.x, want.y], decimals)
        _assert_close(data["object"]["vertices"], scene.object.vertices, decimals)
        assert data["object"]["name"] == scene.object.name
        _assert_close(data["start"], scene.start, decimals)
        _assert_close(data["goal"], scene.goal, decimals)
        num = builder.num
        assert f"at most {num(scene.limits.max_step_lin)} m" in text
        assert f"at most {num(scene.limits.max_step_ang)} rad" in text
        ws = f"x [{num(scene.workspace.x[0])},{num(scene.workspace.x[1])}]"
        assert ws in text
        for k, o in enumerate(scene.openings, start=1):
            line = (f"{k}: wall x [{num(o.x[0])},{num(o.x[1])}] (thickness {num(o.x[1] - o.x[0])}), "
                    f"free y [{num(o.y[0])},{num(o.y[1])}] (width {num(o.y[1] - o.y[0])}, "
                    f"centre {num((o.y[0] + o.y[1]) / 2)})")
            assert line in text
        for k, (a, b) in enumerate(zip(scene.openings[:-1], scene.openings[1:], strict=True), start=1):
            shift = (b.y[0] + b.y[1]) / 2 - (a.y[0] + a.y[1]) / 2
            assert (f"gap {k}-{k + 1}: {num(b.x[0] - a.x[1])} free in x, next centre shifted "
                    f"{num(shift)} in y") in text
        verts = np.asarray(scene.object.vertices)
        assert f"cross-section {num(verts[:, 1].max() - verts[:, 1].min())} across" in text
        # No number carries more decimals than configured.
        for token in re.findall(r"\d+\.(\d+)", text):
            assert len(token) <= decimals


def test_rows_and_format_stated_at_start_and_end(scenes):
    builder = PromptBuilder(DEFAULT_CFG)
    for scene in scenes:
        rows = builder.expected_rows(scene)
        assert rows == scene.waypoints_per_opening * len(scene.openings) == scene.n_waypoints
        text = builder.render(scene)
        lines = text.splitlines()
        assert "x,y,phi" in lines[1] and f"exactly {rows} rows" in lines[1]
        assert "x,y,phi" in lines[-1] and f"exactly {rows} rows" in lines[-1]
        assert "radians" in text and "World frame" in text and "No other text" in text
        for c in ("C1", "C2", "C3", "C4"):
            assert c in text


def test_rendering_is_deterministic(scenes):
    a, b = PromptBuilder(DEFAULT_CFG), PromptBuilder(dict(DEFAULT_CFG))
    for scene in scenes:
        assert a.render(scene) == a.render(scene) == b.render(scene)
        assert a.render(scene) == a.render(scene.model_dump(mode="json"))  # dict input too
        assert a.messages(scene, "n") == b.messages(scene, "n")


def test_prompt_stays_short(scenes):
    """Prompt length is CPU training time (STACK.md): keep the default well under 1k tokens."""
    builder = PromptBuilder(DEFAULT_CFG)
    longest = max(len(builder.render(s)) for s in scenes)
    assert longest < 2200, longest


def test_messages_and_note_slot(scenes):
    builder = PromptBuilder(DEFAULT_CFG)
    scene = scenes[0]
    msgs = builder.messages(scene)
    assert [m["role"] for m in msgs] == ["system", "user"]
    assert msgs[0]["content"] == DEFAULT_CFG["system"]
    note = builder.failure_note({"feasible": False, "violation": "collision", "first_fail_waypoint": 2})
    with_note = builder.render(scene, note)
    assert note not in builder.render(scene)
    lines = with_note.splitlines()
    assert lines[-3] == note and lines[-1].startswith("Answer:")  # just before the format again
    assert builder.render(scene, "") == builder.render(scene)
    no_system = PromptBuilder({**DEFAULT_CFG, "system": None}).messages(scene)
    assert [m["role"] for m in no_system] == ["user"]


def test_failure_notes():
    assert failure_note({"feasible": True, "violation": None}) == "Note: the last attempt was feasible."
    assert failure_note() == "Note: the last attempt was feasible."
    text = failure_note({"feasible": False, "violation": "swept_collision", "first_fail_waypoint": 3,
                         "first_fail_state": 40}, n_waypoints=6)
    assert "waypoint 3" in text and "swept_collision" in text and "row 3" in text
    assert "goal" in failure_note(waypoint_index=7, violation="step_size", n_waypoints=6)
    assert "start" in failure_note(waypoint_index=0, violation="collision")
    assert "wrong_row_count" in failure_note(parse_reason=ParseReason.WRONG_ROW_COUNT)
    with pytest.raises(ValueError, match="violation"):
        failure_note(waypoint_index=1, violation="teleport")
    with pytest.raises(ValueError, match="index"):
        failure_note({"feasible": False, "violation": "collision"})
    with pytest.raises(ValueError, match="n_waypoints"):
        failure_note(waypoint_index=9, violation="collision", n_waypoints=6)
    custom = PromptBuilder({**DEFAULT_CFG, "notes": {"feasible": "OK last time."}})
    assert custom.failure_note({"feasible": True}) == "OK last time."
    assert "waypoint 1" in custom.failure_note(waypoint_index=1, violation="collision")


def test_note_for_attempt():
    bad = parse_waypoints("hello", 3)
    assert "missing_header" in note_for(bad, None, 3)
    good = parse_waypoints("x,y,phi\n1,2,3\n4,5,6\n7,8,9", 3)
    assert "feasible" in note_for(good, {"feasible": True}, 3)
    assert "row 2" in note_for(good, {"feasible": False, "violation": "collision",
                                      "first_fail_waypoint": 2}, 3)


def test_answer_is_what_the_parser_accepts(scenes):
    builder = PromptBuilder(DEFAULT_CFG)
    scene = scenes[0]
    rows = builder.expected_rows(scene)
    wp = np.linspace([1.0, 2.0, -0.3], [9.0, 4.0, 0.3], rows)
    res = parse_waypoints(builder.answer(wp), rows)
    assert res.ok
    np.testing.assert_allclose(res.waypoints, wp, atol=5e-4)


def test_template_swap_by_config(scenes, tmp_path: Path):
    custom = tmp_path / "mine.j2"
    custom.write_text("{{ rows }} rows for {{ object_name }}; start x={{ scene.start[0] | num }}\n"
                      "{% if note %}{{ note }}{% endif %}")
    builder = PromptBuilder({**DEFAULT_CFG, "template": str(custom)})
    scene = scenes[0]
    assert builder.render(scene) == (f"{builder.expected_rows(scene)} rows for {scene.object.name}; "
                                     f"start x={builder.num(scene.start[0])}")


def test_bad_configs_fail_with_the_setting_named(tmp_path: Path, scenes):
    with pytest.raises(PromptError, match="prompt.template=nope.jinja"):
        PromptBuilder({"template": "nope.jinja"})
    with pytest.raises(PromptError, match="prompt.colour"):
        PromptBuilder({"colour": "red"})
    with pytest.raises(PromptError, match="prompt.decimals"):
        PromptBuilder({"decimals": -1})
    with pytest.raises(PromptError, match="prompt.notes.oops"):
        PromptBuilder({"notes": {"oops": "x"}})
    broken = tmp_path / "broken.jinja"
    broken.write_text("line one\n{% for x in %}\n")
    with pytest.raises(PromptError, match=r"broken.jinja:2"):
        PromptBuilder({"template": str(broken)})
    typo = tmp_path / "typo.jinja"
    typo.write_text("{{ rowz }}")
    with pytest.raises(PromptError, match="rowz"):
        PromptBuilder({"template": str(typo)}).render(scenes[0])


def test_hydra_config_node_is_accepted(scenes):
    """Callers pass the composed ``prompt`` group (a DictConfig), not a plain dict."""
    node = OmegaConf.create(DEFAULT_CFG)
    assert PromptBuilder(node).render(scenes[0]) == PromptBuilder(DEFAULT_CFG).render(scenes[0])
    assert PromptBuilder(None).render(scenes[0])  # all defaults


def test_compact_prompt_keeps_the_planning_facts_in_a_third_of_the_tokens(scenes):
    """prompt=compact (the CPU presets): start, goal, workspace, every opening's wall and
    free y, the object's extents and the row count, at the configured 2 decimals; its
    user message is at most 40% of the default's characters on every scene."""
    from narrowpass.compose import compose

    compact = OmegaConf.to_container(compose("eval_cmd", ["prompt=compact"]).prompt, resolve=True)
    builder, default = PromptBuilder(compact), PromptBuilder(DEFAULT_CFG)
    assert compact["answer_decimals"] == 2
    for scene in scenes:
        text = builder.render(scene)
        assert len(text) <= 0.4 * len(default.render(scene)), scene.id
        rows = builder.expected_rows(scene)
        assert f"({rows} rows)" in text and text.count(": wall x ") == len(scene.openings)
        numbers = [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", text)]
        for value in (*scene.start, *scene.goal, *scene.workspace.x, *scene.workspace.y,
                      *(v for o in scene.openings for v in (*o.x, *o.y))):
            assert any(abs(value - n) <= 0.005 + 1e-9 for n in numbers), (scene.id, value)
        assert builder.answer(np.array([[1.234, -2.0, 0.5]])) == "x,y,phi\n1.23,-2,0.5\n"


def test_answer_without_stripped_zeros_has_constant_tokens_per_row():
    """prompt.answer_strip_zeros=false: every row (|x|, |y| < 10) is the same number of
    SmolLM2 tokens, signs included, and the text still parses back to the waypoints."""
    from transformers import AutoTokenizer

    from lmpolicy.gguf_cache import smollm2_tokenizer_folder

    tok = AutoTokenizer.from_pretrained(smollm2_tokenizer_folder())
    fixed = PromptBuilder({**DEFAULT_CFG, "answer_decimals": 2, "answer_strip_zeros": False})
    plain = PromptBuilder({**DEFAULT_CFG, "answer_decimals": 2})
    rng = np.random.default_rng(3)
    wp = np.column_stack([rng.uniform(0, 9.99, 40), rng.uniform(0, 9.99, 40), rng.uniform(-3.1, 3.1, 40)])
    wp[:4, 2] = [0.0, -0.5, 1.0, -1.2]  # zeros and signs that strip_zeros would shorten
    text = fixed.answer(wp)
    assert "\n1.00" in text or ",1.00\n" in text or ",0.00\n" in text
    lengths = {len(tok(line + "\n", add_special_tokens=False).input_ids) for line in text.splitlines()[1:]}
    assert len(lengths) == 1, lengths
    stripped = {len(tok(line + "\n", add_special_tokens=False).input_ids) for line in plain.answer(wp).splitlines()[1:]}
    assert len(stripped) > 1  # the default form varies, which is what the option removes
    res = parse_waypoints(text, len(wp))
    assert res.ok
    np.testing.assert_allclose(res.waypoints, wp, atol=0.005 + 1e-9)


def test_compact_fit_prompt_states_what_fits_each_opening_and_only_it_pays(scenes, monkeypatch):
    """prompt=compact_fit adds each opening's fitting headings and the best one's passage y (the
    numbers opening_best_heading uses); prompts that do not print them never compute them."""
    import re

    from geomjax.baselines.openings import opening_best_heading_waypoints
    from lmpolicy import prompts as prompts_module
    from narrowpass.compose import compose

    fit = OmegaConf.to_container(compose("eval_cmd", ["prompt=compact_fit"]).prompt, resolve=True)
    builder = PromptBuilder(fit)
    for scene in scenes[:3]:
        text = builder.render(scene)
        lines = [ln for ln in text.splitlines() if re.match(r"^\d+: wall x", ln)]
        assert len(lines) == len(scene.openings)
        best = opening_best_heading_waypoints(scene).reshape(len(scene.openings), -1, 3)
        for line, rows in zip(lines, best, strict=True):
            if "best phi" in line:
                phi = float(re.search(r"best phi (-?[\d.]+)", line).group(1))
                assert phi == pytest.approx(rows[0, 2], abs=0.006)  # the heuristic's heading
        assert text.count("gap ") == len(scene.openings) - 1
    compact = OmegaConf.to_container(compose("eval_cmd", ["prompt=compact"]).prompt, resolve=True)

    def boom(*_):
        raise AssertionError("computed without being shown")

    monkeypatch.setattr(prompts_module, "_fit_numbers", boom)
    PromptBuilder(compact).render(scenes[5])
    PromptBuilder(DEFAULT_CFG).render(scenes[5])
