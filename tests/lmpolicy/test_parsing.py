"""The strict answer parser: what it accepts, each rejection's reason, and that it never raises."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmpolicy.parsing import HEADER, ParseReason, format_number, format_waypoints, parse_waypoints

GOOD = "x,y,phi\n1.0,2.5,-0.25\n3,4,0\n-5.125,6e-1,+1.5\n"
GOOD_ROWS = np.array([[1.0, 2.5, -0.25], [3, 4, 0], [-5.125, 0.6, 1.5]])


def test_accepts_well_formed_answer():
    res = parse_waypoints(GOOD, 3)
    assert res.ok and res.reason is None and res.detail == ""
    assert res.waypoints.shape == (3, 3) and res.waypoints.dtype == np.float64
    np.testing.assert_array_equal(res.waypoints, GOOD_ROWS)


@pytest.mark.parametrize("text", [
    GOOD.rstrip("\n"),                              # no trailing newline
    GOOD + "\n\n",                                   # trailing blank lines
    GOOD.replace("\n", "\r\n"),                      # Windows line ends
    GOOD.replace("\n", "\r"),                        # old Mac line ends
    "  \n" + GOOD,                                   # whitespace before the header
    " x,y,phi \n\t1.0, 2.5 ,-0.25\n3,4,0  \n-5.125,6e-1,+1.5",  # spaces/tabs around lines and fields
])
def test_accepts_documented_whitespace(text):
    res = parse_waypoints(text, 3)
    assert res.ok, res.detail
    np.testing.assert_array_equal(res.waypoints, GOOD_ROWS)


@pytest.mark.parametrize("number,value", [(".5", 0.5), ("5.", 5.0), ("-0", 0.0), ("1E2", 100.0),
                                          ("+3.25e-1", 0.325), ("007", 7.0)])
def test_number_grammar(number, value):
    res = parse_waypoints(f"x,y,phi\n{number},0,0\n", 1)
    assert res.ok, res.detail
    assert res.waypoints[0, 0] == value


@pytest.mark.parametrize("text,reason,fragment", [
    ("", ParseReason.EMPTY, "empty"),
    (" \n\t\r\n", ParseReason.EMPTY, "empty"),
    ("1,2,3\n4,5,6\n", ParseReason.MISSING_HEADER, "line 1"),
    ("x,y,theta\n1,2,3\n", ParseReason.MISSING_HEADER, "x,y,theta"),
    ("X,Y,PHI\n1,2,3\n", ParseReason.MISSING_HEADER, "line 1"),
    ("x, y, phi\n1,2,3\n", ParseReason.MISSING_HEADER, "line 1"),
    ("Here are the waypoints:\nx,y,phi\n1,2,3\n", ParseReason.MISSING_HEADER, "Here are"),
    ("```csv\nx,y,phi\n1,2,3\n```", ParseReason.MISSING_HEADER, "```"),
    ("x,y,phi\n1,2\n", ParseReason.BAD_ROW, "line 2 has 2 fields"),
    ("x,y,phi\n1,2,3,4\n", ParseReason.BAD_ROW, "4 fields"),
    ("x,y,phi\n1,2,\n", ParseReason.NON_NUMERIC, "field 3 (phi)"),
    ("x,y,phi\n1,abc,3\n", ParseReason.NON_NUMERIC, "field 2 (y)"),
    ("x,y,phi\n0x10,2,3\n", ParseReason.NON_NUMERIC, "field 1"),
    ("x,y,phi\n1_000,2,3\n", ParseReason.NON_NUMERIC, "1_000"),
    ("x,y,phi\n1,2,3 rad\n", ParseReason.NON_NUMERIC, "3 rad"),
    ("x,y,phi\n1,2,pi/2\n", ParseReason.NON_NUMERIC, "pi/2"),
    ("x,y,phi\n1,nan,3\n", ParseReason.NON_FINITE, "not finite"),
    ("x,y,phi\n-inf,2,3\n", ParseReason.NON_FINITE, "not finite"),
    ("x,y,phi\n1,2,Infinity\n", ParseReason.NON_FINITE, "not finite"),
    ("x,y,phi\n1e400,2,3\n", ParseReason.NON_FINITE, "not finite"),
    ("x,y,phi\n1,2,3\nHope this helps!\n", ParseReason.EXTRA_TEXT, "line 3 is not a CSV row"),
    ("x,y,phi\n1,2,3\n\n4,5,6\n", ParseReason.EXTRA_TEXT, "line 3 is blank"),
    ("x,y,phi\n1,2,3\n```\n", ParseReason.EXTRA_TEXT, "line 3"),
    ("x,y,phi\n1,2,3<|im_start|>\n", ParseReason.NON_NUMERIC, "field 3"),
    ("x,y,phi\n1,2,3\n", ParseReason.WRONG_ROW_COUNT, "1 rows, expected exactly 2"),
    ("x,y,phi\n1,2,3\n4,5,6\n7,8,9\n", ParseReason.WRONG_ROW_COUNT, "3 rows"),
    ("x,y,phi\n", ParseReason.WRONG_ROW_COUNT, "0 rows"),
])
def test_rejects_each_malformed_kind(text, reason, fragment):
    res = parse_waypoints(text, 2)
    assert not res.ok and res.waypoints is None
    assert res.reason is reason, res.detail
    assert fragment in res.detail


def test_too_long_is_checked_first():
    text = GOOD + "1,2,3\n" * 100
    res = parse_waypoints(text, 3, max_chars=200)
    assert res.reason is ParseReason.TOO_LONG and "max_chars=200" in res.detail
    assert parse_waypoints(GOOD, 3, max_chars=len(GOOD)).ok
    assert parse_waypoints("x" * 30_000, 3).reason is ParseReason.TOO_LONG  # the default cap
    assert parse_waypoints("x" * 30_000, 3, max_chars=None).reason is ParseReason.MISSING_HEADER


def test_expected_rows_none_accepts_any_positive_count():
    assert parse_waypoints(GOOD, None).ok
    assert parse_waypoints("x,y,phi\n", None).reason is ParseReason.WRONG_ROW_COUNT


def test_non_string_input_is_a_reason_not_an_exception():
    for value in (None, 3, b"x,y,phi\n1,2,3", ["x,y,phi"]):
        res = parse_waypoints(value, 1)
        assert not res.ok and res.reason is ParseReason.EMPTY


def test_tolerant_mode_strips_fence_and_prose_but_strict_does_not():
    text = "Sure! Here is the plan:\n```csv\nx,y,phi\n1,2,3\n4,5,6\n```\nGood luck."
    assert parse_waypoints(text, 2).reason is ParseReason.MISSING_HEADER
    res = parse_waypoints(text, 2, tolerant=True)
    assert res.ok, res.detail
    np.testing.assert_array_equal(res.waypoints, [[1, 2, 3], [4, 5, 6]])
    # Tolerance does not forgive content: a wrong row count stays wrong.
    assert parse_waypoints(text, 3, tolerant=True).reason is ParseReason.WRONG_ROW_COUNT
    assert parse_waypoints("```\n```", 1, tolerant=True).reason is ParseReason.EMPTY
    assert parse_waypoints("x, y, phi\n1,2,3", 1, tolerant=True).ok


def test_result_is_falsy_on_failure():
    assert parse_waypoints(GOOD, 3)
    assert not parse_waypoints("nope", 3)


def test_format_waypoints_round_trips():
    rng = np.random.default_rng(0)
    wp = rng.uniform(-20, 20, size=(9, 3))
    text = format_waypoints(wp, decimals=3)
    assert text.startswith(HEADER + "\n") and text.endswith("\n")
    res = parse_waypoints(text, 9)
    assert res.ok
    np.testing.assert_allclose(res.waypoints, wp, atol=5e-4 + 1e-12)
    with pytest.raises(ValueError):
        format_waypoints([[0, 0, math.nan]])


def test_format_number():
    assert format_number(1.5, 3) == "1.5"
    assert format_number(2.0, 3) == "2"
    assert format_number(-0.0001, 3) == "0"
    assert format_number(-0.0, 2, strip_zeros=False) == "0.00"
    assert format_number(1.23456, 4) == "1.2346"
    assert format_number(12.5, 0) == "12"  # round half to even, as Python formats
    assert format_number(3.1, 3, strip_zeros=False) == "3.100"


@settings(max_examples=400, deadline=None)
@given(st.text(max_size=300), st.one_of(st.none(), st.integers(0, 12)), st.booleans())
def test_fuzz_random_text_never_raises(text, rows, tolerant):
    res = parse_waypoints(text, rows, tolerant=tolerant)
    assert res.ok == (res.waypoints is not None) == (res.reason is None)
    assert not res.detail.startswith("unparseable input")  # the internal guard never fires
    if res.ok:
        assert np.isfinite(res.waypoints).all()


_ROW_CHARS = st.sampled_from(list("0123456789.,-+eE \t\r\nxyphinaf"))


@settings(max_examples=300, deadline=None)
@given(st.text(_ROW_CHARS, max_size=120), st.booleans())
def test_fuzz_near_miss_text_never_raises(body, tolerant):
    res = parse_waypoints("x,y,phi\n" + body, 2, tolerant=tolerant)
    assert res.ok == (res.waypoints is not None)
    assert not res.detail.startswith("unparseable input")
    if res.ok:
        assert res.waypoints.shape == (2, 3) and np.isfinite(res.waypoints).all()


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-1e6, 1e6, allow_nan=False)] * 3), min_size=1, max_size=12))
def test_fuzz_formatted_rows_always_parse(rows):
    res = parse_waypoints(format_waypoints(rows, decimals=6), len(rows))
    assert res.ok, res.detail
    np.testing.assert_allclose(res.waypoints, np.asarray(rows), atol=1e-6)
