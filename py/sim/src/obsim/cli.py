"""The ``obsim`` command: ``generate``, ``report``, ``synthetic``, ``compare-sensing``.

The sensor node of the closed loop sits a layer above (``obtrain closed-loop``: it needs the trained
encoder and the simulator).

Errors a user can cause (unknown corpus, missing asset, bad configuration,
a folder of another configuration) print one line ``obsim: error: ...`` and
exit with status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from obdata import jsonfloat
from obsim.config import ConfigError, load_config
from obsim.objects import AssetError, CorpusError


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
    return p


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
            print(jsonfloat.dumps(summary))
        elif args.command == "compare-sensing":
            from obsim.sensing_compare import CompareError, compare, format_comparison

            try:
                res = compare(args.on, args.off, bootstrap=args.bootstrap)
            except CompareError as e:
                raise ConfigError(str(e)) from None
            if args.out is not None:
                args.out.write_text(jsonfloat.dumps(res, indent=1) + "\n")
            print(format_comparison(res))
        elif args.command == "report":
            from obdata.dataset import DatasetError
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
            print(jsonfloat.dumps({"manifest": str(path)}))
    except (ConfigError, CorpusError, AssetError) as e:
        print(f"obsim: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
