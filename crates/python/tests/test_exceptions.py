"""One root for every exception of the bindings: each class that ``outcome_bottleneck``,
``outcome_bottleneck.conformal`` and ``outcome_bottleneck.wrench`` export derives from
``OutcomeBottleneckError`` (a ``ValueError``) through its area's base, is listed in its module's
``__all__`` and declared in its stub."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

import outcome_bottleneck as ob
import outcome_bottleneck.conformal as conformal
import outcome_bottleneck.wrench as wrench

STUBS = Path(ob.__file__).parent
AREAS = [(ob, ob.HeadError, "__init__.pyi"), (conformal, conformal.ConformalError, "conformal.pyi"),
         (wrench, wrench.WrenchError, "wrench.pyi")]  # fmt: skip


@pytest.mark.parametrize("module, base, stub", AREAS, ids=["head", "conformal", "wrench"])
def test_every_exception_has_the_one_root(module: object, base: type, stub: str) -> None:
    errors = {
        name: obj
        for name, obj in vars(module).items()
        if inspect.isclass(obj) and issubclass(obj, BaseException) and obj is not ob.OutcomeBottleneckError
    }
    assert base in errors.values() and len(errors) > 3
    text = (STUBS / stub).read_text()
    for name, cls in errors.items():
        assert issubclass(cls, base) and issubclass(cls, ob.OutcomeBottleneckError), name
        assert issubclass(cls, ValueError), name
        assert name in module.__all__, name  # type: ignore[attr-defined]
        assert re.search(rf"^class {name}\(", text, re.M), f"{stub} does not declare {name}"
    assert issubclass(ob.OutcomeBottleneckError, ValueError) and "OutcomeBottleneckError" in ob.__all__


def test_one_except_catches_every_area(tmp_path: Path) -> None:
    caught = []
    for raise_one in (
        lambda: ob.Head.load(tmp_path / "missing"),
        lambda: conformal.Calibration.from_scores("one-per-scene", [0.1, 0.2], 1.5),
        lambda: wrench.Gripper.load(tmp_path / "missing.toml"),
    ):
        with pytest.raises(ob.OutcomeBottleneckError) as info:
            raise_one()
        caught.append(type(info.value).__name__)
    assert len(set(caught)) == 3, caught
