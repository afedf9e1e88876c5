"""Where a run or a bundle came from: the git commit of the working tree (None outside a checkout).
Written into the run folder's ``config.json`` (:mod:`obtrain.fit`) and the bundle's ``manifest.json``
(:mod:`obdata.bundle`)."""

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
