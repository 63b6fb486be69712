"""SFT examples: demonstrations -> (prompt ids, completion ids, labels), and batching.

A training sequence is ``ChatTemplate(prompt(scene, note), demonstration)`` (docs/design.md#prompt-and-failure-notes).
The prompt's ids are tokenized *alone*, from exactly the text generation
sees (:func:`lmpolicy.chat.chat_text`), and the completion (the demonstration CSV from
its header ``x,y,phi`` to the end-of-turn marker) is tokenized alone and appended, so no
token is merged across the boundary and the model is trained on the very prefix it will
be asked with. Labels are -100 on every prompt token and on padding.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from geomjax.errors import UserError
from geomjax.scene import Scene, parse_scene
from lmpolicy.chat import chat_text, end_of_turn

IGNORE = -100


class SFTDataError(UserError):
    """A training file or example is unusable; the message names the file or example."""


@dataclass(frozen=True)
class Demo:
    """One demonstration: its scene and the answer text the model must write."""

    scene: Scene
    answer: str

    @property
    def id(self) -> str:
        return self.scene.id


@dataclass(frozen=True)
class Example:
    """One tokenized training sequence (no padding)."""

    index: int
    prompt_ids: list[int]
    completion_ids: list[int]

    @property
    def input_ids(self) -> list[int]:
        return self.prompt_ids + self.completion_ids

    @property
    def labels(self) -> list[int]:
        return [IGNORE] * len(self.prompt_ids) + list(self.completion_ids)

    def __len__(self) -> int:
        return len(self.prompt_ids) + len(self.completion_ids)


def load_demos(path: str | Path, prompts: Any, limit: int | None = None) -> list[Demo]:
    """Demonstrations of a demos JSONL (records ``{"scene": ..., "waypoints": [...]}``)."""
    path = Path(path)
    if not path.is_file():
        raise SFTDataError(f"data={path}: no such file")
    demos: list[Demo] = []
    with path.open() as handle:
        for lineno, line in enumerate(handle, 1):
            if limit is not None and len(demos) >= limit:
                break
            if not line.strip():
                continue
            where = f"{path}:{lineno}"
            try:
                record = json.loads(line)
            except json.JSONDecodeError as err:
                raise SFTDataError(f"{where}: not JSON ({err.msg})") from None
            if not isinstance(record, dict) or "scene" not in record or not record.get("waypoints"):
                raise SFTDataError(f"{where}: expected a demos record with 'scene' and 'waypoints'")
            scene = parse_scene(record["scene"], where)
            rows = prompts.expected_rows(scene)
            if len(record["waypoints"]) != rows:
                raise SFTDataError(f"{where}: {len(record['waypoints'])} waypoints, the scene needs {rows}")
            demos.append(Demo(scene=scene, answer=prompts.answer(record["waypoints"])))
    if not demos:
        raise SFTDataError(f"data={path}: no demonstrations")
    return demos


def completion_text(tokenizer: Any, answer: str) -> str:
    """The supervised text: the answer CSV and the end-of-turn marker (trailing newline dropped).

    Generation stops at the end-of-turn token, so the newline the template writes after
    it is never generated and is not trained on.
    """
    return answer + end_of_turn(tokenizer).rstrip("\n")


def tokenize_example(tokenizer: Any, messages: Sequence[dict], answer: str, index: int = 0) -> Example:
    """Prompt ids exactly as generation sees them + the completion's ids, tokenized apart."""
    prompt = tokenizer(chat_text(tokenizer, messages), add_special_tokens=False).input_ids
    completion = tokenizer(completion_text(tokenizer, answer), add_special_tokens=False).input_ids
    return Example(index=index, prompt_ids=list(prompt), completion_ids=list(completion))


def build_examples(tokenizer: Any, prompts: Any, demos: Sequence[Demo], notes: Sequence[str | None],
                   max_length: int, on_truncate: str = "error") -> tuple[list[Example], list[int]]:
    """Tokenize every demo with its note; returns (examples, indices dropped as too long).

    A sequence longer than ``max_length`` would lose completion tokens: ``on_truncate=error``
    raises naming the example, ``drop`` leaves it out and reports its index.
    """
    examples, dropped = [], []
    for i, (demo, note) in enumerate(zip(demos, notes, strict=True)):
        ex = tokenize_example(tokenizer, prompts.messages(demo.scene, note), demo.answer, i)
        if len(ex) > max_length:
            if on_truncate == "drop":
                dropped.append(i)
                continue
            raise SFTDataError(
                f"example {i} ({demo.id}): {len(ex)} tokens ({len(ex.prompt_ids)} prompt + "
                f"{len(ex.completion_ids)} completion) > sft.max_length={max_length}: it would be "
                "truncated into the completion (raise sft.max_length, or sft.on_truncate=drop)")
        examples.append(ex)
    return examples, dropped


def collate(examples: Sequence[Example], pad_id: int) -> dict[str, torch.Tensor]:
    """Right-padded batch: input_ids, attention_mask, labels (-100 on prompt and padding)."""
    width = max(len(e) for e in examples)
    ids, mask, labels = [], [], []
    for e in examples:
        pad = width - len(e)
        ids.append(e.input_ids + [pad_id] * pad)
        mask.append([1] * len(e) + [0] * pad)
        labels.append(e.labels + [IGNORE] * pad)
    return {"input_ids": torch.tensor(ids), "attention_mask": torch.tensor(mask),
            "labels": torch.tensor(labels)}


def completion_loss_sum(logits: torch.Tensor, labels: torch.Tensor,
                        token_weights: torch.Tensor | None = None) -> tuple[torch.Tensor, int]:
    """Sum of next-token NLL over the labelled (completion) tokens, and their count.

    Token t is predicted from the logits at t - 1; labels -100 contribute nothing.
    ``token_weights`` (one weight per vocabulary id, see :func:`structure_weights`) scales
    each labelled token's NLL by the weight of the labelled token *before* it (1 for the
    first completion token): a table that marks line breaks thus weighs the token that
    follows each break, where the model decides between another row and the end of the
    turn. The count stays the token count.
    """
    shift_logits = logits[:, :-1, :].float()
    shift_labels = labels[:, 1:]
    per_token = torch.nn.functional.cross_entropy(
        shift_logits.reshape(-1, shift_logits.size(-1)), shift_labels.reshape(-1),
        ignore_index=IGNORE, reduction="none")
    flat = shift_labels.reshape(-1)
    if token_weights is not None:
        previous = labels[:, :-1].reshape(-1)  # the token each label follows (IGNORE: prompt)
        table = token_weights.to(per_token.device, per_token.dtype)
        weights = torch.where(previous == IGNORE, torch.ones_like(per_token),
                              table[previous.clamp(min=0)])
        per_token = per_token * torch.where(flat == IGNORE, torch.zeros_like(weights), weights)
    return per_token.sum(), int((shift_labels != IGNORE).sum())


def structure_weights(tokenizer, weight: float) -> torch.Tensor | None:
    """Per-vocabulary weights: ``weight`` on tokens that hold a line break, else 1.

    The row count is what a small model gets wrong (it writes the rows' shape but not how
    many). The choice is made by the token right after each row's line break: the first
    digit of another row, or the end of turn. :func:`completion_loss_sum` applies this
    table to the token *after* a marked one, so both sides of that choice weigh the same
    (weighting the end-of-turn token alone would teach only "stop", and the line breaks
    themselves are never in doubt). None for weight 1 (the plain loss).
    """
    if weight == 1.0:
        return None
    from lmpolicy.generation import newline_tables

    counts, _, _ = newline_tables(tokenizer)
    table = torch.ones(len(counts), dtype=torch.float32)
    table[counts > 0] = float(weight)
    return table


__all__ = ["IGNORE", "Demo", "Example", "SFTDataError", "build_examples", "collate",
           "completion_loss_sum", "completion_text", "load_demos", "structure_weights",
           "tokenize_example"]
