"""Stereo observations whose patch straddles a depth edge, found by splitting the patch.

A corner at an occlusion boundary (a shelf's edge against the far wall) is no fixed 3D point:
its stereo match mixes the two surfaces and lands between them, nearer than the motion of the
track says (tuning warehouse 9310, against depth0: disparity +0.48 px on average where the depth
changes within 3 px of the corner, +0.01 px elsewhere). The smoother then reconciles "near by
stereo, far by parallax" by shrinking the translation: every warehouse came out 0.4-1.6 % too
small. Each half (left, right, top, bottom) of the patch around the left corner is matched on
its own around the found disparity; halves that prefer disparities more than
``vio.backend.stereo_edge_jump_px`` apart, or a textured half that matches nowhere near it, mark
the observation, whose right-image measurement the backend then drops (the left one stays, a
bearing). The thresholds are read from ``BackendConfig`` only, so tests and runs agree.
"""

from __future__ import annotations

import numpy as np

from chimera.vio.config import BackendConfig


def _rows(img: np.ndarray, x0: np.ndarray, y: np.ndarray, hh: int, width: int) -> np.ndarray:
    """(n, 2hh+1, width) float32 pixels of ``img`` from integer column ``x0``, rows y-hh..y+hh
    (indices clipped to the image)."""
    h, w = img.shape
    rows = np.clip(y[:, None] + np.arange(-hh, hh + 1)[None, :], 0, h - 1)
    cols = np.clip(x0[:, None] + np.arange(width)[None, :], 0, w - 1)
    return img[rows[:, :, None], cols[:, None, :]].astype(np.float32)


def depth_edge_mask(
    left: np.ndarray | None,
    right: np.ndarray | None,
    meas: np.ndarray,
    config: BackendConfig | None = None,
    half_width: int = 7,
    half_height: int = 3,
) -> np.ndarray:
    """True for the rows of ``meas`` (rectified (uL, uR, v)) whose stereo patch straddles a
    depth edge: halves apart by more than ``stereo_edge_jump_px`` and ``stereo_edge_jump_rel`` x
    the disparity, or a textured half matching below ``stereo_edge_min_ncc`` within
    +-``stereo_edge_search_px`` (the keys of ``config``, default ``BackendConfig()``: the
    thresholds have one source, the config). Rows without a right measurement, or without
    images, are False."""
    cfg = config or BackendConfig()
    s, jump_px, jump_rel = (
        cfg.stereo_edge_search_px,
        cfg.stereo_edge_jump_px,
        cfg.stereo_edge_jump_rel,
    )
    min_ncc, min_std = cfg.stereo_edge_min_ncc, cfg.stereo_edge_min_std
    meas = np.asarray(meas, dtype=float)
    out = np.zeros(len(meas), dtype=bool)
    if left is None or right is None or len(meas) == 0:
        return out
    idx = np.flatnonzero(np.isfinite(meas[:, 1]) & np.isfinite(meas[:, 0]))
    if len(idx) == 0:
        return out
    hw, hh = half_width, half_height
    n = len(idx)
    uL, uR = meas[idx, 0], meas[idx, 1]
    y = np.rint(meas[idx, 2]).astype(np.intp)  # rectified: the same row in both images
    # left patch at uL: linear interpolation between two integer-column strips
    xl = np.floor(uL).astype(np.intp)
    fl = (uL - xl).astype(np.float32)[:, None, None]
    strip = _rows(left, xl - hw, y, hh, 2 * hw + 2)
    L = (1 - fl) * strip[:, :, :-1] + fl * strip[:, :, 1:]  # (n, h, 2hw+1)
    # right strip covering every searched offset: column j of offset o is uR - o + (j - hw)
    xr = np.floor(uR).astype(np.intp)
    fr = (uR - xr).astype(np.float32)[:, None, None]
    strip = _rows(right, xr - hw - s, y, hh, 2 * hw + 2 * s + 2)
    Rw = (1 - fr) * strip[:, :, :-1] + fr * strip[:, :, 1:]  # (n, h, 2hw+2s+1)
    k = 2 * s + 1
    ph, pw = 2 * hh + 1, 2 * hw + 1
    # centred on the left patch's mean: float32 sums of squares stay exact enough
    mean = L.mean((1, 2))[:, None, None]
    L = L - mean
    Rw = Rw - mean
    # window start in the strip of search offset o (disparity d0 + o - s)
    starts = 2 * s - np.arange(k)
    # the five NCC moments summed over each column (over the rows) and each row (over the
    # columns) of the patch, per offset: the halves' sums follow by adding columns or rows
    win = np.lib.stride_tricks.sliding_window_view(Rw, pw, axis=2)[:, :, starts]  # n,ph,k,pw
    lr_col = np.einsum("nhw,nhkw->nkw", L, win)
    lr_row = np.einsum("nhw,nhkw->nkh", L, win)
    cols_idx = starts[:, None] + np.arange(pw)[None, :]  # (k, pw) strip columns
    zero = np.zeros((n, ph, 1), np.float32)
    cum1 = np.concatenate([zero, np.cumsum(Rw, 2)], 2)
    cum2 = np.concatenate([zero, np.cumsum(Rw * Rw, 2)], 2)
    r_row = cum1[:, :, starts + pw] - cum1[:, :, starts]  # (n, ph, k)
    rr_row = cum2[:, :, starts + pw] - cum2[:, :, starts]
    r1, r2 = Rw.sum(1), (Rw * Rw).sum(1)  # (n, W)
    r_col, rr_col = r1[:, cols_idx], r2[:, cols_idx]  # (n, k, pw)
    l_col, ll_col = L.sum(1), (L * L).sum(1)  # (n, pw)
    l_row, ll_row = L.sum(2), (L * L).sum(2)  # (n, ph)
    # the four halves (left, right columns; top, bottom rows; the centre line shared), stacked
    a, b = slice(0, hw + 1), slice(hw, pw)
    c, d = slice(0, hh + 1), slice(hh, ph)

    def halves(col: np.ndarray, row: np.ndarray) -> np.ndarray:
        return np.stack([col[..., a].sum(-1), col[..., b].sum(-1), row[..., c].sum(-1),
                         row[..., d].sum(-1)])  # fmt: skip

    npx = np.array([ph * (hw + 1), ph * (hw + 1), pw * (hh + 1), pw * (hh + 1)], float)
    npx = npx[:, None, None]
    sl = halves(l_col, l_row)[:, :, None]  # (4, n, 1)
    sll = halves(ll_col, ll_row)[:, :, None]
    sr = halves(r_col, r_row.transpose(0, 2, 1))  # (4, n, k)
    srr = halves(rr_col, rr_row.transpose(0, 2, 1))
    slr = halves(lr_col, lr_row)
    var_l = np.maximum(sll - sl * sl / npx, 0.0)
    var_r = np.maximum(srr - sr * sr / npx, 0.0)
    ncc = (slr - sl * sr / npx) / np.maximum(np.sqrt(var_l * var_r), 1e-6)  # (4, n, k)
    best = np.minimum(np.maximum(ncc.argmax(2), 1), k - 2)[:, :, None]
    n0, n1, n2 = (np.take_along_axis(ncc, best + i, 2)[:, :, 0] for i in (-1, 0, 1))
    den = np.minimum(n0 - 2 * n1 + n2, -1e-9)  # parabola through the peak, sub-pixel
    sub = np.minimum(np.maximum(0.5 * (n0 - n2) / den, -0.5), 0.5)
    disp = best[:, :, 0] + sub  # (4, n) in offsets (px)
    textured = var_l[:, :, 0] >= (min_std**2) * npx[:, :, 0]
    good = textured & (ncc.max(2) > min_ncc)
    poor = (textured & ~good).any(0)
    hi = np.where(good, disp, -np.inf).max(0)
    lo = np.where(good, disp, np.inf).min(0)
    out[idx] = poor | (hi - lo > np.maximum(jump_px, jump_rel * (uL - uR)))
    return out
