#!/usr/bin/env python3
"""Writes the generated parts of the binding surface from ``surface.toml`` (issue 17).

    python3 crates/python/gen_surface.py            # rewrite the generated parts
    python3 crates/python/gen_surface.py --check    # exit 1 naming the first file that differs

``--root DIR`` runs on a copy of the crate (``DIR`` holds ``surface.toml``, ``src/`` and
``python/``); the default is this script's folder. Outputs, all relative to the root:

- ``src/surface.rs``, whole file: ``create_exception!`` for the root, each area's base and
  each exception; per area a module with ``to_py`` (the exhaustive match of the crate's error
  variants to their exception) and ``register`` (adds the base and exceptions to a module).
- each area's ``py_file``: the region between ``# BEGIN gen_surface reexports`` and
  ``# END gen_surface reexports`` (the re-exports from ``_native`` and ``__all__``).
- each area's ``stub_file``: the regions ``exceptions`` (one class per exception, with its
  docstring) and ``all`` (``__all__``).

Text outside the marked regions is hand-written and kept. Standard library only.
"""

from __future__ import annotations

import argparse
import re
import sys
import textwrap
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
RUST_OUT = "src/surface.rs"
TABLE = "surface.toml"
BEGIN = "# BEGIN gen_surface {name} (generated from crates/python/surface.toml: do not edit)"
END = "# END gen_surface {name}"
AREA_KEYS = {"module", "rust_error", "py_file", "stub_file", "base", "base_doc", "names", "exceptions"}
IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class SurfaceError(Exception):
    """The table is inconsistent, or a file lacks its markers; names the file."""


@dataclass
class Exc:
    name: str
    doc: str
    variants: list[str]
    same_name_in: list[str] = field(default_factory=list)


@dataclass
class Area:
    key: str
    module: str
    rust_error: str
    py_file: str
    stub_file: str
    base: str
    base_doc: str
    names: list[str]
    exceptions: list[Exc]

    @property
    def exported(self) -> list[str]:
        return [self.base, *(e.name for e in self.exceptions), *self.names]


@dataclass
class Surface:
    root: str
    root_doc: str
    root_module: str
    areas: list[Area]


def _str(d: dict[str, object], key: str, where: str) -> str:
    v = d.get(key)
    if not isinstance(v, str) or not v:
        raise SurfaceError(f"{where}: `{key}` must be a non-empty string")
    return v


def _strs(d: dict[str, object], key: str, where: str, required: bool = True) -> list[str]:
    v = d.get(key, None if required else [])
    if not isinstance(v, list) or not all(isinstance(x, str) and IDENT.match(x) for x in v):
        raise SurfaceError(f"{where}: `{key}` must be a list of identifiers")
    return list(v)


def _known(d: dict[str, object], keys: set[str], where: str) -> None:
    unknown = sorted(set(d) - keys)
    if unknown:
        raise SurfaceError(f"{where}: unknown key(s) {', '.join(unknown)}")


def load(table: Path) -> Surface:
    """Parses and validates the table; every error names ``table``."""
    try:
        raw = tomllib.loads(table.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise SurfaceError(f"{table}: {e}") from e
    _known(raw, {"root", "areas"}, str(table))
    root = raw.get("root")
    if not isinstance(root, dict):
        raise SurfaceError(f"{table}: missing [root]")
    _known(root, {"name", "doc"}, f"{table}: [root]")
    areas_raw = raw.get("areas")
    if not isinstance(areas_raw, dict) or not areas_raw:
        raise SurfaceError(f"{table}: missing [areas.*]")
    areas = []
    for key, a in areas_raw.items():
        where = f"{table}: [areas.{key}]"
        if not IDENT.match(key) or not isinstance(a, dict):
            raise SurfaceError(f"{where}: an area is a table named by an identifier")
        _known(a, AREA_KEYS, where)
        excs = []
        for i, x in enumerate(a.get("exceptions", [])):
            w = f"{where} exception {i + 1}"
            if not isinstance(x, dict):
                raise SurfaceError(f"{w}: must be a table")
            _known(x, {"name", "doc", "variants", "same_name_in"}, w)
            name = _str(x, "name", w)
            w = f"{where} exception {name}"
            variants = _strs(x, "variants", w)
            if not variants:
                raise SurfaceError(f"{w}: `variants` must name at least one Rust error variant")
            excs.append(Exc(name, _str(x, "doc", w), variants, _strs(x, "same_name_in", w, required=False)))
        areas.append(
            Area(
                key=key,
                module=_str(a, "module", where),
                rust_error=_str(a, "rust_error", where),
                py_file=_str(a, "py_file", where),
                stub_file=_str(a, "stub_file", where),
                base=_str(a, "base", where),
                base_doc=_str(a, "base_doc", where),
                names=_strs(a, "names", where),
                exceptions=excs,
            )
        )
    s = Surface(_str(root, "name", f"{table}: [root]"), _str(root, "doc", f"{table}: [root]"), "", areas)
    s.root_module = areas[0].module
    _validate(s, table)
    return s


def _validate(s: Surface, table: Path) -> None:
    keys = {a.key for a in s.areas}
    where_name: dict[str, list[str]] = {}
    for a in s.areas:
        where = f"{table}: [areas.{a.key}]"
        if not a.module.startswith(s.root_module):
            raise SurfaceError(f"{where}: module {a.module} is not under {s.root_module}")
        for n in [a.base, *(e.name for e in a.exceptions)]:
            if not IDENT.match(n) or not n.endswith("Error"):
                raise SurfaceError(f"{where}: exception name {n!r} must be an identifier ending in Error")
        seen: set[str] = set()
        for n in a.exported + ([s.root] if a.module == s.root_module else []):
            if n in seen:
                raise SurfaceError(f"{where}: {n} is exported twice by {a.module}")
            seen.add(n)
        mapped: dict[str, str] = {}
        for e in a.exceptions:
            for v in e.variants:
                if v in mapped:
                    twice = f"{a.rust_error}::{v} maps to {mapped[v]} and {e.name}"
                    raise SurfaceError(f"{where}: variant {twice}")
                mapped[v] = e.name
            for other in e.same_name_in:
                if other not in keys or other == a.key:
                    unknown = f"same_name_in names unknown area {other!r}"
                    raise SurfaceError(f"{where} exception {e.name}: {unknown}")
            where_name.setdefault(e.name, []).append(a.key)
    by_key = {a.key: a for a in s.areas}
    for name, in_areas in where_name.items():
        for k in in_areas:
            exc = next(e for e in by_key[k].exceptions if e.name == name)
            want = sorted(set(in_areas) - {k})
            if sorted(exc.same_name_in) != want:
                raise SurfaceError(
                    f"{table}: [areas.{k}] exception {name}: the name is also in {want or 'no other area'}; "
                    f"say so with same_name_in = {want} (one class per module, each under its base)"
                )


def _sort_key(name: str) -> tuple[int, str]:
    """isort's order by type (ruff I001 and RUF022): CONSTANTS, Classes, then the rest."""
    kind = 0 if name.isupper() and len(name) > 1 else 1 if name[:1].isupper() else 2
    return kind, name


def _rust_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _macro(module: str, name: str, base: str, doc: str, indent: str = "    ") -> list[str]:
    """``create_exception!`` laid out as rustfmt would (the file is skipped by rustfmt anyway)."""
    one = f"{indent}create_exception!({module}, {name}, {base}, {_rust_str(doc)});"
    if len(one) <= 120:
        return [one]
    args = [module, name, base, _rust_str(doc)]
    return [
        f"{indent}create_exception!(",
        *(f"{indent}    {x}," for x in args[:-1]),
        f"{indent}    {args[-1]}",
        f"{indent});",
    ]


def rust(s: Surface) -> str:
    out = [
        "//! @generated by crates/python/gen_surface.py from crates/python/surface.toml: do not edit.",
        "//! Change the table and run `python3 crates/python/gen_surface.py` (`make lint` checks it).",
        "//!",
        "//! Every exception class of the bindings, the root first; per area the exhaustive map",
        "//! `to_py` from the crate's error variants to their classes and `register`, which adds",
        "//! the area's base and exceptions to its Python module.",
        "",
        "use pyo3::create_exception;",
        "use pyo3::exceptions::PyValueError;",
        "use pyo3::prelude::*;",
        "",
        *_macro(s.root_module, s.root, "PyValueError", s.root_doc, indent=""),
        "",
        f"/// Adds `{s.root}` to the root module.",
        "pub fn register_root(m: &Bound<'_, PyModule>) -> PyResult<()> {",
        f'    m.add("{s.root}", m.py().get_type::<{s.root}>())',
        "}",
    ]
    for a in s.areas:
        out += [
            "",
            f"/// The exceptions of `{a.module}` (`{a.rust_error}`).",
            f"pub mod {a.key} {{",
            "    use pyo3::create_exception;",
            "    use pyo3::prelude::*;",
            "",
        ]
        out += _macro(a.module, a.base, f"super::{s.root}", a.base_doc)
        for e in a.exceptions:
            out += _macro(a.module, e.name, a.base, e.doc)
        out += [
            "",
            f"    /// Maps each `{a.rust_error}` variant to its exception class, with the error's message.",
            "    // `V { .. }` matches a unit variant too: the table need not say which variants are.",
            "    #[allow(clippy::unneeded_struct_pattern)]",
            f"    pub fn to_py(e: {a.rust_error}) -> PyErr {{",
            f"        use {a.rust_error} as E;",
            "        let msg = e.to_string();",
            "        match e {",
        ]
        for e in a.exceptions:
            pats = " | ".join(f"E::{v} {{ .. }}" for v in e.variants)
            out.append(f"            {pats} => {e.name}::new_err(msg),")
        out += [
            "        }",
            "    }",
            "",
            f"    /// Adds `{a.base}` and every exception of the area to `m` ({a.module}).",
            "    pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {",
            "        let py = m.py();",
        ]
        for n in [a.base, *(e.name for e in a.exceptions)]:
            out.append(f'        m.add("{n}", py.get_type::<{n}>())?;')
        out += ["        Ok(())", "    }", "}"]
    return "\n".join(out) + "\n"


def _all(names: list[str]) -> list[str]:
    return ["__all__ = [", *(f'    "{n}",' for n in sorted(names, key=_sort_key)), "]"]


def py_region(s: Surface, a: Area) -> list[str]:
    names = a.exported + ([s.root] if a.module == s.root_module else [])
    ordered = sorted(names, key=_sort_key)
    if a.module == s.root_module:
        lines = [f"from {s.root_module}._native import (", *(f"    {n}," for n in ordered), ")"]
    else:
        lines = [f"{n} = _native.{n}" for n in ordered]
    return [*lines, "", *_all(names)]


def _stub_class(name: str, base: str, doc: str) -> list[str]:
    """A class with its docstring, wrapped at ruff's 110 columns."""
    body = textwrap.wrap(doc, 110 - 4 - 6)
    body[0] = '"""' + body[0]
    body[-1] += '"""'
    return [f"class {name}({base}):", *(f"    {line}" for line in body), ""]


def stub_exceptions(s: Surface, a: Area) -> list[str]:
    lines = []
    if a.module == s.root_module:
        lines += _stub_class(s.root, "ValueError", s.root_doc)
    lines += _stub_class(a.base, s.root, a.base_doc)
    for e in a.exceptions:
        lines += _stub_class(e.name, a.base, e.doc)
    return lines


def stub_all(s: Surface, a: Area) -> list[str]:
    return _all(a.exported + ([s.root] if a.module == s.root_module else []))


def replace_regions(path: Path, text: str, regions: dict[str, list[str]]) -> str:
    """``text`` with each marked region's body replaced; a missing marker is a SurfaceError."""
    lines = text.split("\n")
    for name, body in regions.items():
        begin, end = BEGIN.format(name=name), END.format(name=name)
        starts = [i for i, line in enumerate(lines) if line.startswith(f"# BEGIN gen_surface {name} ")]
        ends = [i for i, line in enumerate(lines) if line == end]
        if len(starts) != 1 or len(ends) != 1 or ends[0] < starts[0]:
            raise SurfaceError(f"{path}: needs exactly one region `{begin}` ... `{end}`")
        lines = [*lines[: starts[0]], begin, *body, *lines[ends[0] :]]
    return "\n".join(lines)


def outputs(root: Path) -> dict[Path, str]:
    """Every generated file under ``root`` with its expected content."""
    s = load(root / TABLE)
    want = {root / RUST_OUT: rust(s)}
    for a in s.areas:
        for rel, regions in [
            (a.py_file, {"reexports": py_region(s, a)}),
            (a.stub_file, {"exceptions": stub_exceptions(s, a), "all": stub_all(s, a)}),
        ]:
            path = root / rel
            try:
                text = want.get(path) or path.read_text()
            except OSError as e:
                raise SurfaceError(f"{path}: {e}") from e
            want[path] = replace_regions(path, text, regions)
    return want


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 naming the file that differs")
    p.add_argument("--root", type=Path, default=HERE, help="the crate folder (default: this script's)")
    args = p.parse_args(argv)
    try:
        want = outputs(args.root)
    except SurfaceError as e:
        print(f"gen_surface: {e}", file=sys.stderr)
        return 1
    for path, text in want.items():
        if path.exists() and path.read_text() == text:
            continue
        if args.check:
            fix = "run python3 crates/python/gen_surface.py"
            print(f"gen_surface: {path} differs from {args.root / TABLE} ({fix})", file=sys.stderr)
            return 1
        path.write_text(text)
        print(f"gen_surface: wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
