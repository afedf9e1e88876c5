"""Where a run or a bundle came from: the git commit of the working tree (None outside a checkout).
Imported by :mod:`obtrain.fit` (the run folder's ``config.json``) and :mod:`obtrain.export` (the
bundle's ``manifest.json``), so neither imports the other for it."""

from __future__ import annotations

import subprocess


def git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


__all__ = ["git_commit"]
