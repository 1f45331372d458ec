"""Calibration of reported confidences: does a map that says "90 % chair" hold 90 % chairs?

Expected calibration error (Guo et al., ICML 2017): bin predictions by confidence into equal-width
bins and average ``|accuracy - mean confidence|`` over the bins, weighted by their share of the
predictions. 0 is perfectly calibrated; an over-confident map that reports 1.0 everywhere scores
its error rate.
"""

from __future__ import annotations

import numpy as np

from chimera.errors import ChimeraError


def reliability_bins(
    prob: np.ndarray, correct: np.ndarray, bins: int = 10
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bin of equal width on [0, 1]: count, mean confidence, accuracy (NaN when empty)."""
    prob = np.asarray(prob, dtype=np.float64).reshape(-1)
    correct = np.asarray(correct, dtype=bool).reshape(-1)
    if prob.shape != correct.shape:
        raise ChimeraError(f"{prob.size} confidences for {correct.size} outcomes")
    if bins < 1:
        raise ChimeraError(f"calibration needs at least one bin, got {bins}")
    if prob.size and (not np.isfinite(prob).all() or prob.min() < 0 or prob.max() > 1):
        raise ChimeraError("confidences must be finite probabilities in [0, 1]")
    idx = np.minimum((prob * bins).astype(np.int64), bins - 1)  # 1.0 falls in the last bin
    count = np.bincount(idx, minlength=bins).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.bincount(idx, weights=prob, minlength=bins) / count
        acc = np.bincount(idx, weights=correct.astype(np.float64), minlength=bins) / count
    return count.astype(np.int64), conf, acc


def expected_calibration_error(prob: np.ndarray, correct: np.ndarray, bins: int = 10) -> float:
    """ECE of confidences ``prob`` (N,) for outcomes ``correct`` (N,) bool; NaN when N = 0."""
    count, conf, acc = reliability_bins(prob, correct, bins)
    n = count.sum()
    if n == 0:
        return float("nan")
    used = count > 0
    return float(np.sum(count[used] / n * np.abs(acc[used] - conf[used])))
