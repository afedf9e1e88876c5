"""The study's experiments (paper, section Results), one module each.

Every module ``obtrain.experiments.<eN>`` defines
``run(run_dir_or_bundle: Path, data_dir: Path, out_dir: Path, cfg: dict) -> dict``,
which writes ``out_dir/<EN>.json`` (validated by ``results.schema.json``) and its
PNG figures, and returns the JSON object. Modules are imported lazily, so a
missing one is reported by name when (and only when) it is asked for.

======  =====================================================  ==========================
id      paper                                                  module
======  =====================================================  ==========================
E1      proxy vs outcome (tab:proxy, fig:geosplit, fig:perobject)  ``e1``
E2      selective execution (tab:selective, fig:riskcov)       ``e2``
E3      coverage + drift (tab:coverage, fig:coverage, tab:drift)  ``e3``
E4      identifiability (tab:ident, fig:ident)                 ``e4``
E5      rate-distortion frontier (tab:frontier, fig:frontier)  ``e5``
E6      active perception (sec. E6)                            ``e6``
E7      deterministic point estimate (sec. E7)                 ``e7``
E8      ablations (tab:ablations)                              ``e8``
E9      leave-one-object-out (tab:loo)                         ``e9``
E10     leave-one-gripper-out (beyond the paper; issue 19)     ``e10``
======  =====================================================  ==========================
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

EXPERIMENTS: dict[str, str] = {f"E{i}": f"obtrain.experiments.e{i}" for i in range(1, 11)}

RunFn = Callable[[Path, Path, Path, dict[str, Any]], dict[str, Any]]


class UnknownExperimentError(ValueError):
    """An experiment id that is not in :data:`EXPERIMENTS`, or whose module is missing."""


def parse_experiments(text: str) -> list[str]:
    """``"E1,e2, E3"`` -> ``["E1", "E2", "E3"]`` (``"all"`` = every experiment), refusing unknown ids."""
    if text.strip().lower() == "all":
        return list(EXPERIMENTS)
    ids = [t.strip().upper() for t in text.split(",") if t.strip()]
    bad = [i for i in ids if i not in EXPERIMENTS]
    if bad or not ids:
        raise UnknownExperimentError(
            f"unknown experiment(s) {', '.join(bad) or '(none given)'}; known: {', '.join(EXPERIMENTS)}"
        )
    return ids


def load_experiment(exp: str) -> RunFn:
    """The ``run`` function of an experiment, imported on demand."""
    name = EXPERIMENTS.get(exp)
    if name is None:
        raise UnknownExperimentError(f"unknown experiment {exp!r}; known: {', '.join(EXPERIMENTS)}")
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != name:
            raise
        raise UnknownExperimentError(
            f"experiment {exp}: module {name} is not implemented (no {name}.py)"
        ) from exc
    fn = getattr(module, "run", None)
    if not callable(fn):
        raise UnknownExperimentError(f"experiment {exp}: {name} defines no run(run, data, out, cfg)")
    return fn  # type: ignore[no-any-return]


def run_experiments(
    run: Path, data: Path, experiments: list[str], out: Path, cfg: dict[str, Any]
) -> dict[str, dict[str, Any]]:
    """Runs the experiments in order; every module is resolved before the first runs."""
    fns = {exp: load_experiment(exp) for exp in experiments}
    return {exp: fn(run, data, out, cfg) for exp, fn in fns.items()}
