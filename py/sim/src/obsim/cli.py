"""The ``obsim`` command: ``generate``, ``report``, ``synthetic``, ``closed-loop``.

Errors a user can cause (unknown corpus, missing asset, bad configuration,
a folder of another configuration) print one line ``obsim: error: ...`` and
exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from obsim.config import ConfigError, load_config
from obsim.objects import AssetError, CorpusError

#: ``--encoder-path``: ``auto`` and obtrain.infer.PATHS, spelled out here so that parsing the command
#: line does not import torch (a test checks the two agree).
ENCODER_PATH_CHOICES: tuple[str, ...] = (
    "auto",
    "eager",
    "fp32",
    "fp32-cl",
    "bf16",
    "bf16-cl",
    "fp32-cl-compiled",
    "bf16-cl-compiled",
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="obsim", description="outcome-bottleneck MuJoCo corpus and synthetic oracle"
    )
    sub = p.add_subparsers(dest="command", required=True)
    g = sub.add_parser("generate", help="MuJoCo dataset shards (docs/dataset.md)")
    g.add_argument("--corpus", default="procedural", help="'procedural' (default) or 'libero:DIR'")
    g.add_argument("--config", required=True, help="configs/sim/tiny.toml or configs/sim/paper.toml")
    g.add_argument("--out", required=True, help="output folder (resumed when it exists)")
    g.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    g.add_argument("--shard", default="0/1", help="i/N: only the shards with global index i mod N")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    r = sub.add_parser("report", help="per-object rates, two-tier table, contact sheet")
    r.add_argument("dir")
    s = sub.add_parser("synthetic", help="synthetic-oracle dataset (docs/sim.md, 'Synthetic oracle')")
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--candidates", type=int, default=8)
    s.add_argument("--train", type=int, default=8000)
    s.add_argument("--val", type=int, default=1000)
    s.add_argument("--cal", type=int, default=2000)
    s.add_argument("--test", type=int, default=64000)
    s.add_argument("--shard-size", type=int, default=8000)
    s.add_argument(
        "--views", type=int, default=1, help="1: one full view (default); V >= 2: the ring variant"
    )
    cs = sub.add_parser(
        "compare-sensing",
        help="closed-loop results with sensing on and off, paired by scene (docs/sensing.md)",
    )
    cs.add_argument("on", type=Path, help="closed-loop --out of the run with sense_budget >= 1")
    cs.add_argument("off", type=Path, help="closed-loop --out of the same scenes with sense_budget = 0")
    cs.add_argument("--bootstrap", type=int, default=1000, help="scene resamples of the intervals")
    cs.add_argument("--out", type=Path, default=None, help="write the comparison JSON here")
    c = sub.add_parser("closed-loop", help="fresh scenes against a decision node over iceoryx2")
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
        choices=ENCODER_PATH_CHOICES,
        help="the encoder's inference path (obtrain.infer; default auto: the fastest measured at start, "
        "bf16 only on a CPU with native bf16)",
    )
    c.add_argument("--quiet", action="store_true", help="no per-scene lines on stderr")
    c.add_argument(
        "--probe-feedback",
        action="store_true",
        help="send feedback with the PROBE flag (the node assimilates it, Eq. tta; docs/sensing.md)",
    )
    return p


def _closed_loop(args: argparse.Namespace) -> None:
    from pathlib import Path

    from obsim.closed_loop import ClosedLoopError, run_closed_loop, summary_text

    try:
        cfg = load_config(args.config)
        res = run_closed_loop(
            Path(args.bundle),
            cfg,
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
    except (ClosedLoopError, ValueError) as e:
        raise ConfigError(str(e)) from None
    print(summary_text(res["summary"]))
    print(json.dumps(res["summary"]))


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``obsim`` script; returns the exit status."""
    args = _parser().parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        if args.command == "generate":
            from obsim.generate import GenerateError, generate, parse_shard

            try:
                cfg = load_config(args.config)
                summary = generate(
                    args.corpus,
                    cfg,
                    args.out,
                    workers=args.workers,
                    shard=parse_shard(args.shard),
                    progress=not args.quiet,
                )
            except GenerateError as e:
                raise ConfigError(str(e)) from None
            print(json.dumps(summary))
        elif args.command == "closed-loop":
            _closed_loop(args)
        elif args.command == "compare-sensing":
            from obsim.sensing_compare import CompareError, compare, format_comparison

            try:
                res = compare(args.on, args.off, bootstrap=args.bootstrap)
            except CompareError as e:
                raise ConfigError(str(e)) from None
            if args.out is not None:
                args.out.write_text(json.dumps(res, indent=1) + "\n")
            print(format_comparison(res))
        elif args.command == "report":
            from obsim.dataset import DatasetError
            from obsim.report import report

            try:
                report(args.dir)
            except DatasetError as e:
                raise ConfigError(str(e)) from None
        else:
            from obsim.synthetic import generate_synthetic

            folds = {"train": args.train, "val": args.val, "cal": args.cal, "test": args.test}
            try:
                path = generate_synthetic(
                    args.out, folds, args.seed, args.candidates, args.shard_size, views=args.views
                )
            except ValueError as e:
                raise ConfigError(str(e)) from None
            print(json.dumps({"manifest": str(path)}))
    except (ConfigError, CorpusError, AssetError) as e:
        print(f"obsim: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
