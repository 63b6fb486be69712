"""The chat format: prompt token ids, the training text, stop tokens and the token budget per answer row."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from lmpolicy.model_config import GenerationConfig

# A row the model may plausibly write (two-digit x, negative values, 3 decimals): the
# token budget per row is measured on it with the actual tokenizer.
_TYPICAL_ROW = "-12.345,-12.345,-3.142\n"
def chat_text(tokenizer: Any, messages: Sequence[Mapping[str, str]], prefill: str | None = None) -> str:
    """The prompt string the model continues: chat template + assistant header (+ prefill)."""
    text = tokenizer.apply_chat_template(list(messages), tokenize=False, add_generation_prompt=True)
    return text + (prefill or "")


def prompt_ids(tokenizer: Any, messages: Sequence[Mapping[str, str]], prefill: str | None = None) -> list[int]:
    """Token ids of :func:`chat_text` (the template already holds the special tokens)."""
    return tokenizer(chat_text(tokenizer, messages, prefill), add_special_tokens=False).input_ids


def end_of_turn(tokenizer: Any) -> str:
    """The text that closes an assistant turn in this chat template (e.g. ``<|im_end|>\\n``)."""
    probe = "\x00PROBE\x00"
    msgs = [{"role": "user", "content": "u"}, {"role": "assistant", "content": probe}]
    text = tokenizer.apply_chat_template(msgs, tokenize=False)
    return text[text.index(probe) + len(probe):]


def training_text(tokenizer: Any, messages: Sequence[Mapping[str, str]], completion: str) -> tuple[str, str]:
    """(prompt, prompt + completion + end of turn): the second extends the first exactly.

    SFT masks the loss to the tokens after the prompt; building both from the generation
    prompt guarantees the model is trained on the very prefix it will be asked with.
    """
    prompt = chat_text(tokenizer, messages)
    return prompt, prompt + completion + end_of_turn(tokenizer)


def stop_token_ids(tokenizer: Any) -> list[int]:
    """Token ids that end a turn: eos and the chat template's end-of-turn marker(s)."""
    ids: list[int] = []
    if tokenizer.eos_token_id is not None:
        ids.append(int(tokenizer.eos_token_id))
    vocab = tokenizer.get_vocab()
    for tok in ("<|im_end|>", "<|eot_id|>", "<|end_of_text|>", "<|endoftext|>"):
        tid = vocab.get(tok)
        if tid is not None and int(tid) not in ids:
            ids.append(int(tid))
    return ids


# ------------------------------------------------------------------------------------
# generation


def tokens_per_row(tokenizer: Any, row: str = _TYPICAL_ROW) -> int:
    """Tokens of one long-ish answer row under this tokenizer (one token per digit for SmolLM2)."""
    return len(tokenizer(row, add_special_tokens=False).input_ids)


def max_new_tokens_for(tokenizer: Any, rows: int, gen_cfg: Mapping[str, Any] | None = None) -> int:
    """Token budget for an answer of ``rows`` rows: header + rows x per-row + margin.

    ``generation.max_new_tokens`` as an integer wins; ``auto`` measures the tokenizer.
    """
    gen_cfg = GenerationConfig.from_cfg(gen_cfg)
    fixed = gen_cfg.max_new_tokens
    if str(fixed) != "auto":
        return int(fixed)
    per_row = gen_cfg.tokens_per_row or tokens_per_row(tokenizer)
    header = len(tokenizer("x,y,phi\n", add_special_tokens=False).input_ids)
    margin = gen_cfg.margin_tokens
    return header + int(rows) * int(per_row) + margin


