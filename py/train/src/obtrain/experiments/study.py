"""``obtrain study``: the whole study from one config (``configs/study/{small,study,paper}.toml``).

For each ``[[corpus]]``: ``obsim generate`` (resumed when the folder exists),
the fits (the base training config with each variant's tables as ``--set``
overrides: the main model per seed, the variants, the beta sweep, the
leave-one-object-out models), then ``obtrain eval`` over the experiments, into
``OUT/<corpus>/{corpus,runs,results}``. The synthetic oracle (``[synthetic]``)
is generated and trained once under ``OUT/synthetic``. Finally
``results_doc`` is written from the JSON (:mod:`obtrain.experiments.report`;
``{out}`` in it stands for the study folder).

Fits are separate ``obtrain fit`` processes, ``parallel_fits`` at a time with
``threads`` torch threads each; a finished fit leaves ``done.json`` in its run
folder and is not repeated. Seeds: the sim config's dataset seed, the
synthetic ``seed``, each fit's ``train.seed`` (the main model's seeds from
``seeds``, every variant with the first seed), and the ``[eval]`` seeds.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from obdata import jsonfloat, runs
from obtrain.experiments.common import ExperimentInputError

REPO_VARIANTS = Path("configs/train/variants")


@dataclass(frozen=True)
class CorpusSpec:
    name: str
    corpus: str
    sim_config: Path
    workers: int = 2


@dataclass(frozen=True)
class StudyConfig:
    path: Path
    name: str
    scale: str
    seeds: tuple[int, ...]
    threads: int
    parallel_fits: int
    experiments: tuple[str, ...]
    results_doc: Path
    train_config: Path
    variants: tuple[str, ...]
    beta_sweep: tuple[float, ...]
    loo_objects: tuple[int, ...]
    small_fit_scenes: int
    """``train.max_train_scenes`` of every fit not in ``full_scale`` (0: all fits see every scene)."""
    full_scale: tuple[str, ...]
    """Fits trained on the whole training fold (the main model and its seeds always are)."""
    corpora: tuple[CorpusSpec, ...]
    synthetic: dict[str, Any]
    eval: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)


def _req(table: dict[str, Any], key: str, where: str) -> Any:
    if key not in table:
        raise ExperimentInputError(f"{where}: missing key {key!r}")
    return table[key]


STUDY_KEYS = {
    "study": {"name", "scale", "seeds", "threads", "parallel_fits", "experiments", "results_doc"},
    "train": {"config", "variants", "beta_sweep", "loo_objects", "small_fit_scenes", "full_scale"},
    "synthetic": {"seed", "train", "val", "cal", "test", "candidates", "train_config"},
    "corpus": {"name", "corpus", "sim_config", "workers"},
}
"""The keys of each study-config table (``[eval]`` is checked by :class:`EvalConfig`)."""


def _check_keys(path: Path, name: str, table: Any) -> None:
    if not isinstance(table, dict):
        raise ExperimentInputError(f"{path}: [{name}] must be a table")
    unknown = sorted(set(table) - STUDY_KEYS[name])
    if unknown:
        known = ", ".join(sorted(STUDY_KEYS[name]))
        raise ExperimentInputError(f"{path}: unknown key(s) {unknown} in [{name}] (known: {known})")


def load_study_config(path: Path) -> StudyConfig:
    try:
        raw = tomllib.loads(Path(path).read_text())
    except FileNotFoundError as exc:
        raise ExperimentInputError(f"{path}: no such study config") from exc
    known = {"study", "corpus", "synthetic", "train", "eval"}
    unknown = set(raw) - known
    if unknown:
        raise ExperimentInputError(f"{path}: unknown table(s) {sorted(unknown)} (known: {sorted(known)})")
    st = _req(raw, "study", str(path))
    tr = _req(raw, "train", str(path))
    for name, table in (
        ("study", st),
        ("train", tr),
        ("synthetic", raw.get("synthetic", {})),
        *(("corpus", c) for c in raw.get("corpus", [])),
    ):
        _check_keys(path, name, table)
    corpora = tuple(
        CorpusSpec(
            name=str(_req(c, "name", f"{path} [[corpus]]")),
            corpus=str(_req(c, "corpus", f"{path} [[corpus]]")),
            sim_config=Path(_req(c, "sim_config", f"{path} [[corpus]]")),
            workers=int(c.get("workers", 2)),
        )
        for c in raw.get("corpus", [])
    )
    ev = dict(raw.get("eval", {}))
    beta = tuple(float(b) for b in tr.get("beta_sweep", []))
    loo = tuple(int(o) for o in tr.get("loo_objects", []))
    ev.setdefault("beta_sweep", list(beta))
    ev.setdefault("loo_objects", list(loo))
    return StudyConfig(
        path=Path(path),
        name=str(_req(st, "name", f"{path} [study]")),
        scale=str(st.get("scale", "")),
        seeds=tuple(int(s) for s in st.get("seeds", [0])),
        threads=int(st.get("threads", 1)),
        parallel_fits=int(st.get("parallel_fits", 1)),
        experiments=tuple(str(e).upper() for e in _req(st, "experiments", f"{path} [study]")),
        results_doc=Path(_req(st, "results_doc", f"{path} [study]")),
        train_config=Path(_req(tr, "config", f"{path} [train]")),
        variants=tuple(str(v) for v in tr.get("variants", [])),
        beta_sweep=beta,
        loo_objects=loo,
        small_fit_scenes=int(tr.get("small_fit_scenes", 0)),
        full_scale=tuple(str(v) for v in tr.get("full_scale", [])),
        corpora=corpora,
        synthetic=dict(raw.get("synthetic", {})),
        eval=ev,
        raw=raw,
    )


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return jsonfloat.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ExperimentInputError(f"variant value {v!r}: unsupported type")


def variant_overrides(name: str) -> list[str]:
    """``configs/train/variants/<name>.toml`` as ``section.key=value`` overrides."""
    path = REPO_VARIANTS / f"{name}.toml"
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ExperimentInputError(f"variant {name!r}: no {path}") from exc
    return [f"{sec}.{k}={_toml_value(v)}" for sec, table in data.items() for k, v in table.items()]


def fit_plan(cfg: StudyConfig) -> dict[str, list[str]]:
    """Run name -> ``--set`` overrides, for one corpus."""
    seed0 = cfg.seeds[0]
    plan: dict[str, list[str]] = {"main": [f"train.seed={seed0}"]}
    for s in cfg.seeds[1:]:
        plan[f"main-seed{s}"] = [f"train.seed={s}"]
    for v in cfg.variants:
        plan[v] = [*variant_overrides(v), f"train.seed={seed0}"]
    for b in cfg.beta_sweep:
        plan[f"beta-{b:g}"] = [f"train.beta_succ={b!r}", f"train.seed={seed0}"]
    for o in cfg.loo_objects:
        plan[f"loo-{o}"] = [f"train.exclude_objects=[{o}]", f"train.seed={seed0}"]
    if cfg.small_fit_scenes > 0:
        for name, overrides in plan.items():
            if fit_scale(cfg, name) != "full":
                overrides.insert(0, f"train.max_train_scenes={cfg.small_fit_scenes}")
    return plan


def fit_scale(cfg: StudyConfig, name: str) -> str:
    """``"full"`` or ``"first N scenes"``: the training scenes a fit of this plan sees."""
    if cfg.small_fit_scenes <= 0 or name == "main" or name.startswith("main-seed") or name in cfg.full_scale:
        return "full"
    return f"first {cfg.small_fit_scenes} scenes"


def _obtrain() -> list[str]:
    return [sys.executable, "-m", "obtrain.cli"]


def _obsim() -> list[str]:
    return [sys.executable, "-m", "obsim.cli"]


def _log(msg: str) -> None:
    print(f"[study {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run_fits(jobs: dict[str, list[str]], parallel: int) -> None:
    """Runs ``obtrain fit`` command lines (name -> argv), ``parallel`` at a time; a failure
    names the run and its log."""
    pending = list(jobs.items())
    running: list[tuple[str, subprocess.Popen[bytes], Path, float]] = []
    failed: list[str] = []
    while pending or running:
        while pending and len(running) < max(1, parallel):
            name, argv = pending.pop(0)
            out = Path(argv[argv.index("--out") + 1])
            out.mkdir(parents=True, exist_ok=True)
            log = out / "fit.log"
            with log.open("wb") as fh:
                proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT)
            running.append((name, proc, out, time.time()))
        time.sleep(0.5)
        for item in list(running):
            name, proc, out, t0 = item
            if proc.poll() is None:
                continue
            running.remove(item)
            if proc.returncode != 0:
                failed.append(f"{name} (exit {proc.returncode}, log {out / 'fit.log'})")
            else:
                done = {"seconds": time.time() - t0, "argv": jobs[name][1:]}
                (out / runs.DONE).write_text(jsonfloat.dumps(done) + "\n")
                _log(f"fit {name}: {time.time() - t0:.0f} s")
    if failed:
        raise ExperimentInputError("fits failed: " + "; ".join(failed))


def _fit_argv(data: Path, config: Path, out: Path, overrides: list[str], threads: int) -> list[str]:
    argv = [*_obtrain(), "fit", "--data", str(data), "--config", str(config), "--out", str(out)]
    for o in overrides:
        argv += ["--set", o]
    return [*argv, "--threads", str(threads), "--no-progress"]


def _done(run: Path, argv: list[str]) -> bool:
    """A fit finished earlier with the same command line (config, overrides, data)."""
    path = run / runs.DONE
    if not path.is_file() or not runs.is_run(run):
        return False
    return bool(json.loads(path.read_text()).get("argv") == argv[1:])


def prepare_synthetic(cfg: StudyConfig, out: Path) -> tuple[Path, Path] | None:
    syn = cfg.synthetic
    if not syn:
        return None
    data = out / "synthetic" / "corpus"
    if not (data / "manifest.json").is_file():
        argv = [*_obsim(), "synthetic", "--out", str(data), "--seed", str(int(syn.get("seed", 0)))]
        for key in ("train", "val", "cal", "test", "candidates"):
            if key in syn:
                argv += [f"--{key}", str(int(syn[key]))]
        _log("obsim synthetic")
        subprocess.run(argv, check=True)
    run = out / "synthetic" / "run"
    argv = _fit_argv(data, Path(_req(syn, "train_config", f"{cfg.path} [synthetic]")), run, [], cfg.threads)
    if not _done(run, argv):
        run_fits({"synthetic": argv}, 1)
    return data, run


def prepare_corpus(spec: CorpusSpec, out: Path) -> Path:
    data = out / spec.name / "corpus"
    if not (data / "manifest.json").is_file():
        _log(f"obsim generate {spec.name}")
        subprocess.run(
            [
                *_obsim(),
                "generate",
                "--corpus",
                spec.corpus,
                "--config",
                str(spec.sim_config),
                "--out",
                str(data),
                "--workers",
                str(spec.workers),
                "--quiet",
            ],
            check=True,
        )
    return data


def study(config: Path, out: Path, only: tuple[str, ...] = ()) -> dict[str, Any]:
    """Runs the study; returns ``{corpus: {experiment: result}}`` and writes the results doc."""
    from obtrain.experiments import parse_experiments, run_experiments

    cfg = load_study_config(config)
    t0 = time.time()
    out.mkdir(parents=True, exist_ok=True)
    lock = (out / ".study.lock").open("w")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as exc:
        raise ExperimentInputError(f"{out}: another `obtrain study` is running on this folder") from exc
    timings: dict[str, float] = {}
    fits_run: dict[str, int] = {}
    fits_reused: dict[str, int] = {}
    syn = prepare_synthetic(cfg, out)
    timings["synthetic"] = time.time() - t0
    experiments = parse_experiments(",".join(only or cfg.experiments))
    plan = fit_plan(cfg)
    all_results: dict[str, Any] = {}
    for spec in cfg.corpora:
        t1 = time.time()
        data = prepare_corpus(spec, out)
        timings[f"{spec.name}/generate"] = time.time() - t1
        t1 = time.time()
        runs = out / spec.name / "runs"
        argvs = {
            name: _fit_argv(data, cfg.train_config, runs / name, overrides, cfg.threads)
            for name, overrides in plan.items()
        }
        jobs = {name: argv for name, argv in argvs.items() if not _done(runs / name, argv)}
        fits_run[spec.name], fits_reused[spec.name] = len(jobs), len(argvs) - len(jobs)
        _log(f"{spec.name}: {len(jobs)} fits, {cfg.parallel_fits} at a time")
        run_fits(jobs, cfg.parallel_fits)
        timings[f"{spec.name}/fit"] = time.time() - t1
        t1 = time.time()
        ev = dict(cfg.eval)
        ev["runs_dir"] = str(runs)
        ev["corpus_label"] = spec.name
        if syn is not None:
            ev["synthetic_data"], ev["synthetic_run"] = str(syn[0]), str(syn[1])
        ev["extra_seeds"] = [f"main-seed{s}" for s in cfg.seeds[1:]]
        res = out / spec.name / "results"
        all_results[spec.name] = run_experiments(runs / "main", data, experiments, res, ev)
        timings[f"{spec.name}/eval"] = time.time() - t1
        _log(f"{spec.name}: eval {timings[f'{spec.name}/eval']:.0f} s -> {res}")
    timings["total"] = time.time() - t0
    meta = {
        "study": cfg.name,
        "config": str(cfg.path),
        "scale": cfg.scale,
        "seeds": list(cfg.seeds),
        "threads": cfg.threads,
        "parallel_fits": cfg.parallel_fits,
        "cpu_count": os.cpu_count(),
        "timings_s": timings,
        "fits_run": fits_run,
        "fits_reused": fits_reused,
        "fit_scale": {name: fit_scale(cfg, name) for name in plan},
        "corpora": [spec.name for spec in cfg.corpora],
        "experiments": experiments,
    }
    (out / "study.json").write_text(jsonfloat.dumps(meta, indent=2) + "\n")
    from obtrain.experiments.report import write_results_doc

    doc = Path(str(cfg.results_doc).replace("{out}", str(out)))
    write_results_doc(out, doc, meta)
    _log(f"done in {timings['total']:.0f} s; {doc}")
    return all_results
