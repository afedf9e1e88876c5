"""Evaluation metrics (paper, "Evaluation Protocol").

- Pooled AUC over all executable pairs (rewards object recognition).
- Within-scene AUC: the AUC among one scene's executable candidates, averaged
  over scenes holding at least one success and one failure (named regression
  ``within_scene_auc``: object identity alone cannot raise it).
- Action response: the standard deviation of s across a scene's executable
  candidates, averaged over scenes with at least two (collapse to ~0 means the
  model emits one number per scene).

AUC is the Mann-Whitney statistic with ties counted one half.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.stats import rankdata


def auc(score: npt.ArrayLike, label: npt.ArrayLike) -> float:
    """Mann-Whitney AUC; NaN when only one class is present."""
    s = np.asarray(score, dtype=np.float64).ravel()
    y = np.asarray(label).astype(bool).ravel()
    n_pos = int(y.sum())
    n_neg = int(y.size - n_pos)
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    r = rankdata(s)
    return float((r[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def pooled_auc(
    s: npt.NDArray[np.floating], success: npt.NDArray[np.integer], executable: npt.NDArray[np.bool_]
) -> float:
    return auc(s[executable], success[executable])


def per_scene_auc(
    s: npt.NDArray[np.floating], success: npt.NDArray[np.integer], executable: npt.NDArray[np.bool_]
) -> npt.NDArray[np.float64]:
    """(S,) AUC among each scene's executable candidates; NaN for scenes without both labels."""
    out = np.full(s.shape[0], np.nan)
    for i in range(s.shape[0]):
        m = executable[i]
        y = success[i][m].astype(bool)
        if y.any() and not y.all():
            out[i] = auc(s[i][m], y)
    return out


def within_scene_auc(
    s: npt.NDArray[np.floating], success: npt.NDArray[np.integer], executable: npt.NDArray[np.bool_]
) -> tuple[float, int]:
    """(mean within-scene AUC, number of scenes with both labels); NaN when none."""
    per = per_scene_auc(s, success, executable)
    vals = per[np.isfinite(per)]
    return (float(vals.mean()) if vals.size else float("nan")), int(vals.size)


def best_accuracy(score: npt.ArrayLike, label: npt.ArrayLike) -> float:
    """Accuracy of the best threshold rule "success iff score > t" (t over every distinct
    score and -inf), the "Best acc." column of Table proxy; NaN on no pairs."""
    s = np.asarray(score, dtype=np.float64).ravel()
    y = np.asarray(label).astype(bool).ravel()
    if s.size == 0:
        return float("nan")
    order = np.argsort(s, kind="stable")
    s_sorted, y_sorted = s[order], y[order]
    # threshold below everything: all predicted success
    fails_below = np.concatenate([[0], np.cumsum(~y_sorted)])
    succ_above = np.concatenate([[int(y.sum())], int(y.sum()) - np.cumsum(y_sorted)])
    # cut only between distinct values (index k: the first k sorted scores are predicted failure)
    cut = np.concatenate([[True], s_sorted[1:] != s_sorted[:-1], [True]])
    correct = (fails_below + succ_above)[cut]
    return float(correct.max() / s.size)


def action_response(s: npt.NDArray[np.floating], executable: npt.NDArray[np.bool_]) -> float:
    """Mean over scenes of the std (divisor n) of s across executable candidates."""
    vals = [float(np.std(s[i][executable[i]])) for i in range(s.shape[0]) if executable[i].sum() >= 2]
    return float(np.mean(vals)) if vals else float("nan")
