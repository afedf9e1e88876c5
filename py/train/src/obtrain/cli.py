"""``obtrain``: command-line entry point of the training package."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from obdata import jsonfloat
from obtrain.config import HeadConfig, config_hash
from obtrain.export import export_head, fresh_head, load_checkpoint
from obtrain.infer import PATHS


def _widths(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(w) for w in text.split(",") if w.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated widths, got {text!r}") from exc
    if not widths or any(w <= 0 for w in widths):
        raise argparse.ArgumentTypeError(f"expected positive widths, got {text!r}")
    return widths


def _export_head(args: argparse.Namespace) -> int:
    if args.checkpoint is not None:
        model, chash = load_checkpoint(args.checkpoint)
    else:
        config = HeadConfig(
            latent_dim=args.latent_dim,
            hidden=args.hidden,
            action_layers=args.action_layers or (),
            trunk_layers=args.trunk_layers or (),
        )
        model = fresh_head(config, args.seed)
        chash = config_hash({"fresh_head": config.to_dict(), "seed": args.seed})
    out = export_head(model, args.out, chash)
    print(f"head: {model.n_parameters():,} parameters (d={model.config.latent_dim}) -> {out}")
    return 0


def _fit(args: argparse.Namespace) -> int:
    from obtrain.config import load_fit_config
    from obtrain.fit import TrainingDiverged, fit

    config = load_fit_config(args.config, args.set)
    try:
        result = fit(
            args.data,
            config,
            args.out,
            resume=args.resume,
            threads=args.threads,
            init_weights=args.init_weights,
            progress=not args.no_progress,
        )
    except TrainingDiverged as exc:
        print(f"obtrain fit: {exc}", file=sys.stderr)
        return 3
    if int(os.environ.get("RANK", "0")) == 0 and result.history:
        last = result.history[-1]
        print(
            f"fit: {len(result.history)} epochs -> {args.out}; val within-scene AUC "
            f"{last['val_within_auc']}, pooled {last['val_pooled_auc']}, R {last['val_R_nats']} nats"
        )
    return 0


def _export(args: argparse.Namespace) -> int:
    from obtrain.export import export_bundle

    out = export_bundle(args.run, args.out)
    print(f"bundle -> {out}")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from obtrain.calibrate import calibrate_bundle

    cal = calibrate_bundle(
        args.bundle, args.data, args.fold, args.alpha, args.protocol, args.seed, args.k, args.views
    )
    print(
        f"calibration: protocol {cal.protocol}, n = {cal.n}, alpha = {cal.alpha}, rank {cal.rank}, "
        f"q_hat = {cal.q_hat:.6f} -> {args.bundle / 'calibration.json'}"
    )
    return 0


def _score(args: argparse.Namespace) -> int:
    from obtrain.score import score_command

    result = score_command(args.bundle, args.data, args.fold, args.k, args.seed, args.out, args.scores_out)
    print(jsonfloat.dumps(result))
    return 0


def _baseline(args: argparse.Namespace) -> int:
    from obtrain.data import load_dataset
    from obtrain.score import baseline_scores, fold_metrics

    ds = load_dataset(args.data, ("train", args.fold))
    fold = ds.folds[args.fold]
    s = baseline_scores(args.kind, ds.folds["train"], fold, args.seed)
    from obdata.jsonfloat import dumps

    print(dumps({"baseline": args.kind, "fold": args.fold, **fold_metrics(s, fold)}))
    return 0


def _acquisition(args: argparse.Namespace) -> int:
    import torch

    from obtrain.acquisition import load_acquisition_config, train_and_export

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    result = train_and_export(args.bundle, args.data, load_acquisition_config(args.config))
    r = result.report
    print(
        f"acquisition: {r['rows']} rows ({r['scenes']} scenes x {r['n_viewpoints']} viewpoints), "
        f"train MSE {r['train_mse']:.3e} (R^2 {r['train_r2']}), IG_true rms {r['target_rms']:.3e}, "
        f"{100 * r['negative_target_fraction']:.1f}% negative -> {args.bundle}"
    )
    return 0


def _sense_threshold(args: argparse.Namespace) -> int:
    from obtrain.sensing import SENSING_JSON, node_config_with_tau_u, sense_threshold, write_sensing_record

    result = sense_threshold(args.bundle, args.data, args.fold, args.quantile, args.k, args.seed, args.views)
    write_sensing_record(args.bundle, result)
    result["bundle_record"] = str(args.bundle / SENSING_JSON)
    if args.out is not None:
        if args.node_config is None:
            raise SystemExit("obtrain: error: --out needs --node-config (the node config to copy)")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(node_config_with_tau_u(args.node_config, result["tau_u"]))
        result["node_config"] = str(args.out)
    print(jsonfloat.dumps(result))
    return 0


def _eval_table(path: Path) -> dict[str, object]:
    """The ``[eval]`` table of a study config, or of a file that holds only an ``[eval]`` table
    (e.g. configs/eval/e6-ring.toml); unknown keys are refused naming the file."""
    import tomllib

    from obtrain.experiments.common import EvalConfig, ExperimentInputError
    from obtrain.experiments.study import load_study_config

    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ExperimentInputError(f"{path}: {e}") from None
    if set(raw) != {"eval"}:
        return dict(load_study_config(path).eval)
    try:
        EvalConfig.from_dict(raw["eval"])
    except ExperimentInputError as e:
        raise ExperimentInputError(f"{path}: {e}") from None
    return dict(raw["eval"])


def _eval(args: argparse.Namespace) -> int:
    from obtrain.experiments import parse_experiments, run_experiments

    cfg: dict[str, object] = {}
    if args.config is not None:
        cfg.update(_eval_table(args.config))
    if args.runs_dir is not None:
        cfg["runs_dir"] = str(args.runs_dir)
    if args.synthetic_data is not None:
        cfg["synthetic_data"] = str(args.synthetic_data)
    if args.synthetic_run is not None:
        cfg["synthetic_run"] = str(args.synthetic_run)
    if args.bootstrap is not None:
        cfg["bootstrap"] = args.bootstrap
    results = run_experiments(args.run, args.data, parse_experiments(args.experiments), args.out, cfg)
    for exp in results:
        print(f"eval: {exp} -> {args.out / (exp + '.json')}")
    return 0


def _study(args: argparse.Namespace) -> int:
    from obtrain.experiments import parse_experiments
    from obtrain.experiments.study import study

    only = tuple(parse_experiments(args.experiments)) if args.experiments else ()
    study(args.config, args.out, only)
    return 0


def _results_doc(args: argparse.Namespace) -> int:
    from obtrain.experiments.report import write_results_doc

    meta = json.loads((args.study / "study.json").read_text())
    write_results_doc(args.study, args.out, meta)
    print(f"results doc -> {args.out}")
    return 0


def _closed_loop(args: argparse.Namespace) -> int:
    from obsim.config import load_config
    from obtrain.closed_loop import run_closed_loop, summary_text

    res = run_closed_loop(
        Path(args.bundle),
        load_config(args.config),
        args.scenes,
        corpus=args.corpus,
        seed=args.seed,
        prefix=args.prefix,
        views=args.views,
        node_candidates=args.node_candidates,
        spawn_node=Path(args.spawn_node) if args.spawn_node else None,
        node_config=Path(args.node_config),
        node_log=Path(args.node_log) if args.node_log else None,
        out=Path(args.out) if args.out else None,
        timeout_s=args.timeout,
        threads=args.threads,
        progress=not args.quiet,
        probe_feedback=args.probe_feedback,
        encoder_path=args.encoder_path,
    )
    print(summary_text(res["summary"]))
    print(jsonfloat.dumps(res["summary"]))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="obtrain", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("export-head", help="write head.safetensors + head.json (+ manifest.json)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="training checkpoint to export")
    src.add_argument("--seed", type=int, help="export a seeded fresh (untrained) head instead")
    p.add_argument("--out", type=Path, required=True, help="bundle folder")
    p.add_argument("--latent-dim", type=int, default=64)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--action-layers", type=_widths, default=None, help="e.g. 256,256")
    p.add_argument("--trunk-layers", type=_widths, default=None, help="e.g. 256,256")
    p.set_defaults(func=_export_head)

    p = sub.add_parser("fit", help="train encoder + head (Algorithm 1)")
    p.add_argument("--data", type=Path, required=True, help="dataset folder (docs/dataset.md)")
    p.add_argument("--config", type=Path, default=None, help="TOML config (configs/train/*.toml)")
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a key")
    p.add_argument("--resume", action="store_true", help="continue from RUN/checkpoint.pt")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--init-weights", type=Path, default=None, help="local torchvision ResNet-18 state dict")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_fit)

    p = sub.add_parser("export", help="write the bundle (head, encoder, manifest) of a run")
    p.add_argument("--run", type=Path, required=True, help="run folder or checkpoint")
    p.add_argument("--out", type=Path, required=True, help="bundle folder")
    p.set_defaults(func=_export)

    p = sub.add_parser("calibrate", help="conformal calibration of a bundle (writes calibration.json)")
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--fold", default="cal")
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument(
        "--protocol", choices=("one-per-scene", "all-pairs", "selected-action"), default="one-per-scene"
    )
    p.add_argument("--seed", type=int, default=0, help="candidate choice and latent-noise seed")
    p.add_argument("--k", type=int, default=8, help="latent samples K")
    p.add_argument(
        "--views",
        default="encoder",
        help="view set per calibration scene: 'encoder' (its training set, default), N (the first N "
        "ring views) or 'policy' (first view, plus alpha_omega's view where U > tau_u; needs the "
        "acquisition files and sensing.json)",
    )
    p.set_defaults(func=_calibrate)

    p = sub.add_parser(
        "acquisition", help="train alpha_omega (Eq. acq) on the training fold's look-ahead into a bundle"
    )
    p.add_argument("--bundle", type=Path, required=True, help="bundle folder (head + encoder)")
    p.add_argument("--data", type=Path, required=True, help="MuJoCo dataset folder (stored ring views)")
    p.add_argument(
        "--config", type=Path, default=None, help="TOML with [acquisition] (configs/train/acquisition.toml)"
    )
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.set_defaults(func=_acquisition)

    p = sub.add_parser(
        "sense-threshold",
        help="a node tau_u the deployed ambiguity reaches: a quantile of U (first view) on a fold, "
        'recorded in the bundle\'s sensing.json (node config: tau_u = "bundle")',
    )
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--fold", default="cal")
    p.add_argument("--quantile", type=float, default=0.75, help="U quantile (about 1 - q of scenes sense)")
    p.add_argument("--k", type=int, default=32, help="the node's latent samples K")
    p.add_argument("--seed", type=int, default=0, help="the node's seed")
    p.add_argument("--views", type=int, default=1, help="the closed loop's first view set (--views)")
    p.add_argument("--node-config", type=Path, default=None, help="node TOML to copy with this tau_u")
    p.add_argument("--out", type=Path, default=None, help="where the copy goes")
    p.set_defaults(func=_sense_threshold)

    p = sub.add_parser("score", help="score a fold through the Rust head; metrics as JSON")
    p.add_argument("--bundle", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--fold", default="test")
    p.add_argument("--k", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="metrics JSON file")
    p.add_argument("--scores-out", type=Path, default=None, help="npz of s, v, mu, logvar")
    p.set_defaults(func=_score)

    p = sub.add_parser("eval", help="the study's experiments E1-E9: results/<EN>.json and PNG figures")
    p.add_argument(
        "--run", type=Path, required=True, help="run folder (checkpoint.pt) or bundle of the model"
    )
    p.add_argument("--data", type=Path, required=True, help="dataset folder (test/cal folds)")
    p.add_argument("--experiments", default="E1,E2,E3", help="comma-separated ids, or 'all'")
    p.add_argument("--out", type=Path, default=Path("results"), help="results folder")
    p.add_argument("--config", type=Path, default=None, help="study config (configs/study/*.toml): [eval]")
    p.add_argument("--runs-dir", type=Path, default=None, help="folder of variant runs (DIR/<variant>)")
    p.add_argument("--synthetic-data", type=Path, default=None, help="obsim synthetic corpus (E3)")
    p.add_argument("--synthetic-run", type=Path, default=None, help="run/bundle trained on it (E3)")
    p.add_argument("--bootstrap", type=int, default=None, help="bootstrap resamples (0 = no intervals)")
    p.set_defaults(func=_eval)

    p = sub.add_parser("study", help="the study from configs/study/*.toml: corpora, fits, eval, results doc")
    p.add_argument("--config", type=Path, required=True, help="configs/study/{small,study,paper}.toml")
    p.add_argument("--out", type=Path, required=True, help="study folder (resumed: finished fits are kept)")
    p.add_argument("--experiments", default=None, help="only these experiments (default: the config's)")
    p.set_defaults(func=_study)

    p = sub.add_parser("results-doc", help="write the results page (docs/results.md) from a study folder")
    p.add_argument("--study", type=Path, required=True, help="study folder (study.json, <corpus>/results)")
    p.add_argument("--out", type=Path, required=True, help="markdown file")
    p.set_defaults(func=_results_doc)

    p = sub.add_parser("baseline", help="random / majority baselines on a fold")
    p.add_argument("--kind", choices=("random", "majority"), required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--fold", default="test")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_baseline)

    c = sub.add_parser(
        "closed-loop", help="the sensor node: fresh MuJoCo scenes against a decision node over iceoryx2"
    )
    c.add_argument("--bundle", required=True, help="bundle folder with encoder, head and calibration")
    c.add_argument("--scenes", type=int, required=True)
    c.add_argument(
        "--prefix", default=None, help="service prefix (default: 'default', or unique with --spawn-node)"
    )
    c.add_argument("--seed", type=int, default=0, help="scene i: SeedSequence([seed, 4, i])")
    c.add_argument("--corpus", default="procedural", help="'procedural' (default) or 'libero:DIR'")
    c.add_argument(
        "--config", default="configs/sim/tiny.toml", help="sim config (camera, scene prior, rollout)"
    )
    c.add_argument("--views", type=int, default=1, help="ring cameras in the first view set (default 1)")
    c.add_argument("--node-candidates", action="store_true", help="send n_cand = 0: the node samples rho")
    c.add_argument(
        "--spawn-node", default=None, help="decision-node binary to start (and SIGTERM at the end)"
    )
    c.add_argument("--node-config", default="configs/node.toml", help="node config for --spawn-node")
    c.add_argument("--node-log", default=None, help="MCAP log of the spawned node")
    c.add_argument("--out", default=None, help="write the summary and per-scene records as JSON")
    c.add_argument("--timeout", type=float, default=30.0, help="bounded waits, seconds (default 30)")
    c.add_argument(
        "--threads",
        "--torch-threads",
        dest="threads",
        type=int,
        default=1,
        help="torch threads of the encoder (default 1)",
    )
    c.add_argument(
        "--encoder-path",
        default="auto",
        choices=("auto", *PATHS),
        help="the encoder's inference path (obtrain.infer; default auto: the fastest measured at start, "
        "bf16 only on a CPU with native bf16)",
    )
    c.add_argument("--quiet", action="store_true", help="no per-scene lines on stderr")
    c.add_argument(
        "--probe-feedback",
        action="store_true",
        help="send feedback with the PROBE flag (the node assimilates it, Eq. tta; docs/sensing.md)",
    )
    c.set_defaults(func=_closed_loop)
    return parser


def main(argv: list[str] | None = None) -> int:
    from obtrain.config import ConfigError
    from obtrain.data import DatasetError
    from obtrain.encoder import EncoderLoadError, InitWeightsError
    from obtrain.experiments import UnknownExperimentError
    from obtrain.experiments.common import ExperimentInputError

    errors: tuple[type[Exception], ...] = (
        ConfigError,
        DatasetError,
        InitWeightsError,
        EncoderLoadError,
        UnknownExperimentError,
        ExperimentInputError,
    )
    args = build_parser().parse_args(argv)
    if args.command == "closed-loop":  # the one command above the simulator (obtrain.closed_loop)
        os.environ.setdefault("MUJOCO_GL", "egl")
        from obsim.config import ConfigError as SimConfigError
        from obsim.objects import AssetError, CorpusError
        from obtrain.closed_loop import ClosedLoopError

        errors = (*errors, SimConfigError, CorpusError, AssetError, ClosedLoopError, ValueError)
    try:
        code: int = args.func(args)
    except errors as exc:
        print(f"obtrain {args.command}: {exc}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    sys.exit(main())
