"""The binding surface comes from one table, crates/python/surface.toml (issue 17).

``gen_surface.py --check`` passes on the checkout and fails, naming the file, on a copy where a
generated file or the table was edited by hand; stubtest flags a stub edited in a copy of the
installed package; the built module exports exactly what the table lists; the three
``ShapeMismatchError`` classes are distinct and said so in the table.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import outcome_bottleneck as ob
import outcome_bottleneck.conformal as conformal
import outcome_bottleneck.wrench as wrench

_native = importlib.import_module("outcome_bottleneck._native")

CRATE = Path(__file__).resolve().parents[1]
GEN = CRATE / "gen_surface.py"
TABLE = tomllib.loads((CRATE / "surface.toml").read_text())
MODULES: dict[str, ModuleType] = {"head": ob, "conformal": conformal, "wrench": wrench}
NATIVE: dict[str, ModuleType] = {"head": _native, "conformal": _native.conformal, "wrench": _native.wrench}


def gen(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(GEN), *map(str, args)], capture_output=True, text=True)


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    """The table and every generated file, copied under tmp_path/crate."""
    root = tmp_path / "crate"
    (root / "src").mkdir(parents=True)
    shutil.copy(CRATE / "surface.toml", root / "surface.toml")
    shutil.copy(CRATE / "src" / "surface.rs", root / "src" / "surface.rs")
    shutil.copytree(CRATE / "python", root / "python")
    return root


def test_check_passes_on_the_checkout_and_on_a_copy(copy: Path) -> None:
    assert gen("--check").returncode == 0, gen("--check").stderr
    r = gen("--check", "--root", copy)
    assert r.returncode == 0, r.stderr


def test_check_names_a_stub_edited_by_hand(copy: Path) -> None:
    stub = copy / "python" / "outcome_bottleneck" / "conformal.pyi"
    stub.write_text(stub.read_text().replace("class InvalidAlphaError(", "class BadAlphaError("))
    r = gen("--check", "--root", copy)
    assert r.returncode == 1
    assert f"{stub} differs" in r.stderr, r.stderr


def test_check_names_a_reexport_edited_by_hand(copy: Path) -> None:
    py = copy / "python" / "outcome_bottleneck" / "wrench.py"
    py.write_text(py.read_text().replace('    "MISS_CODES",\n', ""))
    r = gen("--check", "--root", copy)
    assert r.returncode == 1 and f"{py} differs" in r.stderr, r.stderr


def test_a_new_table_entry_is_caught_then_generated(copy: Path) -> None:
    table = copy / "surface.toml"
    entry = '\n[[areas.wrench.exceptions]]\nname = "NewError"\nvariants = ["New"]\ndoc = "New."\n'
    table.write_text(table.read_text() + entry)
    r = gen("--check", "--root", copy)
    assert r.returncode == 1 and f"{copy / 'src' / 'surface.rs'} differs" in r.stderr, r.stderr
    assert gen("--root", copy).returncode == 0  # writes the generated parts
    assert gen("--check", "--root", copy).returncode == 0
    rs = (copy / "src" / "surface.rs").read_text()
    assert "create_exception!(outcome_bottleneck.wrench, NewError, WrenchError" in rs
    assert "E::New { .. } => NewError::new_err(msg)," in rs
    pkg = copy / "python" / "outcome_bottleneck"
    assert "NewError = _native.NewError" in (pkg / "wrench.py").read_text()
    stub = (pkg / "wrench.pyi").read_text()
    assert "class NewError(WrenchError):" in stub and '    "NewError",' in stub


@pytest.mark.parametrize(
    "edit, message",
    [
        (  # a second ShapeMismatchError-like duplicate that does not say so
            ('name = "InvalidOptionError"', 'name = "EmptyInputError"'),
            "exception EmptyInputError: the name is also in",
        ),
        (('variants = ["InvalidOption"]', 'variants = ["ConfigRead"]'), "wrench::Error::ConfigRead maps to"),
        (('same_name_in = ["head", "wrench"]\n', ""), "exception ShapeMismatchError: the name is also in"),
        (('doc = "A probe map failed."', 'dock = "A probe map failed."'), "unknown key(s) dock"),
    ],
    ids=["undeclared-duplicate", "variant-twice", "same-name-unsaid", "typo"],
)
def test_an_inconsistent_table_is_refused_naming_it(copy: Path, edit: tuple[str, str], message: str) -> None:
    table = copy / "surface.toml"
    text = table.read_text()
    assert edit[0] in text
    table.write_text(text.replace(edit[0], edit[1], 1))
    for args in (("--check",), ()):
        r = gen(*args, "--root", copy)
        assert r.returncode == 1 and str(table) in r.stderr and message in r.stderr, r.stderr


def test_a_file_without_its_markers_is_named(copy: Path) -> None:
    py = copy / "python" / "outcome_bottleneck" / "__init__.py"
    py.write_text(py.read_text().replace("# END gen_surface reexports", ""))
    r = gen("--root", copy)
    assert r.returncode == 1 and f"{py}: needs exactly one region" in r.stderr, r.stderr


def test_stubtest_flags_a_stub_edited_in_a_copy(tmp_path: Path) -> None:
    """The installed package (the built _native included) copied, one stub edited: stubtest fails on it."""
    pkg = tmp_path / "site" / "outcome_bottleneck"
    shutil.copytree(Path(ob.__file__).parent, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    stub = pkg / "conformal.pyi"
    text = stub.read_text()
    assert "def min_calibration_size(alpha: float) -> int: ..." in text
    stub.write_text(text.replace("min_calibration_size(alpha: float)", "min_calibration_size(level: float)"))
    env = {**os.environ, "PYTHONPATH": str(pkg.parent), "MYPYPATH": str(pkg.parent)}
    r = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "outcome_bottleneck", "--concise"],
        capture_output=True, text=True, cwd=tmp_path, env=env,
    )  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    assert "outcome_bottleneck.conformal.min_calibration_size" in r.stdout, r.stdout
    assert str(pkg) in r.stdout or "level" in r.stdout, r.stdout


@pytest.mark.parametrize("key", list(MODULES))
def test_the_module_exports_what_the_table_lists(key: str) -> None:
    area = TABLE["areas"][key]
    want = {area["base"], *(e["name"] for e in area["exceptions"]), *area["names"]}
    if key == "head":
        want.add(TABLE["root"]["name"])
    native = {n for n in vars(NATIVE[key]) if not n.startswith("_")} - {"conformal", "wrench"}
    assert native == want, native ^ want
    assert set(MODULES[key].__all__) == want
    for name in want:
        assert getattr(MODULES[key], name) is getattr(NATIVE[key], name), name


def test_three_shape_mismatch_errors_each_under_its_base() -> None:
    classes = [ob.ShapeMismatchError, conformal.ShapeMismatchError, wrench.ShapeMismatchError]
    assert len(set(classes)) == 3
    assert [c.__module__ for c in classes] == ["outcome_bottleneck", "outcome_bottleneck.conformal",
                                               "outcome_bottleneck.wrench"]  # fmt: skip
    for cls, base in zip(classes, [ob.HeadError, conformal.ConformalError, wrench.WrenchError], strict=True):
        assert issubclass(cls, base) and cls.__doc__ and cls.__module__ in cls.__doc__
    for key, area in TABLE["areas"].items():
        (entry,) = [e for e in area["exceptions"] if e["name"] == "ShapeMismatchError"]
        assert sorted(entry["same_name_in"]) == sorted(set(MODULES) - {key})


def test_choices_by_name_raise_the_crates_errors() -> None:
    """The protocol, the calibrator's seed and the box fit are chosen by name in the crates."""
    s, y = np.array([[0.2, 0.9], [0.4, 0.6]]), np.array([[0, 1], [1, 0]])
    with pytest.raises(conformal.UnknownProtocolError, match=r'protocol must be .*got "pairs"'):
        conformal.Calibration.from_scores("pairs", [0.1], 0.5)  # type: ignore[arg-type]
    with pytest.raises(conformal.MissingSeedError, match="needs a seed"):
        conformal.unit_scores("one-per-scene", s, y)
    assert conformal.unit_scores("one-per-scene", s, y, seed=1).shape == (2,)
    with pytest.raises(wrench.UnknownObbFitError, match='"tightest"'):
        wrench.fit_obb(np.eye(3), "tightest")
    with pytest.raises(wrench.ShapeMismatchError, match="expected 3, found 2"):
        wrench.principal_angles(np.eye(3)[:, :1], np.eye(2)[:, :1])
    for cls in (conformal.UnknownProtocolError, conformal.MissingSeedError, wrench.UnknownObbFitError):
        assert issubclass(cls, ValueError) and issubclass(cls, ob.OutcomeBottleneckError)
    names = [
        "contact",
        "no_contact_negative_jaw",
        "no_contact_positive_jaw",
        "pad_inside_object_negative_jaw",
    ]
    names += ["pad_inside_object_positive_jaw", "palm_collision"]
    assert wrench.MISS_CODES == dict(enumerate(names))
