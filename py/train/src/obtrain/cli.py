"""``obtrain``: command-line entry point of the training package."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from obtrain.config import HeadConfig, config_hash
from obtrain.export import export_head, fresh_head, load_checkpoint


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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    code: int = args.func(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
