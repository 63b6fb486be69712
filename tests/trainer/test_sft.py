"""LoRA SFT on the tiny model: loss mask, hand-computed loss, frozen base, learning, notes,
resume, and the adapter in ``eval``.

Inputs: a hand-built two-opening scene, a hand-written demonstration and a short prompt
template (tests/support.py, written out by the ``sft_files`` fixture of tests/conftest.py),
the real SmolLM2 chat template and tokenizer, the tiny random Llama.
"""

from __future__ import annotations

import json

import pytest
import torch
from omegaconf import OmegaConf
from support import sft_cfg, sft_scene

from geomjax.config import conf_dir
from lmpolicy.chat import chat_text, end_of_turn
from lmpolicy.generation import generate
from lmpolicy.loading import load_model
from lmpolicy.prompts import PromptBuilder
from narrowpass.compose import compose
from trainer.sft import epoch_windows, refresh_notes, train
from trainer.sft_config import SFTConfig, SFTError
from trainer.sft_data import IGNORE, build_examples, collate, completion_loss_sum, load_demos

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def files(sft_files) -> dict:
    """The tiny SFT inputs (tests/conftest.py's ``sft_files``)."""
    return sft_files


@pytest.fixture(scope="module")
def tiny():
    return load_model(OmegaConf.to_container(OmegaConf.load(conf_dir() / "model" / "tiny.yaml")))


def test_yaml_defaults_equal_the_dataclass():
    from dataclasses import asdict

    from support import config_node

    yaml = config_node("sft")  # the ConfigStore node: SFTConfig's own defaults
    assert set(yaml) == set(asdict(SFTConfig()))
    typed = SFTConfig.from_cfg(yaml)
    assert typed == SFTConfig()
    for preset in ("cpu", "gpu"):
        cfg = OmegaConf.to_container(compose("sft_cmd", ["data=x", f"sft={preset}"]), resolve=True)
        SFTConfig.from_cfg(cfg["sft"])


def test_mask_covers_exactly_the_completion_tokens(files, tiny):
    """Token by token with the real SmolLM2 chat template: prompt ids are exactly what
    generation sees, labels are the completion from the header to the end of turn."""
    tok = tiny.tokenizer
    prompts = PromptBuilder({"template": files["template"], "system": "You plan."})
    demos = load_demos(files["data"], prompts)
    examples, dropped = build_examples(tok, prompts, demos, [None] * 4, 512)
    assert not dropped
    ex = examples[0]
    msgs = prompts.messages(demos[0].scene)
    gen_ids = tok(chat_text(tok, msgs), add_special_tokens=False).input_ids
    assert ex.prompt_ids == gen_ids
    assert tok.decode(ex.prompt_ids).endswith("<|im_start|>assistant\n")
    labelled = [t for t, lab in zip(ex.input_ids, ex.labels, strict=True) if lab != IGNORE]
    assert labelled == ex.completion_ids
    assert all(lab == IGNORE for lab in ex.labels[:len(ex.prompt_ids)])
    text = tok.decode(labelled)
    assert text.startswith("x,y,phi\n") and text.endswith("<|im_end|>")
    assert text == demos[0].answer + end_of_turn(tok).rstrip("\n")
    # padding is unlabelled and unattended
    batch = collate([examples[0], examples[1]], tok.pad_token_id)
    short = min(len(examples[0]), len(examples[1]))
    row = 0 if len(examples[0]) == short else 1
    assert (batch["labels"][row, short:] == IGNORE).all()
    assert (batch["attention_mask"][row, short:] == 0).all()


def test_truncation_fails_loudly_or_drops(files, tiny):
    prompts = PromptBuilder({"template": files["template"]})
    demos = load_demos(files["data"], prompts)
    with pytest.raises(Exception, match="truncated into the completion"):
        build_examples(tiny.tokenizer, prompts, demos, [None] * 4, 40)
    kept, dropped = build_examples(tiny.tokenizer, prompts, demos, [None] * 4, 40, "drop")
    assert kept == [] and dropped == [0, 1, 2, 3]


def test_loss_equals_a_hand_computation(files, tiny):
    tok = tiny.tokenizer
    prompts = PromptBuilder({"template": files["template"]})
    demos = load_demos(files["data"], prompts)
    examples, _ = build_examples(tok, prompts, demos, [None] * 4, 512)
    batch = collate(examples[:2], tok.pad_token_id)
    with torch.no_grad():
        logits = tiny.model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"]).logits
    total, count = completion_loss_sum(logits, batch["labels"])
    hand, n = 0.0, 0
    for b, ex in enumerate(examples[:2]):
        logp = torch.log_softmax(logits[b].double(), dim=-1)
        for t in range(len(ex.prompt_ids), len(ex)):
            hand -= float(logp[t - 1, ex.input_ids[t]])
            n += 1
    assert count == n == sum(len(e.completion_ids) for e in examples[:2])
    assert float(total) == pytest.approx(hand, rel=1e-5)

    # sft.structure_weight: the token after a line break (another row's first digit, or the
    # end of turn) weighs w, every other token 1
    from lmpolicy.chat import stop_token_ids
    from lmpolicy.generation import newline_tables
    from trainer.sft_data import structure_weights

    assert structure_weights(tok, 1.0) is None
    weighted, count_w = completion_loss_sum(logits, batch["labels"], structure_weights(tok, 3.0))
    counts = newline_tables(tok)[0]
    stops = set(stop_token_ids(tok))
    hand_w, decisions, stop_weights = 0.0, 0, []
    for b, ex in enumerate(examples[:2]):
        logp = torch.log_softmax(logits[b].double(), dim=-1)
        for t in range(len(ex.prompt_ids), len(ex)):
            tid, before = ex.input_ids[t], ex.input_ids[t - 1]
            first = t == len(ex.prompt_ids)  # its predecessor is the prompt's: weight 1
            w = 3.0 if (not first and counts[before] > 0) else 1.0
            decisions += w == 3.0
            if tid in stops:
                stop_weights.append(w)
            hand_w -= w * float(logp[t - 1, tid])
    # every row after the first is a decision, and so is each end of turn (after the last row)
    assert decisions >= 4 and count_w == n and stop_weights == [3.0, 3.0]
    assert float(weighted) == pytest.approx(hand_w, rel=1e-5)


def test_windows_cover_each_example_once_per_epoch():
    sc = SFTConfig(batch_size=2, grad_accum=2, seed=3)
    for epoch in range(2):
        flat = [i for w in epoch_windows(7, sc, epoch, 1, 0) for m in w for i in m]
        assert sorted(flat) == list(range(7))
    assert epoch_windows(7, sc, 0, 1, 0) != epoch_windows(7, sc, 1, 1, 0)
    two = [sorted(i for w in epoch_windows(7, sc, 0, 2, r) for m in w for i in m) for r in (0, 1)]
    assert set(two[0]) | set(two[1]) == set(range(7))


def test_only_lora_changes_and_loss_goes_down(files, tmp_path):
    cfg = sft_cfg(files, tmp_path / "run", "sft.epochs=6", "sft.lr=0.02")
    base = load_model(cfg["model"])
    before = {k: v.clone() for k, v in base.model.state_dict().items()}
    result = train(cfg, loaded=base)
    assert result.finished and (result.adapter / "adapter_model.safetensors").is_file()
    # get_peft_model injects LoRA layers into base.model in place
    names = set()
    for name, value in base.model.state_dict().items():
        if "lora_" in name:
            continue
        key = name.replace("base_layer.", "")
        names.add(key)
        assert torch.equal(value, before[key]), name
    assert names == set(before)
    assert any("lora_B" in n for n in base.model.state_dict())
    rows = (tmp_path / "run" / "log.csv").read_text().splitlines()[1:]
    losses = [float(r.split(",")[2]) for r in rows]
    assert len(losses) == 12
    assert sum(losses[-2:]) < 0.7 * sum(losses[:2])
    assert (tmp_path / "run" / "tb").is_dir() and any((tmp_path / "run" / "tb").iterdir())
    header = (tmp_path / "run" / "log.csv").read_text().splitlines()[0]
    for col in ("loss", "lr", "grad_norm", "tokens_per_s"):
        assert col in header


def test_resume_matches_the_uninterrupted_run(files, tmp_path):
    from safetensors.torch import load_file

    extra = ("sft.epochs=2", "sft.lora_dropout=0.1", "sft.failure_notes=true")
    full = train(sft_cfg(files, tmp_path / "full", *extra))
    cut = sft_cfg(files, tmp_path / "cut", *extra)
    first = train(cut, stop_after=1)  # "killed" after one optimizer step, mid-epoch
    assert not first.finished and first.adapter is None
    second = train({**cut, "resume": True}, stop_after=2)  # through the epoch end and its notes
    assert not second.finished
    third = train({**cut, "resume": True})
    assert third.finished and third.step == full.step == 4
    a = load_file(str(full.adapter / "adapter_model.safetensors"))
    b = load_file(str(third.adapter / "adapter_model.safetensors"))
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    notes_a = json.loads((tmp_path / "full" / "notes" / "stats.json").read_text())
    notes_b = json.loads((tmp_path / "cut" / "notes" / "stats.json").read_text())
    assert [n["mix"] for n in notes_a] == [n["mix"] for n in notes_b]
    rows = (tmp_path / "cut" / "log.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3, 4]


def test_a_branch_continues_the_run_exactly_and_failure_notes_take_over(files, tmp_path):
    """sft.branch_from=RUN sft.branch_epoch=E starts from RUN's checkpoint at epoch E: without
    notes it ends with RUN's own adapter bit for bit; with notes it refreshes them first."""
    from safetensors.torch import load_file

    extra = ("sft.epochs=3", "sft.checkpoint_keep=4")
    trunk = train(sft_cfg(files, tmp_path / "trunk", *extra))
    same = train(sft_cfg(files, tmp_path / "same", *extra, f"sft.branch_from={tmp_path / 'trunk'}",
                      "sft.branch_epoch=2"))
    a = load_file(str(trunk.adapter / "adapter_model.safetensors"))
    b = load_file(str(same.adapter / "adapter_model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    steps = [int(r.split(",")[0]) for r in (tmp_path / "same" / "log.csv").read_text().splitlines()[1:]]
    assert steps == [5, 6] and same.step == trunk.step == 6  # 4 examples, 2 per step: 2 steps an epoch
    fd = train(sft_cfg(files, tmp_path / "fd", *extra, f"sft.branch_from={tmp_path / 'trunk'}",
                    "sft.branch_epoch=1", "sft.failure_notes=true", "sft.notes_max_prompts=1"))
    stats = json.loads((tmp_path / "fd" / "notes" / "stats.json").read_text())
    assert fd.finished and [s["epoch"] for s in stats] == [0, 1] and stats[0]["step"] == 2
    c = load_file(str(fd.adapter / "adapter_model.safetensors"))
    assert any(not torch.equal(a[k], c[k]) for k in a)
    # refused, naming the problem
    bad = [(("sft.lr=0.02",), r"its sft.lr is 0.01, this run's 0.02"),
           (("sft.epochs=4",), r"its sft.epochs is 3, this run's 4"),
           (("sft.branch_epoch=7",), r"no checkpoint at the start of epoch 7 \(it has epochs \[1, 2, 3\]")]
    for more, match in bad:
        over = dict.fromkeys(["sft.branch_epoch=1"])
        args = [*extra, f"sft.branch_from={tmp_path / 'trunk'}", *over, *more]
        with pytest.raises(SFTError, match=match):
            train(sft_cfg(files, tmp_path / "bad", *args))
    with pytest.raises(SFTError, match="sft.branch_epoch"):
        SFTConfig.from_cfg({"branch_from": str(tmp_path / "trunk")})
    with pytest.raises(SFTError, match="no checkpoints/ folder"):
        train(sft_cfg(files, tmp_path / "bad2", f"sft.branch_from={tmp_path}", "sft.branch_epoch=1"))


def test_notes_from_planted_answers(files, tiny, monkeypatch):
    """A planted failing answer yields its waypoint index and type; an unparseable one its reason."""
    from lmpolicy import generation as models
    from lmpolicy.answer_scoring import Scorer
    from lmpolicy.generation import Completion

    prompts = PromptBuilder({"template": files["template"]})
    demos = load_demos(files["data"], prompts)
    planted = [
        "x,y,phi\n3.2,2.0,0\n6.2,2.0,0\n",      # the demonstration: feasible
        "x,y,phi\n3.2,0.5,0\n6.2,2.0,0\n",      # row 1 inside the first wall's lower block
        "x,y,phi\n3.2,2.0,0\n",                 # one row of two
        "x,y,phi\n3.2,2.0,0\n6.2,2.0,0\n20,2,0\n",  # three rows
    ]

    def fake(loaded, msgs, gen, n, expected_rows=None, progress=False, engine=None):
        return [[Completion(text=planted[i], n_tokens=5, finished=True)] for i in range(len(msgs))]

    monkeypatch.setattr(models, "generate_detailed", fake)
    scorer = Scorer(prompts=prompts)
    out = refresh_notes(tiny, prompts, scorer, demos, [None] * 4, [0, 1, 2, 3], {})
    assert out.notes[0] == prompts.failure_note({"feasible": True})
    assert "waypoint 1" in out.notes[1] and "collision" in out.notes[1]
    assert out.records[1]["first_fail_waypoint"] == 1
    assert "wrong_row_count" in out.notes[2] and "wrong_row_count" in out.notes[3]
    assert out.stats["parse_pct"] == 50.0 and out.stats["success_pct"] == 25.0
    assert out.stats["mix"]["unparsed"] == 2 and out.stats["mix"]["feasible"] == 1
    # the note lands in the next prompt
    assert out.notes[1] in prompts.render(demos[1].scene, out.notes[1])
    # sft.notes_feasible=false: notes only on failure; the solved prompt goes back to no note
    only = refresh_notes(tiny, prompts, scorer, demos, out.notes, [0, 1, 2, 3], {}, feasible_note=False)
    assert only.notes[0] is None and only.notes[1:] == out.notes[1:]
    assert only.records[0]["note"] is None and only.records[0]["feasible"]


def test_adapter_loads_in_eval_and_changes_answers(files, tmp_path, capsys):
    """...and eval scores it with the prompt it was trained with (its card) unless told
    otherwise, with a warning for what the run overrides."""
    from lmpolicy.adapter_card import read_card
    from narrowpass.commands.eval import cmd_eval

    result = train(sft_cfg(files, tmp_path / "run", "sft.epochs=3", "sft.lr=0.05"))
    tiny_cfg = OmegaConf.to_container(OmegaConf.load(conf_dir() / "model" / "tiny.yaml"))
    prompts = PromptBuilder({"template": files["template"]})
    msgs = [prompts.messages(_scene_obj(files))]
    gen = {"max_new_tokens": 12}
    base = generate(load_model(tiny_cfg), msgs, gen)
    tuned = generate(load_model({**tiny_cfg, "adapter": str(result.adapter)}), msgs, gen)
    assert base != tuned
    cmd_eval(["policy=llm", "model=tiny", f"model.adapter={result.adapter}",
              f"prompt.template={files['template']}", "prompt.system=null",
              f"scenes={files['data']}", f"out={tmp_path / 'eval'}", "generation.max_new_tokens=24"])
    lines = (tmp_path / "eval" / "llm+adapter" / "scenes.jsonl").read_text().splitlines()
    assert len(lines) == 4
    card = read_card(result.adapter)
    assert card["trained_by"] == "sft" and card["prompt"]["template"] == files["template"]
    assert card["model"]["source"] == "tiny" and card["precision"]["base_dtype"] == "float32"
    assert "warning" not in capsys.readouterr().err
    # no prompt and no model on the command line: the card's (the same answers as above)
    cmd_eval(["policy=llm", f"model.adapter={result.adapter}", f"scenes={files['data']}",
              f"out={tmp_path / 'card'}", "generation.max_new_tokens=24"])
    def answers(folder):
        return [json.loads(line)["answer"] for line in (folder / "llm+adapter" / "scenes.jsonl").read_text().splitlines()]

    assert answers(tmp_path / "card") == answers(tmp_path / "eval")
    assert "warning" not in capsys.readouterr().err
    cmd_eval(["policy=llm", "model=tiny", f"model.adapter={result.adapter}", "prompt=compact",
              f"scenes={files['data']}", f"out={tmp_path / 'other'}", "generation.max_new_tokens=4"])
    err = capsys.readouterr().err
    assert "warning: model.adapter=" in err and "was trained with prompt settings" in err


def test_eval_scores_an_fp32_adapter_in_fp32_where_bf16_is_fast(files, tmp_path, capsys, monkeypatch):
    """model.dtype=auto follows the card's fp32 base on a bf16 machine (the card's numbers
    reproduce: the shipped adapter scores 12 vs 11 of 100 in bf16 there); an explicit dtype
    still wins, with the mismatch warning."""
    from narrowpass.commands.eval import cmd_eval

    result = train(sft_cfg(files, tmp_path / "run", "sft.max_steps=1"))
    from lmpolicy import precision

    monkeypatch.setenv("NARROWPASS_CPU_BF16", "1")  # as on an AMX / AVX512-BF16 CPU
    precision.cpu_bf16.cache_clear()

    def run(out, *extra):
        cmd_eval(["policy=llm", f"model.adapter={result.adapter}", f"scenes={files['data']}",
                  f"out={tmp_path / out}", "generation.max_new_tokens=4", "eval.limit=1", *extra])
        config = json.loads((tmp_path / out / "llm+adapter" / "config.json").read_text())
        return config["precision"]["model_dtype"], capsys.readouterr().err

    dtype, err = run("auto")
    assert dtype == "float32" and "trained on a" not in err
    dtype, err = run("bf16", "model.dtype=bfloat16")
    assert dtype == "bfloat16" and "was trained on a float32 base" in err


def _scene_obj(files):
    from geomjax.scene import parse_scene

    return parse_scene(sft_scene(0))


def test_bf16_and_checkpointing_smoke_and_max_steps(files, tmp_path):
    result = train(sft_cfg(files, tmp_path / "run", "sft.mixed_precision=bf16",
                        "sft.gradient_checkpointing=true", "sft.max_steps=3"))
    assert result.finished and result.step == 3
    assert result.summary["mixed_precision"] == "bf16"
    assert (result.adapter / "adapter_model.safetensors").is_file()


def test_bf16_base_keeps_fp32_lora_and_notes_skip_cpu_autocast(files, tmp_path, monkeypatch):
    """sft.base_dtype=bfloat16 (the sft=cpu preset): the frozen base is stored in bf16 and
    stays bitwise unchanged, the LoRA weights are float32 and learn; on the CPU the note
    refresh generates outside the training autocast (notes_autocast=auto), and inside it
    when told (true)."""
    from trainer import sft as sft_mod

    seen = []
    real = sft_mod.refresh_notes

    def spy(*args, autocast=None, **kwargs):
        seen.append(autocast is not None)
        return real(*args, autocast=autocast, **kwargs)

    monkeypatch.setattr(sft_mod, "refresh_notes", spy)
    extra = ("sft.base_dtype=bfloat16", "sft.mixed_precision=bf16", "sft.epochs=2",
             "sft.failure_notes=true", "sft.notes_max_prompts=1")
    cfg = sft_cfg(files, tmp_path / "run", *extra)
    base = load_model({**cfg["model"], "dtype": "bfloat16"})
    before = {k: v.clone() for k, v in base.model.state_dict().items()}
    result = train(cfg, loaded=base)
    assert result.finished and seen == [False]
    for name, value in base.model.state_dict().items():
        if "lora_" in name:
            assert value.dtype == torch.float32, name
        else:
            assert value.dtype == torch.bfloat16 and torch.equal(value, before[name.replace("base_layer.", "")]), name
    from lmpolicy import loading as models

    dtypes = []
    real_load = models.load_model

    def load_spy(model_cfg):
        dtypes.append(model_cfg.dtype)
        return real_load(model_cfg)

    monkeypatch.setattr(models, "load_model", load_spy)
    train(sft_cfg(files, tmp_path / "run2", *extra, "sft.notes_autocast=true"))
    assert seen == [False, True] and dtypes == ["bfloat16"]
    with pytest.raises(SFTError, match="sft.base_dtype"):
        SFTConfig.from_cfg({"base_dtype": "int8"})
    with pytest.raises(SFTError, match="sft.notes_autocast"):
        SFTConfig.from_cfg({"notes_autocast": "maybe"})


def test_notes_every_refreshes_after_every_nth_epoch(files, tmp_path, monkeypatch):
    """sft.notes_every=2 over 5 epochs: notes after epochs 1 and 3 (never after the last
    without notes_final); the default refreshes after epochs 0-3."""
    from trainer import sft as sft_mod

    real = sft_mod.refresh_notes
    for every, expected in ((2, [1, 3]), (1, [0, 1, 2, 3])):
        calls = []

        def spy(*args, calls=calls, **kwargs):
            calls.append(1)
            return real(*args, **kwargs)

        monkeypatch.setattr(sft_mod, "refresh_notes", spy)
        out = tmp_path / f"every{every}"
        result = train(sft_cfg(files, out, "sft.epochs=5", "sft.failure_notes=true", "sft.notes_max_prompts=1",
                            f"sft.notes_every={every}"))
        stats = json.loads((out / "notes" / "stats.json").read_text())
        assert result.finished and len(calls) == len(expected)
        assert [s["epoch"] for s in stats] == expected
    with pytest.raises(SFTError, match="sft.notes_every=0: must be >= 1"):
        SFTConfig.from_cfg({"notes_every": 0})


def test_cli_needs_data_and_rejects_bad_settings(files, tmp_path):
    from narrowpass.cli import main

    assert main(["sft", f"out={tmp_path}"]) == 2
    assert main(["sft", f"data={files['data']}", f"out={tmp_path}", "sft.schedule=wavy"]) == 2
    assert main(["sft", f"data={files['data']}", f"out={tmp_path}", "sft.failure_notes=yes"]) == 2


def test_notes_dropout_drops_a_seeded_share_of_the_notes_each_epoch(files, tmp_path):
    from trainer.sft import epoch_notes

    notes = [f"note {i}" if i % 3 else None for i in range(3000)]
    kept = [epoch_notes(notes, 0, e, 0.5) for e in range(2)]
    shown = [sum(n is not None for n in k) for k in kept]
    assert all(900 < s < 1100 for s in shown)  # 2000 notes, about half dropped
    assert all(k[i] is None for k in kept for i in range(0, 3000, 3))  # no note appears from nothing
    assert kept[0] != kept[1] and kept[0] == epoch_notes(notes, 0, 0, 0.5)  # per epoch, seeded
    assert epoch_notes(notes, 0, 0, 0.0) == notes
    result = train(sft_cfg(files, tmp_path / "drop", "sft.epochs=3", "sft.failure_notes=true",
                        "sft.notes_dropout=0.5"))
    assert result.finished
    with pytest.raises(SFTError, match="sft.notes_dropout=1.0: must be in"):
        SFTConfig.from_cfg({"notes_dropout": 1.0})


def test_notes_pair_trains_each_noted_example_beside_its_note_free_copy(files, tmp_path):
    """sft.notes_pair: the noted copy joins its note-free example's micro-batch, so an epoch
    with notes trains more sequences in exactly plain SFT's optimizer steps."""
    from trainer.sft import paired_batch
    from trainer.sft_data import Example

    plain_ex = [Example(i, [1, 2], [3 + i]) for i in range(4)]
    noted = {2: Example(2, [9, 1, 2], [5])}
    assert paired_batch([3, 2, 0], plain_ex, noted) == [plain_ex[3], plain_ex[2], noted[2], plain_ex[0]]
    assert paired_batch([1], plain_ex, {}) == [plain_ex[1]]

    extra = ("sft.epochs=2", "sft.failure_notes=true", "sft.notes_max_prompts=2")
    ref = train(sft_cfg(files, tmp_path / "ref", *extra))
    run = train(sft_cfg(files, tmp_path / "pair", *extra, "sft.notes_pair=true"))
    assert run.finished and run.step == ref.step  # the same optimizer steps
    stats = json.loads((tmp_path / "pair" / "notes" / "stats.json").read_text())
    assert stats and stats[0]["epoch"] == 0

    def tokens_by_epoch(path):
        lines = (path / "log.csv").read_text().splitlines()
        cols = lines[0].split(",")
        rows = [dict(zip(cols, r.split(","), strict=True)) for r in lines[1:]]
        out: dict[int, int] = {}
        for r in rows:
            out[int(float(r["epoch"]))] = out.get(int(float(r["epoch"])), 0) + int(float(r["tokens"]))
        return out

    pair, ref_tokens = tokens_by_epoch(tmp_path / "pair"), tokens_by_epoch(tmp_path / "ref")
    assert pair[0] == ref_tokens[0]  # no notes yet: the same sequences
    # epoch 1: every sequence of epoch 0 again (note-free) plus the noted copies of the 2 refreshed prompts
    assert pair[1] > pair[0]
    with pytest.raises(SFTError, match="sft.notes_pair=True: pairs keep every note"):
        SFTConfig.from_cfg({"notes_pair": True, "notes_dropout": 0.5})
