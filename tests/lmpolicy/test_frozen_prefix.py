"""LoRA on the top layers with the frozen layers cached (lmpolicy/frozen_prefix.py), the
completion-only logits of SFT's loss, and sft.init_adapter: each against the plain path."""

from __future__ import annotations

import json

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf
from support import sft_cfg

from geomjax.config import conf_dir
from lmpolicy.frozen_prefix import FrozenPrefix, top_layer_indices
from lmpolicy.loading import load_model
from lmpolicy.lora import add_lora
from trainer.sft import batch_nll, load_init_adapter, train
from trainer.sft_config import SFTConfig, SFTError
from trainer.sft_data import Example, collate, completion_loss_sum

torch.set_num_threads(1)


def _tiny(layers: int = 4):
    cfg = OmegaConf.to_container(OmegaConf.load(conf_dir() / "model" / "tiny.yaml"))
    return load_model({**cfg, "num_layers": layers})


@pytest.fixture(scope="module")
def top2():
    """A 4-layer tiny Llama with LoRA (non-zero B) on layers 2 and 3 only."""
    model = add_lora(_tiny(4).model, SFTConfig(lora_r=4, lora_alpha=8, lora_dropout=0.0, lora_layers=2))
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "lora_B" in name:
                p.copy_(torch.randn(p.shape, generator=gen) * 0.1)
    model.train()
    return model


def _grads(model, loss):
    model.zero_grad(set_to_none=True)
    loss.backward()
    return {n: p.grad.clone() for n, p in model.named_parameters() if p.requires_grad}


def test_lora_sits_on_the_last_layers_only(top2):
    names = [n for n, p in top2.named_parameters() if p.requires_grad]
    assert names and all(".layers.2." in n or ".layers.3." in n for n in names)
    assert top_layer_indices(top2, 2) == [2, 3] and top_layer_indices(top2, 9) == [0, 1, 2, 3]
    assert top_layer_indices(top2, None) is None


lengths = st.lists(st.tuples(st.integers(1, 12), st.integers(1, 8)), min_size=1, max_size=3)


@settings(max_examples=12, deadline=None)
@given(shape=lengths, seed=st.integers(0, 1000))
def test_cached_prefix_and_kept_logits_equal_the_full_forward(top2, shape, seed):
    """Loss and LoRA gradients: cached frozen layers + logits from the last prompt position
    on, against a full forward with every position's logits (right padding included)."""
    gen = torch.Generator().manual_seed(seed)
    batch = [Example(i, torch.randint(3, 400, (p,), generator=gen).tolist(),
                     torch.randint(3, 400, (c,), generator=gen).tolist()) for i, (p, c) in enumerate(shape)]
    inputs = collate(batch, 0)
    full_logits = top2(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"]).logits
    reference, _ = completion_loss_sum(full_logits, inputs["labels"])
    g_ref = _grads(top2, reference)
    kept = batch_nll(top2, batch, 0, "cpu")
    g_kept = _grads(top2, kept)
    cached = batch_nll(top2, batch, 0, "cpu", prefix=FrozenPrefix(top2, 2))
    g_cached = _grads(top2, cached)
    assert float(kept.detach()) == pytest.approx(float(reference.detach()), rel=1e-5, abs=1e-5)
    assert float(cached.detach()) == pytest.approx(float(reference.detach()), rel=1e-5, abs=1e-5)
    for name in g_ref:  # float32 noise only: other matmul shapes, same sums
        atol = 1e-4 * float(g_ref[name].abs().max()) + 1e-7
        torch.testing.assert_close(g_kept[name], g_ref[name], rtol=1e-4, atol=atol)
        torch.testing.assert_close(g_cached[name], g_ref[name], rtol=1e-4, atol=atol)
    # the model is whole again afterwards
    assert len(top2.get_base_model().model.layers) == 4


def test_cache_forgets_old_prompts_and_computes_new_ones_once(top2):
    prefix = FrozenPrefix(top2, 2)
    a, b = [5, 6, 7, 8], [9, 10, 11]
    prefix.prepare([a, b])
    assert prefix.computed == 2
    prefix.prepare([a, b])
    assert prefix.computed == 2          # cached
    prefix.prepare([a, [9, 10, 12]])     # a note changed one prompt
    assert prefix.computed == 3 and len(prefix._cache) == 2


def test_training_with_the_cache_equals_training_without(sft_files, tmp_path):
    from safetensors.torch import load_file

    extra = ("sft.lora_layers=1", "sft.lora_dropout=0.0", "sft.epochs=2")
    with_cache = train(sft_cfg(sft_files, tmp_path / "a", *extra))
    without = train(sft_cfg(sft_files, tmp_path / "b", *extra, "sft.frozen_cache=false"))
    a = load_file(str(with_cache.adapter / "adapter_model.safetensors"))
    b = load_file(str(without.adapter / "adapter_model.safetensors"))
    assert a.keys() == b.keys() and all(".layers.1." in k for k in a)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-6)
    assert any(not torch.equal(v, torch.zeros_like(v)) for k, v in a.items() if "lora_B" in k)


def test_init_adapter_starts_from_its_weights_and_notes_come_first(sft_files, tmp_path):
    from safetensors.torch import load_file

    plain = train(sft_cfg(sft_files, tmp_path / "plain", "sft.epochs=1"))
    saved = load_file(str(plain.adapter / "adapter_model.safetensors"))
    fresh = add_lora(_tiny(2).model, SFTConfig(lora_r=4, lora_alpha=8, init_adapter=str(plain.adapter)))
    load_init_adapter(fresh, SFTConfig(lora_r=4, lora_alpha=8, init_adapter=str(plain.adapter)))
    state = {k.replace(".default", ""): v for k, v in fresh.state_dict().items() if "lora_" in k}
    assert state.keys() == saved.keys()
    for key in saved:
        assert torch.equal(state[key], saved[key]), key

    fd = train(sft_cfg(sft_files, tmp_path / "fd", "sft.epochs=1", "sft.failure_notes=true",
                    f"sft.init_adapter={plain.adapter}"))
    assert fd.finished
    assert (tmp_path / "fd" / "notes" / "initial.jsonl").is_file()
    stats = json.loads((tmp_path / "fd" / "notes" / "stats.json").read_text())
    assert stats[0]["epoch"] == -1 and stats[0]["step"] == 0

    with pytest.raises(SFTError, match="its r is 4, this run's is 8"):
        train(sft_cfg(sft_files, tmp_path / "bad", "sft.lora_r=8", f"sft.init_adapter={plain.adapter}"))
    with pytest.raises(SFTError, match="not a LoRA adapter folder"):
        train(sft_cfg(sft_files, tmp_path / "bad2", f"sft.init_adapter={tmp_path}"))


def test_a_saved_cache_loads_the_same_states_and_refuses_another_layer(top2, tmp_path):
    seqs = [[5, 9, 2, 7], [3, 3, 8], [1, 2, 3, 4, 5, 6]]
    prefix = FrozenPrefix(top2, 2)
    prefix.prepare(seqs)
    path = tmp_path / "cache.safetensors"
    prefix.save(path)
    again = FrozenPrefix(top2, 2)
    assert again.load(path) == 3 and again.computed == 0
    assert torch.equal(again.embeds(seqs), prefix.embeds(seqs)) and again.computed == 0  # nothing recomputed
    assert FrozenPrefix(top2, 1).load(path) == 0  # states entering another layer: not these
    assert FrozenPrefix(top2, 2).load(tmp_path / "missing.safetensors") == 0


def test_a_branch_reuses_the_trunks_frozen_states_and_ends_bit_for_bit(sft_files, tmp_path, capsys):
    from safetensors.torch import load_file

    extra = ("sft.epochs=2", "sft.checkpoint_keep=3", "sft.lora_layers=1", "sft.frozen_cache=true")
    trunk = train(sft_cfg(sft_files, tmp_path / "trunk", *extra, "sft.save_frozen_cache=true"))
    assert (tmp_path / "trunk" / "frozen_cache.safetensors").is_file()
    capsys.readouterr()
    branch = train(sft_cfg(sft_files, tmp_path / "branch", *extra, f"sft.branch_from={tmp_path / 'trunk'}",
                        "sft.branch_epoch=1"))
    assert "frozen-layer states reused" in capsys.readouterr().out
    a = load_file(str(trunk.adapter / "adapter_model.safetensors"))
    b = load_file(str(branch.adapter / "adapter_model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)
