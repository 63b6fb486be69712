"""Strict parser for the model's answer: CSV ``x,y,phi`` with exactly K x openings rows.

Model output is untrusted text. It is parsed with a regular grammar, never evaluated, and
the parser never raises: every input yields a :class:`ParseResult` that holds either the
waypoints or a typed reason. A parse failure scores reward 0, and the Parse metric counts
only strict successes, so the strict grammar *is* the output contract (docs/design.md#answer-format).
It is, exactly:

* the whole text may be surrounded by whitespace (a trailing newline is normal);
* lines end in ``\\n`` or ``\\r\\n`` (a lone ``\\r`` also ends a line);
* spaces and tabs around a line and around a field are ignored (they carry no meaning and
  ``1.0, 2.0, 0.5`` is unambiguous);
* the first line is exactly ``x,y,phi``;
* every following line is a row of exactly three comma-separated decimal numbers
  (``[+-]digits[.digits][e[+-]digits]``; no ``nan``, ``inf``, hex or ``1_000``), each finite
  as a float64;
* no blank line, no other text, and exactly ``expected_rows`` rows.

The tolerant mode (``tolerant=True``) additionally drops a Markdown code fence and any prose
before the header line or after the last row. It exists for diagnostics only (how often a
model was "nearly right") and is never used for the Parse metric.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

HEADER = "x,y,phi"
# Default cap on the answer's length: far above any honest answer (a row is ~25 chars),
# low enough that a runaway generation is rejected before any work is spent on it.
DEFAULT_MAX_CHARS = 20_000

_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_FENCE = re.compile(r"^\s*```")
_LINE_BREAK = re.compile(r"\r\n|\r|\n")
_WS = " \t"


class ParseReason(enum.StrEnum):
    """Why an answer was rejected (the string value is what reports and JSON carry)."""

    EMPTY = "empty"                        # nothing but whitespace (or not a string)
    TOO_LONG = "too_long"                  # more than max_chars characters
    MISSING_HEADER = "missing_header"      # first line is not exactly x,y,phi
    BAD_ROW = "bad_row"                    # a row of numbers with other than 3 fields
    NON_NUMERIC = "non_numeric"            # a field that is not a decimal number
    NON_FINITE = "non_finite"              # nan / inf, or a number that overflows float64
    EXTRA_TEXT = "extra_text"              # a blank line or a line that is not a CSV row
    WRONG_ROW_COUNT = "wrong_row_count"    # well-formed rows, but not expected_rows of them


@dataclass(frozen=True)
class ParseResult:
    """Outcome of parsing one answer: waypoints (n, 3) float64, or a reason and a detail."""

    ok: bool
    waypoints: np.ndarray | None = field(default=None, repr=False)
    reason: ParseReason | None = None
    detail: str = ""

    def __bool__(self) -> bool:
        return self.ok


def _fail(reason: ParseReason, detail: str) -> ParseResult:
    return ParseResult(ok=False, waypoints=None, reason=reason, detail=detail)


def _show(line: str, limit: int = 40) -> str:
    """A short, printable excerpt of an offending line for the detail message."""
    text = line if len(line) <= limit else line[:limit] + "..."
    return ascii(text)


def _parse_field(raw: str) -> float | ParseReason:
    token = raw.strip(_WS)
    if _NUMBER.fullmatch(token) is None:
        return ParseReason.NON_FINITE if _NON_FINITE.fullmatch(token) else ParseReason.NON_NUMERIC
    value = float(token)
    return value if math.isfinite(value) else ParseReason.NON_FINITE


def _row(line: str, lineno: int) -> tuple[float, float, float] | ParseResult:
    """Three finite floats, or the failure this line stands for."""
    if not line:
        return _fail(ParseReason.EXTRA_TEXT, f"line {lineno} is blank")
    fields = line.split(",")
    values = [_parse_field(f) for f in fields]
    numeric = all(isinstance(v, float) for v in values)
    if len(fields) != 3:
        if numeric:
            return _fail(ParseReason.BAD_ROW,
                         f"line {lineno} has {len(fields)} fields, expected 3: {_show(line)}")
        return _fail(ParseReason.EXTRA_TEXT, f"line {lineno} is not a CSV row: {_show(line)}")
    for col, (name, v) in enumerate(zip(("x", "y", "phi"), values, strict=True)):
        if isinstance(v, ParseReason):
            what = "not finite" if v is ParseReason.NON_FINITE else "not a number"
            return _fail(v, f"line {lineno} field {col + 1} ({name}) is {what}: "
                            f"{_show(fields[col].strip(_WS))}")
    return values[0], values[1], values[2]  # type: ignore[return-value]


def _lines(text: str) -> list[str]:
    return [line.strip(_WS) for line in _LINE_BREAK.split(text.strip())]


def _tolerant_lines(lines: list[str]) -> list[str]:
    """Drop code fences and the prose around the header line and the rows after it."""
    lines = [line for line in lines if not _FENCE.match(line)]
    headers = [i for i, line in enumerate(lines) if line.replace(" ", "").lower() == HEADER]
    if not headers:
        return lines
    body = [HEADER]
    for line in lines[headers[0] + 1:]:
        if isinstance(_row(line, 0), ParseResult):
            break
        body.append(line)
    return body


def parse_waypoints(text: object, expected_rows: int | None, *, tolerant: bool = False,
                    max_chars: int | None = DEFAULT_MAX_CHARS) -> ParseResult:
    """Parse an answer strictly (see the module docstring); never raises.

    ``expected_rows`` is K x len(openings) (``PromptBuilder.expected_rows``); ``None``
    accepts any positive number of rows (for demonstration files). ``max_chars=None``
    lifts the length cap. Checks run in a fixed order, so one answer has one reason:
    length, emptiness, header, each line top to bottom, then the row count.
    """
    try:
        return _parse(text, expected_rows, tolerant, max_chars)
    except Exception as err:  # the contract is "never raises": one bad answer must not stop a run
        return _fail(ParseReason.NON_NUMERIC, f"unparseable input ({type(err).__name__})")


def _parse(text: object, expected_rows: int | None, tolerant: bool,
           max_chars: int | None) -> ParseResult:
    if not isinstance(text, str):
        return _fail(ParseReason.EMPTY, f"expected a string, got {type(text).__name__}")
    if max_chars is not None and len(text) > max_chars:
        return _fail(ParseReason.TOO_LONG, f"{len(text)} characters > max_chars={max_chars}")
    if not text.strip():
        return _fail(ParseReason.EMPTY, "the answer is empty")
    lines = _lines(text)
    if tolerant:
        lines = _tolerant_lines(lines)
        if not lines:
            return _fail(ParseReason.EMPTY, "nothing but code fences")
    if lines[0] != HEADER:
        return _fail(ParseReason.MISSING_HEADER,
                     f"line 1 must be exactly {HEADER!r}, got {_show(lines[0])}")
    rows: list[tuple[float, float, float]] = []
    for lineno, line in enumerate(lines[1:], start=2):
        row = _row(line, lineno)
        if isinstance(row, ParseResult):
            return row
        rows.append(row)
    if expected_rows is None:
        if not rows:
            return _fail(ParseReason.WRONG_ROW_COUNT, "no rows after the header")
    elif len(rows) != expected_rows:
        return _fail(ParseReason.WRONG_ROW_COUNT,
                     f"{len(rows)} rows, expected exactly {expected_rows}")
    return ParseResult(ok=True, waypoints=np.asarray(rows, dtype=np.float64).reshape(-1, 3))


def format_waypoints(waypoints: Sequence[Sequence[float]] | np.ndarray, decimals: int = 3,
                     strip_zeros: bool = True) -> str:
    """The canonical answer text for ``waypoints`` (n, 3): header, rows, trailing newline.

    Demonstrations used as SFT targets are written with this, so the model learns exactly
    the form the strict parser accepts; ``parse_waypoints`` inverts it up to rounding.
    ``strip_zeros=False`` keeps trailing zeros: with the SmolLM2 tokenizer (one token per
    digit, ``,-`` one token) every row with |x|, |y| < 10 is then the same number of
    tokens, so where the answer ends is a position a small model can learn.
    """
    arr = np.asarray(waypoints, dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(arr).all():
        raise ValueError("waypoints must be finite")
    lines = [HEADER]
    for row in arr:
        lines.append(",".join(format_number(v, decimals, strip_zeros) for v in row))
    return "\n".join(lines) + "\n"


def format_number(value: float, decimals: int, strip_zeros: bool = True) -> str:
    """``value`` rounded to ``decimals`` places; trailing zeros dropped unless told not to.

    Dropping them matters: the SmolLM2 tokenizer spends one token per digit, and most of a
    prompt is numbers. ``-0`` is printed as ``0``.
    """
    text = f"{float(value):.{int(decimals)}f}"
    if float(text) == 0.0:
        text = text.lstrip("-")
    if strip_zeros and "." in text:
        text = text.rstrip("0").rstrip(".")
    return text
