"""The Python side in layers (docs/ARCHITECTURE.md, "Python layers"): obdata at the bottom (numpy
only), obsim and obtrain's core on top of it, the sensor node (``obtrain.closed_loop``), the
experiments (``obtrain.experiments``) and obtrain's command line above both.

Each of the two lower layers is imported, every module of it, by an interpreter that sees only what
the layer declares: ``python -S`` (no site-packages) with a folder holding links to the declared
packages alone, so a layer that reaches up (or uses a package it does not declare) fails with the
module named. obtrain's core needs torch and its dependencies; it is imported with MuJoCo and obsim
made unimportable instead. The import graph between the packages is checked from the source too
(imports inside functions included)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

from tests.test_import_cycles import module_imports

ROOT = Path(__file__).resolve().parents[1]
SRC = {"obdata": ROOT / "py/data/src", "obsim": ROOT / "py/sim/src", "obtrain": ROOT / "py/train/src"}
UPPER = ("obtrain.closed_loop", "obtrain.experiments", "obtrain.cli")
"""obtrain's modules above both packages: they may import obsim."""


def _site_packages() -> Path:
    import numpy

    return Path(numpy.__file__).resolve().parents[1]


def _bare_import(package: str, tmp: Path, dists: tuple[str, ...], srcs: tuple[str, ...]) -> int:
    """Imports every module of ``package`` with only ``dists`` (top-level names in site-packages) and
    the project sources ``srcs`` on the path; returns the number of modules imported."""
    sp = tmp / "site"
    sp.mkdir()
    site = _site_packages()
    for name in dists:
        for cand in (site / name, site / f"{name}.libs", site / f"{name}.py"):
            if cand.exists():
                (sp / cand.name).symlink_to(cand)
    path = [str(sp), *(str(SRC[s]) for s in srcs)]
    code = textwrap.dedent(
        f"""
        import importlib, pkgutil, sys
        sys.path[:0] = {path!r}
        pkg = importlib.import_module({package!r})
        names = [m.name for m in pkgutil.walk_packages(pkg.__path__, {package!r} + ".")]
        for name in names:
            importlib.import_module(name)
        print(len(names))
        """
    )
    cmd = [sys.executable, "-S", "-E", "-c", code]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"{package} with only {', '.join(dists)}:\n{out.stderr[-3000:]}"
    return int(out.stdout.strip())


def _declared(package: str) -> tuple[str, ...]:
    """The import names of what ``py/<dir>/pyproject.toml`` declares."""
    folder = {"obdata": "data", "obsim": "sim", "obtrain": "train"}[package]
    deps = tomllib.loads((ROOT / "py" / folder / "pyproject.toml").read_text())["project"]["dependencies"]
    names = {d.split(">")[0].split("=")[0].split("<")[0].strip() for d in deps}
    return tuple(sorted(n.replace("-", "_") for n in names))


def test_obdata_imports_with_numpy_alone(tmp_path: Path) -> None:
    assert _declared("obdata") == ("numpy",)
    assert _bare_import("obdata", tmp_path, ("numpy",), ("obdata",)) >= 4


def test_obsim_imports_without_obtrain_or_torch(tmp_path: Path) -> None:
    declared = _declared("obsim")
    assert "obdata" in declared and "torch" not in declared and "obtrain" not in declared
    # mujoco's own dependencies (glfw, OpenGL) ride along with it
    dists = (*(d for d in declared if d != "obdata"), "glfw", "OpenGL")
    assert _bare_import("obsim", tmp_path, dists, ("obdata", "obsim")) >= 10


def test_obtrain_core_imports_without_the_simulator() -> None:
    core = sorted(
        f"obtrain.{p.stem}"
        for p in (SRC["obtrain"] / "obtrain").glob("*.py")
        if p.stem != "__init__" and f"obtrain.{p.stem}" not in UPPER
    )
    code = textwrap.dedent(
        f"""
        import importlib, sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("mujoco", "obsim"):
                    raise ImportError(f"the core imported {{name}}")
                return None
        sys.meta_path.insert(0, Block())
        for name in {core!r}:
            importlib.import_module(name)
        print(len({core!r}))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert int(out.stdout.strip()) >= 12


def _imports(src: Path, package: str) -> dict[str, set[str]]:
    """Module -> the project's packages it imports (at module level or inside a function)."""
    return {m: {d.split(".")[0] for d in deps} & set(SRC) for m, deps in module_imports(src, package).items()}


def _allowed(package: str, module: str) -> set[str]:
    if package == "obdata":
        return {"obdata"}
    if package == "obsim":
        return {"obdata", "obsim"}
    upper = any(module == u or module.startswith(u + ".") for u in UPPER)
    return {"obdata", "obtrain", "obsim"} if upper else {"obdata", "obtrain"}


@pytest.mark.parametrize("package", sorted(SRC))
def test_imports_run_down_the_layers(package: str) -> None:
    graph = _imports(SRC[package], package)
    assert len(graph) >= 4
    bad = [f"{m} imports {d}" for m, deps in graph.items() for d in sorted(deps - _allowed(package, m))]
    assert not bad, "; ".join(bad)


def test_the_layer_check_sees_a_reaching_import(tmp_path: Path) -> None:
    pkg = tmp_path / "obdata"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "x.py").write_text("def f():\n    from obsim import config\n    return config\n")
    graph = _imports(tmp_path, "obdata")
    assert graph["obdata.x"] == {"obsim"} and not graph["obdata.x"] <= _allowed("obdata", "obdata.x")
