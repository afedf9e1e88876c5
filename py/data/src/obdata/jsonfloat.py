"""The JSON spelling of floats that may be non-finite, for every JSON file the project writes and reads.

JSON has no NaN or infinity. A finite float is a JSON number (Python's ``json`` writes the shortest
text that reads back to the same double); NaN, +inf and -inf are the strings ``"nan"``, ``"inf"`` and
``"-inf"``. ``null`` is not a float: it means "no value" (a metric that does not apply). Readers accept
numbers and exactly these three strings. The Rust crates implement the same rule in
``conformal::jsonfloat`` (docs/ARCHITECTURE.md, "Formats and their owners").
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

NAN, INF, NEG_INF = "nan", "inf", "-inf"
_SPELLED = {NAN: math.nan, INF: math.inf, NEG_INF: -math.inf}


class JsonFloatError(ValueError):
    """A JSON value that is neither a number nor one of the spellings ``"nan"``, ``"inf"``, ``"-inf"``."""


def spell(x: float) -> float | str:
    """``x`` as it is written: the float itself when finite, else ``"nan"``, ``"inf"`` or ``"-inf"``."""
    if math.isfinite(x):
        return x
    if math.isnan(x):
        return NAN
    return INF if x > 0 else NEG_INF


def number(v: Any, what: str = "value") -> float:
    """The float a JSON value spells (a number or one of the three strings); :class:`JsonFloatError`
    naming ``what`` for anything else (``null`` included: that is "no value", not a float)."""
    if isinstance(v, bool):
        raise JsonFloatError(f"{what}: {v!r} is not a number")
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, str) and v in _SPELLED:
        return _SPELLED[v]
    raise JsonFloatError(f"{what}: {v!r} is not a number (numbers, 'nan', 'inf' and '-inf' are)")


def clean(obj: Any) -> Any:
    """``obj`` made JSON-ready, recursively: non-finite floats spelled, numpy scalars and arrays to
    Python numbers and lists, tuples to lists, :class:`~pathlib.Path` to ``str``, dict keys to ``str``."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return spell(float(obj))
    if isinstance(obj, Path):
        return str(obj)
    return obj


def decode(obj: Any) -> Any:
    """The inverse of :func:`clean` for the floats: the strings ``"nan"``, ``"inf"``, ``"-inf"`` read
    back as floats, recursively (for files whose string fields never take those values)."""
    if isinstance(obj, dict):
        return {k: decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode(v) for v in obj]
    if isinstance(obj, str) and obj in _SPELLED:
        return _SPELLED[obj]
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`clean` ``(obj)``; never writes the invalid ``NaN``/``Infinity`` tokens."""
    return json.dumps(clean(obj), allow_nan=False, **kwargs)


__all__ = ["INF", "NAN", "NEG_INF", "JsonFloatError", "clean", "decode", "dumps", "number", "spell"]
