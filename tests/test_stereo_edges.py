"""Depth-edge check of stereo observations on a rendered rectified pair: a textured foreground
plane (disparity 8 px) over the left part of the image in front of a textured background
(disparity 2 px, or 2.4 px for a sub-pixel case). Observations on one surface must pass, ones
whose patch straddles the occlusion boundary must be flagged."""

from __future__ import annotations

import cv2
import numpy as np

from chimera.vio.stereo_edges import depth_edge_mask

W, H, EDGE = 320, 120, 160.0  # the foreground covers left-image columns x < EDGE
D_FG = 8.0


def texture(seed: int, width: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.uniform(0, 255, (H, width)).astype(np.float32), (0, 0), 1.5)
    return (t - t.min()) / np.ptp(t) * 200 + 20


def sample(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Texture ``t`` at fractional columns ``x`` (H, W), linear in x."""
    x0 = np.clip(np.floor(x).astype(int), 0, t.shape[1] - 2)
    a = x - x0
    r = np.arange(H)[:, None]
    return (1 - a) * t[r, x0] + a * t[r, x0 + 1]


def render(d_bg: float) -> tuple[np.ndarray, np.ndarray]:
    """Rectified (left, right): a surface point at left column x appears at x - d in the right."""
    fg, bg = texture(1, W + 40), texture(2, W + 40)
    x = np.broadcast_to(np.arange(W, dtype=float)[None, :], (H, W))
    left = np.where(x < EDGE, sample(fg, x + 20), sample(bg, x + 20))
    # right column xr shows the foreground where its left column xr + D_FG is foreground
    right = np.where(x + D_FG < EDGE, sample(fg, x + D_FG + 20), sample(bg, x + d_bg + 20))
    return np.clip(left, 0, 255).astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8)


def observations(d_bg: float) -> tuple[np.ndarray, np.ndarray]:
    """(uL, uR, v) on a grid of columns; uR from the surface at uL (the boundary ones get the
    mean of the two disparities, as a whole-patch match there lands in between)."""
    u = np.arange(20.0, W - 20.0, 2.0)
    v = np.full_like(u, H / 2)
    d = np.where(u < EDGE, D_FG, d_bg)
    near = np.abs(u - EDGE) <= 4
    d = np.where(near, (D_FG + d_bg) / 2, d)
    return np.c_[u, u - d, v], np.abs(u - EDGE)


def test_patches_across_the_occlusion_boundary_are_flagged_and_others_pass():
    for d_bg in (2.0, 2.4):
        left, right = render(d_bg)
        meas, dist = observations(d_bg)
        flagged = depth_edge_mask(left, right, meas)
        straddling = dist <= 4  # the 15 px wide patch's halves see both surfaces
        clear = dist >= 10  # patch and search window on one surface
        assert flagged[straddling].all()
        assert not flagged[clear].any()
    # an exposure jump of the right camera (the `difficult` preset) changes nothing: ZNCC
    left, right = render(2.0)
    brighter = np.clip(right.astype(float) * 1.2 + 10, 0, 255).astype(np.uint8)
    meas, dist = observations(2.0)
    assert (depth_edge_mask(left, brighter, meas) == depth_edge_mask(left, right, meas)).all()


def test_right_less_observations_and_missing_images_are_not_flagged():
    left, right = render(2.0)
    meas, _ = observations(2.0)
    meas[:, 1] = np.nan
    assert not depth_edge_mask(left, right, meas).any()
    assert not depth_edge_mask(None, right, observations(2.0)[0]).any()
    assert depth_edge_mask(left, right, np.zeros((0, 3))).shape == (0,)
