"""The JSON spelling of non-finite floats (obdata.jsonfloat; docs/ARCHITECTURE.md, "Formats and their
owners"): round trips of nan, inf and -inf, finite values exact, null kept apart."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from obdata import jsonfloat


def test_nan_inf_and_minus_inf_round_trip() -> None:
    doc = {"a": math.nan, "b": [math.inf, -math.inf, 0.1], "c": np.float32(np.nan), "d": None}
    text = jsonfloat.dumps(doc, sort_keys=True)
    assert text == '{"a": "nan", "b": ["inf", "-inf", 0.1], "c": "nan", "d": null}'
    back = jsonfloat.decode(json.loads(text))
    assert math.isnan(back["a"]) and math.isnan(back["c"])
    assert back["b"][0] == math.inf and back["b"][1] == -math.inf
    assert back["d"] is None


def test_finite_values_keep_their_bits() -> None:
    xs = [0.1, 1 / 3, 5e-324, 1.7976931348623157e308, -0.0, float(np.float32(0.7))]
    back = [jsonfloat.number(v) for v in json.loads(jsonfloat.dumps(xs))]
    assert [x.hex() for x in back] == [x.hex() for x in xs]


def test_number_accepts_exactly_the_three_spellings() -> None:
    assert jsonfloat.number("inf") == math.inf and jsonfloat.number("-inf") == -math.inf
    assert math.isnan(jsonfloat.number("nan"))
    assert jsonfloat.number(3) == 3.0
    for bad in ("NaN", "Infinity", "1.0", None, True, [1.0]):
        with pytest.raises(jsonfloat.JsonFloatError, match="field x"):
            jsonfloat.number(bad, "field x")


def test_never_writes_the_invalid_tokens() -> None:
    with pytest.raises(ValueError):
        json.dumps(math.nan, allow_nan=False)
    assert "NaN" not in jsonfloat.dumps([math.nan, np.array([np.inf])])
    assert jsonfloat.clean({1: (np.int64(2), np.bool_(True), Path("a/b"))}) == {"1": [2, True, "a/b"]}
