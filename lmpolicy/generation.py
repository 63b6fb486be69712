"""Batched generation with the HF model or an engine: left padding, greedy or sampled,
stop at end of turn, completions in request order."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from lmpolicy.chat import chat_text, max_new_tokens_for, prompt_ids, stop_token_ids
from lmpolicy.loading import LoadedModel
from lmpolicy.model_config import GenerationConfig, ModelError


@dataclass(frozen=True)
class Completion:
    """One generated answer: ``text`` (the prefill included), new tokens, stopped at end of turn."""

    text: str
    n_tokens: int
    finished: bool


# ------------------------------------------------------------------------------------
# config groups (typed: geomjax.config.config_from_mapping)


def check_sampling(gen_cfg: GenerationConfig) -> bool:
    """Whether ``gen_cfg`` samples; a usable temperature and top_p when it does (both engines)."""
    sample = bool(gen_cfg.do_sample)
    if sample and (gen_cfg.temperature <= 0 or not 0 < gen_cfg.top_p <= 1):
        raise ModelError(f"generation: temperature={gen_cfg.temperature} must be > 0 and "
                         f"top_p={gen_cfg.top_p} in (0, 1] when do_sample=true")
    return sample


def _generation_config(tokenizer: Any, gen_cfg: Mapping[str, Any] | None, max_new: int) -> Any:
    from transformers import GenerationConfig as HFGenerationConfig

    gen_cfg = GenerationConfig.from_cfg(gen_cfg)
    sample = check_sampling(gen_cfg)
    temperature = gen_cfg.temperature
    top_p = gen_cfg.top_p
    common = dict(max_new_tokens=max_new, eos_token_id=stop_token_ids(tokenizer),
                  pad_token_id=tokenizer.pad_token_id, num_beams=1,
                  repetition_penalty=gen_cfg.repetition_penalty)
    if sample:
        return HFGenerationConfig(do_sample=True, temperature=temperature, top_p=top_p,
                                top_k=gen_cfg.top_k, **common)
    # Greedy: sampling knobs play no part (and setting them only draws warnings).
    return HFGenerationConfig(do_sample=False, **common)


class ExactRows:
    """A logits processor that makes an answer end after exactly its expected lines.

    Structured decoding for a known output length (``generation.exact_rows``): the answer
    must be the header plus ``rows`` lines, each ending in a newline. Until that many
    newlines have been written every special token (the end of turn included) is masked,
    as is any token that writes a blank line or more newlines than remain; once the last
    row's newline is out, only the end-of-turn token is left. It fixes the row count, not the row's
    content (a malformed row still fails the strict parser). Off by default: the Table-1
    Parse metric measures what the model itself writes.
    """

    def __init__(self, tokenizer: Any, rows: Sequence[int], prompt_width: int,
                 prefill: str = "") -> None:
        self.newlines, self.starts_nl, self.ends_nl = newline_tables(tokenizer)
        self.stops = stop_token_ids(tokenizer)
        # while rows are pending no special token may appear (a model that wants to end
        # early reaches for <|im_start|> as readily as for the end of turn)
        self.specials = sorted(set(self.stops) | {int(i) for i in getattr(tokenizer, "all_special_ids", [])})
        self.target = torch.tensor([int(r) + 1 for r in rows]) - prefill.count("\n")
        self.line_open = bool(prefill) and not prefill.endswith("\n")  # prefill ends mid-line
        self.width = int(prompt_width)

    def __call__(self, input_ids: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        dev = scores.device
        nl, ends = self.newlines.to(dev), self.ends_nl.to(dev)
        new = input_ids[:, self.width:].clamp(max=len(nl) - 1)
        if new.shape[1]:
            written = nl[new].sum(dim=1)
            at_line_start = ends[new[:, -1]]
        else:
            written = torch.zeros(len(input_ids), dtype=torch.long, device=dev)
            at_line_start = torch.full((len(input_ids),), not self.line_open, device=dev)
        left = (self.target.to(dev) - written)[:, None]  # newlines still to write
        vocab = scores.shape[1]
        per_token = torch.zeros(vocab, dtype=torch.long, device=dev)
        per_token[:min(vocab, len(nl))] = nl[:vocab]
        starts = torch.zeros(vocab, dtype=torch.bool, device=dev)
        starts[:min(vocab, len(nl))] = self.starts_nl.to(dev)[:vocab]
        too_many = (per_token[None, :] > left.clamp(min=0)) | (per_token[None, :] > 1)
        blank = at_line_start[:, None] & starts[None, :]  # a newline right after one: a blank line
        scores = scores.masked_fill(too_many | blank, float("-inf"))
        stops = torch.tensor(self.stops, device=scores.device)
        specials = torch.tensor([i for i in self.specials if i < vocab], device=scores.device)
        done = (left <= 0).squeeze(1)
        open_rows = (~done).nonzero().flatten()
        if len(open_rows) and len(specials):
            scores[open_rows[:, None], specials[None, :]] = float("-inf")
        if bool(done.any()):
            forced = torch.full_like(scores[done], float("-inf"))
            forced[:, stops[0]] = 0.0
            scores[done] = forced
        return scores


_NEWLINE_TABLES: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}


def newline_tables(tokenizer: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per vocabulary token: newlines it writes, whether it starts / ends with one (cached)."""
    key = id(tokenizer)
    if key not in _NEWLINE_TABLES:
        texts = tokenizer.batch_decode([[i] for i in range(len(tokenizer))], skip_special_tokens=False,
                                       clean_up_tokenization_spaces=False)
        _NEWLINE_TABLES[key] = (torch.tensor([t.count("\n") for t in texts], dtype=torch.long),
                                torch.tensor([t.startswith("\n") for t in texts]),
                                torch.tensor([t.endswith("\n") for t in texts]))
    return _NEWLINE_TABLES[key]


def generate_detailed(loaded: LoadedModel, prompts: Sequence[Sequence[Mapping[str, str]]],
                      gen_cfg: Mapping[str, Any] | None = None, n_samples: int = 1, *,
                      expected_rows: int | Sequence[int] | None = None,
                      prefill: str | None = None, progress: bool = False,
                      engine: Any = None) -> list[list[Completion]]:
    """Answer every prompt ``n_samples`` times; result[i][j] is sample j of prompt i.

    Prompts are sorted by length and cut into batches of ``generation.batch_size``
    sequences (each prompt's samples side by side) with left padding, so a batch holds
    little padding; results come back in request order. Sampling seeds torch's RNG with
    ``generation.seed`` and the batch index inside a forked RNG: the same call gives the
    same samples, and the caller's RNG state is untouched. ``expected_rows`` (one int or
    one per prompt) sizes ``max_new_tokens: auto``; ``prefill`` (default
    ``generation.prefill``) is appended after the assistant header and included in the text.
    ``engine``: a :class:`lmpolicy.engines.VLLMEngine` serving ``loaded``'s weights
    answers instead of ``generate`` (:func:`engine_generate`).
    """
    from tqdm import tqdm

    if n_samples < 1:
        raise ValueError(f"n_samples={n_samples}: must be >= 1")
    if not prompts:
        return []
    tok, model = loaded.tokenizer, loaded.model
    gen_cfg = GenerationConfig.from_cfg(gen_cfg)
    prefill = prefill if prefill is not None else (gen_cfg.prefill or "")
    if expected_rows is None:
        if str(gen_cfg.max_new_tokens) == "auto":
            raise ValueError("max_new_tokens=auto needs expected_rows (K x openings)")
        rows = [0] * len(prompts)
    elif isinstance(expected_rows, int):
        rows = [expected_rows] * len(prompts)
    else:
        rows = [int(r) for r in expected_rows]
        if len(rows) != len(prompts):
            raise ValueError(f"expected_rows has {len(rows)} entries for {len(prompts)} prompts")
    if engine is not None:
        return engine_generate(engine, tok, prompts, gen_cfg, n_samples, rows=rows,
                               prefill=prefill, fixed_budget=expected_rows is None)
    texts = [chat_text(tok, p, prefill) for p in prompts]
    ids = [tok(t, add_special_tokens=False).input_ids for t in texts]
    order = sorted(range(len(prompts)), key=lambda i: (len(ids[i]), i))
    per_batch = max(1, gen_cfg.batch_size // n_samples)
    seed = gen_cfg.seed
    stops = set(stop_token_ids(tok))
    results: list[list[Completion] | None] = [None] * len(prompts)
    chunks = [order[i:i + per_batch] for i in range(0, len(order), per_batch)]
    for b, chunk in enumerate(tqdm(chunks, desc="generate", unit="batch", disable=not progress)):
        max_new = max(max_new_tokens_for(tok, rows[i], gen_cfg) for i in chunk)
        gcfg = _generation_config(tok, gen_cfg, max_new)
        seqs = [ids[i] for i in chunk for _ in range(n_samples)]
        width = max(len(s) for s in seqs)
        pad = tok.pad_token_id
        input_ids = torch.tensor([[pad] * (width - len(s)) + s for s in seqs], device=loaded.device)
        attention = torch.tensor([[0] * (width - len(s)) + [1] * len(s) for s in seqs],
                                 device=loaded.device)
        devices = [loaded.device] if loaded.device.type == "cuda" else []
        extra = {}
        if gen_cfg.exact_rows and expected_rows is not None:
            from transformers import LogitsProcessorList

            extra["logits_processor"] = LogitsProcessorList([ExactRows(
                tok, [rows[i] for i in chunk for _ in range(n_samples)], width, prefill)])
        with torch.random.fork_rng(devices=devices), torch.inference_mode():
            torch.manual_seed(seed * 1_000_003 + b)
            out = model.generate(input_ids=input_ids, attention_mask=attention, generation_config=gcfg,
                                 **extra)
        new = out[:, width:].tolist()
        for row, i in enumerate(chunk):
            results[i] = [_completion(tok, new[row * n_samples + j], stops, prefill)
                          for j in range(n_samples)]
    return [r for r in results if r is not None]


def engine_generate(engine: Any, tok: Any, prompts: Sequence[Sequence[Mapping[str, str]]],
                    gen_cfg: GenerationConfig, n_samples: int, *, rows: Sequence[int], prefill: str,
                    fixed_budget: bool = False) -> list[list[Completion]]:
    """:func:`generate_detailed` on a vLLM engine: one call for every prompt.

    Greedy is temperature 0; sampling seeds prompt i by (``generation.seed``, i), so a
    prompt's samples do not depend on its batch mates. ``exact_rows`` becomes the engine's
    structured output (a regular expression of the header and exactly the expected rows).
    ``repetition_penalty`` is not passed on: 1 (off) is the only value the HF path and this
    one treat alike.
    """
    from lmpolicy.engines import exact_rows_regex
    from lmpolicy.sampling import task_seed

    if float(gen_cfg.repetition_penalty) != 1.0:
        raise ModelError(f"generation.repetition_penalty={gen_cfg.repetition_penalty}: "
                         "the vllm engine supports 1 (off) only; use engine=hf")
    ids = [prompt_ids(tok, p, prefill) for p in prompts]
    budgets = [max_new_tokens_for(tok, 0 if fixed_budget else r, gen_cfg) for r in rows]
    sample = check_sampling(gen_cfg)
    regexes = [exact_rows_regex(r, prefill) for r in rows] if gen_cfg.exact_rows and not fixed_budget else None
    stops = stop_token_ids(tok)
    out = engine.sample(ids, n_samples, max_tokens=budgets,
                        temperature=float(gen_cfg.temperature) if sample else 0.0,
                        top_p=float(gen_cfg.top_p) if sample else 1.0,
                        top_k=int(gen_cfg.top_k) if sample else 0,
                        seeds=[task_seed(int(gen_cfg.seed), i) for i in range(len(ids))] if sample else None,
                        stop_ids=stops, regexes=regexes)
    stop_set = set(stops)
    return [[_completion(tok, list(c.ids), stop_set, prefill) for c in group] for group in out]


def _completion(tok: Any, new_ids: list[int], stops: set[int], prefill: str) -> Completion:
    cut = next((k for k, t in enumerate(new_ids) if t in stops), None)
    body = new_ids if cut is None else new_ids[:cut]
    text = tok.decode(body, skip_special_tokens=False, clean_up_tokenization_spaces=False)
    return Completion(text=prefill + text, n_tokens=len(body), finished=cut is not None)


def generate(loaded: LoadedModel, prompts: Sequence[Sequence[Mapping[str, str]]],
             gen_cfg: Mapping[str, Any] | None = None, n_samples: int = 1, **kwargs: Any) -> list[list[str]]:
    """Texts of :func:`generate_detailed`: result[i][j] is sample j of prompt i."""
    return [[c.text for c in group]
            for group in generate_detailed(loaded, prompts, gen_cfg, n_samples, **kwargs)]
