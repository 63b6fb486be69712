"""Train only the top of a decoder: LoRA on the last N layers, the frozen layers below cached.

With LoRA on the last N of L decoder layers (``sft.lora_layers``), the L - N layers below
carry no trainable weight, so what they compute for a training sequence is the same at every
step of every epoch. Two savings follow, both exact:

* backward stops at the first adapted layer (nothing below it needs a gradient);
* the hidden states entering that layer are computed once per sequence (one no-grad forward
  through the frozen layers) and reused; a training step runs the N adapted layers, the
  final norm and the LM head only.

On a 2-core CPU without fast bf16 this is what makes LoRA SFT of SmolLM2-135M fit a demo:
conf/sft/cpu.yaml and the README ("Training: LoRA SFT") hold the measured step times.

The cache is keyed by the sequence's token ids, so a failure-driven epoch whose note changed
a prompt gets a fresh entry, and the layers are swapped in and out of the model around each
call (never left swapped: a ``finally`` restores them). It needs a Llama-style model
(``model.model.layers`` / ``.norm``, ``inputs_embeds`` and ``logits_to_keep`` in forward);
:func:`supports` says whether a model has that shape.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch


def decoder_of(model: Any) -> Any:
    """The inner decoder (``LlamaModel``) of a causal LM, a peft wrapper of one, or None."""
    inner = model
    if hasattr(inner, "get_base_model"):  # peft
        inner = inner.get_base_model()
    inner = getattr(inner, "model", None)
    if inner is None or not hasattr(inner, "layers") or not hasattr(inner, "norm"):
        return None
    return inner


def supports(model: Any) -> bool:
    return decoder_of(model) is not None


def num_layers(model: Any) -> int:
    inner = decoder_of(model)
    if inner is None:
        raise ValueError("not a decoder with .model.layers (Llama-style)")
    return len(inner.layers)


def top_layer_indices(model: Any, n: int | None) -> list[int] | None:
    """Indices of the last ``n`` decoder layers (None: every layer, no restriction)."""
    if n is None:
        return None
    total = num_layers(model)
    n = min(int(n), total)
    return list(range(total - n, total))


@contextmanager
def _layers(inner: Any, layers: Sequence[Any], norm: Any = None) -> Iterator[None]:
    """Run ``inner`` with only ``layers`` (and ``norm`` in place of its own, if given)."""
    saved_layers, saved_norm = inner.layers, inner.norm
    inner.layers = torch.nn.ModuleList(list(layers))
    if norm is not None:
        inner.norm = norm
    try:
        yield
    finally:
        inner.layers = saved_layers
        inner.norm = saved_norm


class FrozenPrefix:
    """Cached hidden states at the input of decoder layer ``first`` (layers below: frozen)."""

    def __init__(self, model: Any, first: int, batch_size: int = 8) -> None:
        self.model = model
        self.inner = decoder_of(model)
        if self.inner is None:
            raise ValueError("the frozen-prefix cache needs a Llama-style decoder")
        self.first = int(first)
        self.batch_size = int(batch_size)
        self._cache: dict[tuple[int, ...], torch.Tensor] = {}
        self.computed = 0  # sequences pushed through the frozen layers (for the log)

    def _compute(self, seqs: Sequence[tuple[int, ...]]) -> None:
        device = next(self.model.parameters()).device
        below = list(self.inner.layers)[: self.first]
        for i in range(0, len(seqs), self.batch_size):
            chunk = seqs[i:i + self.batch_size]
            width = max(len(s) for s in chunk)
            ids = torch.zeros(len(chunk), width, dtype=torch.long)
            mask = torch.zeros(len(chunk), width, dtype=torch.long)
            for j, s in enumerate(chunk):
                ids[j, :len(s)] = torch.tensor(s)
                mask[j, :len(s)] = 1
            with torch.no_grad(), _layers(self.inner, below, torch.nn.Identity()):
                hidden = self.inner(input_ids=ids.to(device), attention_mask=mask.to(device),
                                    use_cache=False).last_hidden_state
            for j, s in enumerate(chunk):  # right padding: a row's first len(s) states are its own
                self._cache[s] = hidden[j, :len(s)].detach().clone()
            self.computed += len(chunk)

    def prepare(self, sequences: Sequence[Sequence[int]]) -> None:
        """Make sure every sequence is cached, and forget those no longer asked for."""
        wanted = _keys(sequences)
        keep = set(wanted)
        for key in [k for k in self._cache if k not in keep]:
            del self._cache[key]
        self._fill(wanted)

    def embeds(self, sequences: Sequence[Sequence[int]]) -> torch.Tensor:
        """Right-padded (B, T, H) hidden states entering layer ``first`` (zeros as padding)."""
        keys = _keys(sequences)
        self._fill(keys)
        width = max(len(k) for k in keys)
        first = self._cache[keys[0]]
        out = first.new_zeros(len(keys), width, first.shape[-1])
        for j, k in enumerate(keys):
            out[j, :len(k)] = self._cache[k]
        return out

    def _fill(self, keys: Sequence[tuple[int, ...]]) -> None:
        missing = list(dict.fromkeys(k for k in keys if k not in self._cache))
        if missing:
            self._compute(missing)

    def identity(self) -> dict[str, str]:
        """What the cached states depend on besides the token ids: model, dtype, layer."""
        config = getattr(self.model, "config", None)
        param = next(self.model.parameters())
        return {"model": str(getattr(config, "_name_or_path", "")), "dtype": str(param.dtype),
                "hidden": str(getattr(config, "hidden_size", "")), "first": str(self.first)}

    def save(self, path: str | Path) -> None:
        """Write the cache (safetensors; the token ids in the metadata) for a later run of the
        same model to :meth:`load` (a branch of this run: ``sft.branch_from``)."""
        from safetensors.torch import save_file

        keys = list(self._cache)
        tensors = {f"s{i}": self._cache[k].contiguous().cpu() for i, k in enumerate(keys)}
        save_file(tensors, str(path), metadata={**self.identity(), "keys": json.dumps([list(k) for k in keys])})

    def load(self, path: str | Path) -> int:
        """Cached states from :meth:`save`; 0 (nothing loaded) when the file is missing or
        was written for another model, dtype or layer. Returns how many were loaded."""
        from safetensors import safe_open

        path = Path(path)
        if not path.is_file():
            return 0
        device = next(self.model.parameters()).device
        with safe_open(str(path), framework="pt") as handle:
            meta = handle.metadata() or {}
            if any(meta.get(k) != v for k, v in self.identity().items()):
                return 0
            keys = json.loads(meta["keys"])
            for i, key in enumerate(keys):
                self._cache[tuple(int(t) for t in key)] = handle.get_tensor(f"s{i}").to(device)
        return len(keys)

    @contextmanager
    def top_only(self) -> Iterator[None]:
        """Inside: the model runs layers ``first..`` only (feed it :meth:`embeds`)."""
        with _layers(self.inner, list(self.inner.layers)[self.first:]):
            yield


def _keys(sequences: Sequence[Sequence[int]]) -> list[tuple[int, ...]]:
    return [tuple(int(t) for t in s) for s in sequences]


__all__ = ["FrozenPrefix", "decoder_of", "num_layers", "supports", "top_layer_indices"]
