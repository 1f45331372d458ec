"""Sparse stereo matching along rectified rows with a real validity test.

Kimera matches a template with min-max-normalised SQDIFF and then tests the normalised minimum
against a tolerance -- which is always 0, so every match is accepted. Here each left keypoint is
matched by zero-mean normalised cross-correlation (ZNCC) over the whole disparity range of the
configured depth interval, and a match is kept only if

* the left patch has texture (its standard deviation exceeds ``min_texture_std``),
* the best ZNCC exceeds ``min_ncc``,
* no other local ZNCC peak comes within ``uniqueness_margin`` of it (repetitive texture),
* matching the right patch back along the left row lands within ``lr_tolerance_px`` of the
  keypoint (left-right consistency: occlusions, half-occluded borders),
* the parabola-refined disparity lies inside the depth range.

Patches are sampled bilinearly at the keypoint's sub-pixel position, so the disparity is measured
relative to the exact keypoint. The kernel is compiled with numba (cached on disk).
"""

from __future__ import annotations

import enum

import numba
import numpy as np


class StereoStatus(enum.IntEnum):
    VALID = 0
    OUT_OF_IMAGE = 1
    LOW_TEXTURE = 2
    LOW_SCORE = 3
    AMBIGUOUS = 4
    LEFT_RIGHT_MISMATCH = 5
    OUT_OF_DEPTH_RANGE = 6


@numba.njit(cache=True, fastmath=True, nogil=True)
def _sample_rows(img, x0, y0, n_rows, n_cols, out):
    """Bilinear samples img(x0 + c, y0 + r); the caller guarantees the support is inside img."""
    ix = int(np.floor(x0))
    iy = int(np.floor(y0))
    ax = x0 - ix
    ay = y0 - iy
    w00 = (1.0 - ax) * (1.0 - ay)
    w01 = ax * (1.0 - ay)
    w10 = (1.0 - ax) * ay
    w11 = ax * ay
    for r in range(n_rows):
        for c in range(n_cols):
            out[r, c] = (
                w00 * img[iy + r, ix + c]
                + w01 * img[iy + r, ix + c + 1]
                + w10 * img[iy + r + 1, ix + c]
                + w11 * img[iy + r + 1, ix + c + 1]
            )


@numba.njit(cache=True, fastmath=True, nogil=True)
def _zncc_scan(patch, strip, n_disp, scores, cross):
    """scores[k] = ZNCC(patch, strip[:, k:k+w]); patch must already be zero-mean, unit-norm.

    Window sums and sums of squares slide along the strip (column sums), so only the
    cross-correlation costs h * w per disparity; it is accumulated for all disparities at once
    (one multiply-add along the strip per patch pixel, which vectorizes), into the scratch
    ``cross`` (at least ``n_disp`` long)."""
    h, w = patch.shape
    n = h * w
    n_cols = n_disp - 1 + w
    col_s = np.zeros(n_cols)
    col_s2 = np.zeros(n_cols)
    for r in range(h):
        for c in range(n_cols):
            x = strip[r, c]
            col_s[c] += x
            col_s2[c] += x * x
    for k in range(n_disp):
        cross[k] = 0.0
    for r in range(h):
        for c in range(w):
            p = patch[r, c]
            for k in range(n_disp):
                cross[k] += p * strip[r, k + c]
    s = 0.0
    s2 = 0.0
    for c in range(w):
        s += col_s[c]
        s2 += col_s2[c]
    for k in range(n_disp):
        if k > 0:
            s += col_s[k + w - 1] - col_s[k - 1]
            s2 += col_s2[k + w - 1] - col_s2[k - 1]
        var = s2 - s * s / n
        scores[k] = cross[k] / np.sqrt(var) if var > 1e-6 * n else 0.0


@numba.njit(cache=True, fastmath=True, nogil=True)
def _normalise(patch, min_std):
    """Zero-mean, unit-norm in place; returns False for a textureless patch."""
    h, w = patch.shape
    n = h * w
    mean = patch.sum() / n
    ss = 0.0
    for r in range(h):
        for c in range(w):
            patch[r, c] -= mean
            ss += patch[r, c] * patch[r, c]
    if np.sqrt(ss / n) < min_std:
        return False
    norm = np.sqrt(ss)
    for r in range(h):
        for c in range(w):
            patch[r, c] /= norm
    return True


@numba.njit(cache=True, fastmath=True, nogil=True)
def _best_peak(scores, lo, hi):
    """Index of the maximum in scores[lo:hi+1] and the best other local maximum's score."""
    best = lo
    for k in range(lo, hi + 1):
        if scores[k] > scores[best]:
            best = k
    second = -1.0
    for k in range(lo, hi + 1):
        if k == best or abs(k - best) <= 1:
            continue
        left_ok = k == lo or scores[k] >= scores[k - 1]
        right_ok = k == hi or scores[k] >= scores[k + 1]
        if left_ok and right_ok and scores[k] > second:
            second = scores[k]
    return best, second


@numba.njit(cache=True, nogil=True)
def _match_kernel(
    left,
    right,
    pts,
    half_w,
    half_h,
    d_min,
    d_max,
    min_ncc,
    margin,
    lr_tol,
    min_std,
    check_lr,
    out_uR,
    out_score,
    out_status,
):
    """Per keypoint: ZNCC scan, validity tests, sub-pixel disparity. Status codes written to
    ``out_status`` are the :class:`StereoStatus` values (numba cannot use the enum)."""
    H, W = left.shape
    h = 2 * half_h + 1
    w = 2 * half_w + 1
    d_lo = max(int(np.floor(d_min)), 0)
    d_hi_cfg = int(np.ceil(d_max))
    patch = np.empty((h, w))
    back = np.empty((h, w))
    strip = np.empty((h, d_hi_cfg - d_lo + 3 + w))
    scores = np.empty(d_hi_cfg - d_lo + 3)
    lstrip = np.empty((h, d_hi_cfg - d_lo + 3 + w))
    lscores = np.empty(d_hi_cfg - d_lo + 3)
    cross = np.empty(d_hi_cfg - d_lo + 3)
    for i in range(pts.shape[0]):
        u = pts[i, 0]
        v = pts[i, 1]
        out_uR[i] = np.nan
        out_score[i] = np.nan
        x_first = u - half_w
        y_first = v - half_h
        if not (x_first >= 0.0 and x_first + w < W - 1 and y_first >= 0.0 and y_first + h < H - 1):
            out_status[i] = 1
            continue
        # Disparities d_lo-1 .. d_hi+1 (one extra on each side for the parabola), right columns
        # must stay inside the image.
        d_hi = min(d_hi_cfg, int(np.floor(x_first)) - 1)
        if d_hi < d_lo + 1:
            out_status[i] = 1
            continue
        _sample_rows(left, x_first, y_first, h, w, patch)
        if not _normalise(patch, min_std):
            out_status[i] = 2
            continue
        n_scan = d_hi - d_lo + 3
        # strip column k holds the right image at u - (d_hi + 1) + k - half_w, i.e. disparity
        # d = d_hi + 1 - k for the window starting at k.
        _sample_rows(right, x_first - (d_hi + 1), y_first, h, n_scan - 1 + w, strip)
        _zncc_scan(patch, strip, n_scan, scores, cross)
        # Valid disparities d_lo..d_hi are scan indices 1..n_scan-2.
        kb, second = _best_peak(scores, 1, n_scan - 2)
        best = scores[kb]
        out_score[i] = best
        if best < min_ncc:
            out_status[i] = 3
            continue
        if second > best - margin:
            out_status[i] = 4
            continue
        if scores[kb - 1] > best or scores[kb + 1] > best:
            # Still climbing at the end of the searched range: the true peak lies beyond it
            # (depth out of range, or the match would leave the image).
            out_status[i] = 6
            continue
        d_int = d_hi + 1 - kb
        if check_lr:
            # Right patch at the match, scanned along the left row over the same disparities.
            for r in range(h):
                for c in range(w):
                    back[r, c] = strip[r, kb + c]
            if not _normalise(back, min_std):
                out_status[i] = 2
                continue
            xr = x_first - d_int
            # lstrip column k holds the left image at xr + (d_lo - 1) + k: disparity d_lo - 1 + k.
            n_l = min(d_hi_cfg + 1, W - 2 - w - int(np.ceil(xr))) - (d_lo - 1) + 1
            if n_l < 3:
                out_status[i] = 1
                continue
            _sample_rows(left, xr + d_lo - 1, y_first, h, n_l - 1 + w, lstrip)
            _zncc_scan(back, lstrip, n_l, lscores, cross)
            kl = 1
            for k in range(1, n_l - 1):
                if lscores[k] > lscores[kl]:
                    kl = k
            if abs((d_lo - 1 + kl) - d_int) > lr_tol:
                out_status[i] = 5
                continue
        # Parabolic sub-pixel refinement of the ZNCC peak (disparity grows as k shrinks).
        sm = scores[kb - 1]
        sp = scores[kb + 1]
        denom = sm - 2.0 * best + sp
        delta = 0.0
        if denom < -1e-12:
            delta = 0.5 * (sm - sp) / denom
            delta = min(max(delta, -0.5), 0.5)
        d = d_int - delta
        if d < d_min or d > d_max:
            out_status[i] = 6
            continue
        out_uR[i] = u - d
        out_status[i] = 0


def match_stereo(
    left_rect: np.ndarray,
    right_rect: np.ndarray,
    pts: np.ndarray,
    *,
    min_disparity: float,
    max_disparity: float,
    patch_half_width: int = 10,
    patch_half_height: int = 3,
    min_ncc: float = 0.85,
    uniqueness_margin: float = 0.05,
    lr_tolerance_px: float = 1.0,
    min_texture_std: float = 2.0,
    left_right_check: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match rectified-left keypoints (N, 2) into the rectified right image.

    Returns ``(uR, score, status)``: right column (NaN when invalid), best ZNCC (NaN when not
    computed) and :class:`StereoStatus` codes (int8), each of shape (N,).
    """
    pts = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 2)
    n = len(pts)
    uR = np.full(n, np.nan)
    score = np.full(n, np.nan)
    status = np.full(n, StereoStatus.OUT_OF_IMAGE, dtype=np.int8)
    if n == 0:
        return uR, score, status
    if left_rect.shape != right_rect.shape or left_rect.ndim != 2:
        raise ValueError(
            f"stereo images must be single-channel and equal in size, got {left_rect.shape} "
            f"and {right_rect.shape}"
        )
    _match_kernel(
        np.ascontiguousarray(left_rect),
        np.ascontiguousarray(right_rect),
        pts,
        int(patch_half_width),
        int(patch_half_height),
        float(min_disparity),
        float(max_disparity),
        float(min_ncc),
        float(uniqueness_margin),
        float(lr_tolerance_px),
        float(min_texture_std),
        bool(left_right_check),
        uR,
        score,
        status,
    )
    return uR, score, status
