"""Plots of a closed-loop run (``make demo``): ``python -m obsim.demo_plots RESULT.json OUT_DIR``.

Reads the JSON that ``obtrain closed-loop --out`` writes and draws, with
matplotlib's Agg backend:

- ``s_hist.png``: the final decision's s (the chosen or best candidate's
  mixture mean) of acted vs abstained scenes;
- ``alpha_trace.png``: the ACI level alpha_t carried by each decision, in
  decision order;
- ``outcome_by_verdict.png``: scenes per final verdict, acted scenes split
  into success and failure.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

from obdata.jsonfloat import decode


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def plot(result: dict[str, Any], out: Path) -> list[Path]:
    """Writes the three PNGs into ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    scenes = decode(result)["scenes"]  # "nan" (no decision value) back to a float
    paths = []

    fig, ax = plt.subplots(figsize=(5, 3.2))
    for verdict, colour in (("act", "tab:green"), ("abstain", "tab:grey")):
        vals = [
            s["s"] for s in scenes if s["verdict"] == verdict and s["s"] is not None and math.isfinite(s["s"])
        ]
        ax.hist(vals, bins=20, range=(0.0, 1.0), alpha=0.6, color=colour, label=f"{verdict} ({len(vals)})")
    ax.set_xlabel("s of the final decision")
    ax.set_ylabel("scenes")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "s_hist.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.2))
    alpha = [s["alpha_t"] for s in scenes]
    ax.plot(range(len(alpha)), alpha, color="tab:blue")
    ax.set_xlabel("scene")
    ax.set_ylabel("alpha_t (ACI)")
    fig.tight_layout()
    paths.append(out / "alpha_trace.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ok = sum(1 for s in scenes if s["verdict"] == "act" and s["success"])
    fail = sum(1 for s in scenes if s["verdict"] == "act" and not s["success"])
    abst = sum(1 for s in scenes if s["verdict"] == "abstain")
    rej = sum(1 for s in scenes if s["verdict"] == "rejected")
    ax.bar(["act"], [ok], color="tab:green", label="success")
    ax.bar(["act"], [fail], bottom=[ok], color="tab:red", label="failure")
    ax.bar(["abstain", "rejected"], [abst, rej], color="tab:grey")
    ax.set_ylabel("scenes")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "outcome_by_verdict.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m obsim.demo_plots RESULT.json OUT_DIR", file=sys.stderr)
        return 2
    for p in plot(json.loads(Path(args[0]).read_text()), Path(args[1])):
        print(f"plot -> {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
