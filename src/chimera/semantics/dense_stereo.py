"""Per-frame depth for the map: dataset depth0 on raw cam0 pixels, or dense stereo (SGBM).

Both return a :class:`DepthFrame` whose ray table gives every pixel's direction in the cam0
frame (``point_cam0 = rays[v, u] * depth[v, u]``), so the integrator never needs to know
about distortion or rectification.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from chimera.core.geometry import invert_pose
from chimera.errors import DataError
from chimera.io.sensor_yaml import CameraCalibration
from chimera.semantics.config import MappingConfig

# stereo_scale null: match images at least this wide at half size (752 px EuRoC: SGBM costs a
# quarter, and the full-size sub-pixel refinement keeps the depth; tuning room 9121, GT poses)
AUTO_HALF_SCALE_WIDTH = 640


@dataclass(frozen=True)
class DepthFrame:
    """Depth [m] (H, W) with its cam0 ray table and the labels / intensity on the same pixels."""

    depth: np.ndarray
    rays: np.ndarray
    labels: np.ndarray | None
    intensity: np.ndarray | None


def undistorted_rays(cam: CameraCalibration) -> np.ndarray:
    """z = 1 ray (H, W, 3) of every raw (distorted) pixel through the radial-tangential model."""
    w, h = cam.resolution
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    # undistortPoints' default 5 iterations leave ~0.1 px at strongly distorted corners
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    dist = np.asarray(cam.distortion, np.float64)
    norm = cv2.undistortPoints(pix, cam.K, dist, criteria=criteria).reshape(h, w, 2)
    rays = np.ones((h, w, 3), np.float32)
    rays[..., :2] = norm
    return rays


class RawDepth:
    """Dataset depth0 (z-depth on raw cam0 pixels): one cached undistorted ray table."""

    def __init__(self, cam0: CameraCalibration):
        self.rays = undistorted_rays(cam0)

    def __call__(
        self, depth: np.ndarray, labels: np.ndarray | None, gray: np.ndarray | None
    ) -> DepthFrame:
        return DepthFrame(depth, self.rays, labels, gray)


class StereoDepth:
    """cv2.StereoSGBM on the rectified pair; depth lives on the rectified cam0 grid.

    Wide images are matched at half size (SGBM's cost) and refined to sub-pixel precision on
    the full image (:func:`refine_subpixel`), which also gives each pixel's depth standard
    error. Low-confidence disparities are removed by SGBM's uniqueness test, its left-right
    check on its own cost volume (``disp12MaxDiff``; a second, mirrored SGBM run is optional:
    it doubles the cost and removed almost nothing more on the tuning rooms) and speckle
    filter, the bound on the depth error (weak texture, noise, mismatches), an edge filter
    (disparity steps: depth discontinuities smear the foreground onto the background), plus a
    minimum disparity and a maximum depth; the optional texture test and hole margin are off
    by default. Short row gaps whose ends agree are filled on their plane. The pair is padded
    on the left so SGBM also matches the first ``numDisparities`` columns, which it otherwise
    leaves empty. Labels are carried to the rectified grid with nearest-neighbour remapping.
    """

    def __init__(self, cam0: CameraCalibration, cam1: CameraCalibration, config: MappingConfig):
        w, h = cam0.resolution
        T_c1_c0 = invert_pose(cam1.T_BS) @ cam0.T_BS
        d0 = np.asarray(cam0.distortion, np.float64)
        d1 = np.asarray(cam1.distortion, np.float64)
        R1, R2, P1, P2, *_ = cv2.stereoRectify(
            cam0.K, d0, cam1.K, d1, (w, h), np.ascontiguousarray(T_c1_c0[:3, :3]),
            np.ascontiguousarray(T_c1_c0[:3, 3:4]),
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=config.stereo_rectify_alpha,
        )  # fmt: skip
        self._map0 = cv2.initUndistortRectifyMap(cam0.K, d0, R1, P1, (w, h), cv2.CV_32FC1)
        self._map1 = cv2.initUndistortRectifyMap(cam1.K, d1, R2, P2, (w, h), cv2.CV_32FC1)
        self.focal_baseline = float(-P2[0, 3])  # fx_rect * baseline
        if self.focal_baseline <= 0:
            raise DataError("cam1 is not to the right of cam0: cannot match the pair as left/right")
        K_rect = P1[:, :3]
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        rect = np.stack([(u - K_rect[0, 2]) / K_rect[0, 0], (v - K_rect[1, 2]) / K_rect[1, 1]], -1)
        rect = np.concatenate([rect, np.ones((h, w, 1))], axis=-1)
        self.rays = (rect @ R1).astype(np.float32)  # R1^T maps rectified to cam0
        inside = (self._map0[0] >= 0) & (self._map0[0] <= w - 1)
        inside &= (self._map0[1] >= 0) & (self._map0[1] <= h - 1)
        self._inside = inside
        b = config.stereo_block_size
        scale = config.stereo_scale
        if scale is None:  # the sub-pixel refinement runs on the full image either way
            scale = 0.5 if w >= AUTO_HALF_SCALE_WIDTH else 1.0
        self._scale = scale
        # the search range is given on the full image; SGBM needs width - disparities > block / 2
        num_disp = 16 * max(1, round(config.stereo_num_disparities * scale / 16))
        num_disp = min(num_disp, 16 * ((round(w * scale) - b // 2 - 1) // 16))
        if num_disp < 16:
            raise DataError(f"cam0 images are {w} px wide: too narrow for stereo matching")
        mode = {
            "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
            "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
            "hh": cv2.STEREO_SGBM_MODE_HH,
        }[config.stereo_mode]
        lr = config.stereo_lr_check_px
        self._sgbm = cv2.StereoSGBM.create(
            minDisparity=0, numDisparities=num_disp, blockSize=b,
            P1=8 * b * b, P2=32 * b * b, disp12MaxDiff=max(1, round(lr)) if lr > 0 else -1,
            uniquenessRatio=config.stereo_uniqueness, speckleWindowSize=100, speckleRange=2,
            mode=mode,
        )  # fmt: skip
        # SGBM leaves its first numDisparities columns unmatched: pad them on the left
        self._pad = num_disp if config.stereo_pad_left else 0
        self._lr_check = lr if config.stereo_lr_second_pass else 0.0
        self._block = b
        self._match_exposure = config.stereo_match_exposure
        self._min_texture = config.stereo_min_texture
        self._denoise = config.stereo_denoise_sigma
        self._min_disp = config.stereo_min_disparity_px
        self._min_range = config.stereo_min_range_m
        self._max_depth = config.stereo_max_depth
        self._edge_jump = config.stereo_edge_jump_px
        self._edge_radius = config.stereo_edge_radius_px
        self._edge_mode = config.stereo_edge_mode
        self._hole_margin = config.stereo_hole_margin_px
        self._refine_iters = config.stereo_refine_iterations
        self._refine_window = config.stereo_refine_window
        self._max_sigma = config.stereo_max_depth_sigma_m
        self._fill_gap = config.stereo_fill_gap_px
        self._fill_step = config.stereo_fill_max_step_px

    def _disparity(self, l_in: np.ndarray, r_in: np.ndarray) -> np.ndarray:
        """SGBM disparity [px] of every left pixel (negative: no match)."""
        p = self._pad
        h, w = l_in.shape
        if self._scale != 1.0:
            size = (round(w * self._scale), round(h * self._scale))
            l_in = cv2.resize(l_in, size, interpolation=cv2.INTER_AREA)
            r_in = cv2.resize(r_in, size, interpolation=cv2.INTER_AREA)
        if p:
            l_in = cv2.copyMakeBorder(l_in, 0, 0, p, 0, cv2.BORDER_REPLICATE)
            r_in = cv2.copyMakeBorder(r_in, 0, 0, p, 0, cv2.BORDER_REPLICATE)
        d = self._sgbm.compute(l_in, r_in)[:, p:].astype(np.float32) / np.float32(16.0)
        if self._scale != 1.0:
            full = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
            return np.asarray(full, np.float32) * np.float32(1.0 / self._scale)
        return d

    def _right_disparity(self, l_in: np.ndarray, r_in: np.ndarray) -> np.ndarray:
        """Disparity of every right-image pixel: the same matcher on the mirrored pair."""
        return cv2.flip(self._disparity(cv2.flip(r_in, 1), cv2.flip(l_in, 1)), 1)

    def __call__(
        self, left: np.ndarray, right: np.ndarray, labels: np.ndarray | None
    ) -> DepthFrame:
        l_rect = cv2.remap(left, *self._map0, cv2.INTER_LINEAR)
        r_rect = cv2.remap(right, *self._map1, cv2.INTER_LINEAR)
        l_in, r_in = l_rect, r_rect
        if self._match_exposure:
            r_in = match_exposure(r_in, l_in, self._inside)
        sigma = self._denoise if self._denoise is not None else auto_denoise_sigma(l_in)
        if sigma > 0:
            l_in = cv2.GaussianBlur(l_in, (0, 0), sigma)
            r_in = cv2.GaussianBlur(r_in, (0, 0), sigma)
        disp = self._disparity(l_in, r_in)
        disp[disp < 0] = 0.0
        min_disp = min(self._min_disp, self.focal_baseline / self._min_range)
        ok = (disp >= min_disp) & self._inside
        if self._lr_check > 0:
            ok &= left_right_consistent(disp, self._right_disparity(l_in, r_in), self._lr_check)
        if self._min_texture > 0:
            ok &= texture_strength(l_in, self._block) >= self._min_texture
        if self._hole_margin > 0:
            # the rims of unmatched regions are SGBM's least reliable matches
            k = np.ones((2 * self._hole_margin + 1,) * 2, np.uint8)
            ok &= cv2.erode((disp > 0).astype(np.uint8), k).astype(bool)
        if self._edge_jump > 0:
            mode = self._edge_mode
            ok &= ~near_disparity_jump(
                disp, ok, self._edge_jump, self._edge_radius,
                holes=mode == "spread", fill=mode == "fill", kink=mode == "kink",
            )  # fmt: skip
        if self._refine_iters:
            # after the filters: they test SGBM's own disparities, whose steps are sharper
            disp, sigma_d = refine_subpixel(
                l_in, r_in, disp, self._refine_window, self._refine_iters
            )
            ok &= disp > 0
            if self._max_sigma > 0:
                # depth std z^2 / fB * sigma_d: far and weakly textured pixels need more
                fb = np.float32(self.focal_baseline)
                ok &= sigma_d * fb <= np.float32(self._max_sigma) * disp * disp
        if self._fill_gap > 0:
            disp, ok = fill_planar_gaps(disp, ok, self._fill_gap, self._fill_step)
        depth = np.zeros(disp.shape, np.float32)
        depth[ok] = self.focal_baseline / disp[ok]
        depth[depth > self._max_depth] = 0.0
        lab = None
        if labels is not None:
            lab = cv2.remap(labels, *self._map0, cv2.INTER_NEAREST)
        return DepthFrame(depth, self.rays, lab, l_rect)


def near_disparity_jump(
    disp: np.ndarray,
    valid: np.ndarray,
    jump: float,
    radius: int,
    holes: bool = False,
    fill: bool = False,
    kink: bool = False,
) -> np.ndarray:
    """Pixels whose ``radius`` neighbourhood spans more than ``jump`` [px] of disparity.

    At a depth discontinuity SGBM's window spreads the near disparity onto the far surface over
    a few pixels (and the far surface's label with it). Only *valid* neighbours count, so the
    rims of holes stay (dropping them cost a tenth of the surface); with ``fill`` each row's gaps
    count as the smaller disparity at their two ends (a half-occluded gap beside a foreground
    edge is background, and the foreground smeared into it is the worst label bleeding); with
    ``holes`` an unmatched neighbour counts as disparity 0, the stricter older filter. With
    ``kink`` (gaps filled as with ``fill``) the test is the disparity's second difference over
    2 px, across rows and columns, within ``radius``: a plane's disparity is linear in the
    pixel, so a slanted floor or wall passes however steep, and only a step (or a fold) is cut.
    """
    k = np.ones((2 * radius + 1,) * 2, np.uint8)
    if holes:
        return (cv2.dilate(disp, k) - cv2.erode(disp, k)) > jump
    if fill or kink:
        # a half-occluded gap is background: fill it along the row with the smaller disparity
        # of its two ends, so the fattened foreground beside it sees the step it hides
        w = disp.shape[1]
        cols = np.broadcast_to(np.arange(w), disp.shape)
        left = np.maximum.accumulate(np.where(valid, cols, 0), axis=1)
        right = np.minimum.accumulate(np.where(valid, cols, w - 1)[:, ::-1], axis=1)[:, ::-1]
        ends = np.minimum(
            np.take_along_axis(disp, left, axis=1), np.take_along_axis(disp, right, axis=1)
        )
        d = np.where(valid, disp, ends).astype(np.float32)
        if kink:
            return valid & (cv2.dilate(second_difference(d, 2), k) > jump)
        return valid & ((cv2.dilate(d, k) - cv2.erode(d, k)) > jump)
    hi = cv2.dilate(np.where(valid, disp, 0.0).astype(np.float32), k)
    lo = cv2.erode(np.where(valid, disp, np.float32(1e6)).astype(np.float32), k)
    return valid & (hi - lo > jump)


def second_difference(d: np.ndarray, step: int) -> np.ndarray:
    """max(|d(u-s) - 2 d(u) + d(u+s)|, the same down the column) of every pixel (0 at borders)."""
    s = step
    out = np.zeros(d.shape, np.float32)
    c = d[s:-s, s:-s]
    out[s:-s, s:-s] = np.maximum(
        np.abs(d[s:-s, : -2 * s] - 2 * c + d[s:-s, 2 * s :]),
        np.abs(d[: -2 * s, s:-s] - 2 * c + d[2 * s :, s:-s]),
    )
    return out


def refine_subpixel(
    left: np.ndarray, right: np.ndarray, disp: np.ndarray, window: int, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Disparities refined by Gauss-Newton steps on the intensity residual, with the standard
    error [px] of each.

    SGBM's sub-pixel step is a parabola through three costs: it pulls disparities towards
    integers by up to 0.3 px (pixel locking: 6 cm at 3 m, the same sign over a whole wall, so
    fusion does not average it out). Each step warps the right image by the current
    disparities (bilinear) and moves each pixel by the one 1-D shift that best explains the
    zero-mean residual of its ``window`` box by the right image's gradient (Lucas-Kanade along
    the epipolar line). The window's residual does not pin the pixel's own disparity, so the
    steps are few (2 by default; more let noise drift) and at most 1 px; a pixel that moved
    more than 1.5 px in all keeps SGBM's value (and an infinite error). Unmatched pixels (0)
    stay 0. The error is the residual's variance over the window's gradient energy: weak
    texture, noise and mismatches (occlusions, depth edges) all raise it."""
    h, w = disp.shape
    L = left.astype(np.float32)
    R = right.astype(np.float32)
    gx = cv2.Sobel(R, cv2.CV_32F, 1, 0, ksize=3) / np.float32(8.0)
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    box = (window, window)
    mean_l = cv2.blur(L, box)
    valid = disp > 0
    d = disp.copy()
    den: np.ndarray = np.ones(disp.shape, np.float32)
    for _ in range(iterations):
        x = u - d
        Rw = cv2.remap(R, x, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        G = cv2.remap(gx, x, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        e = (L - mean_l) - (Rw - cv2.blur(Rw, box))
        G = G - cv2.blur(G, box)
        num = cv2.blur(G * e, box)
        den = cv2.blur(G * G, box)
        # L(u) ~ R(u - d - delta) ~ Rw - G delta: delta = -sum(G e) / sum(G^2)
        step = np.where(den > 1e-3, -num / np.maximum(den, 1e-3), 0.0)
        d = np.where(valid, d + np.clip(step, -1.0, 1.0), 0.0).astype(np.float32)
    keep = np.abs(d - disp) <= 1.5
    x = u - d
    Rw = cv2.remap(R, x, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    e = (L - mean_l) - (Rw - cv2.blur(Rw, box))
    # the shift's standard error: residual variance over the gradient energy of the window
    # (the box filter's running sums can leave a perfect match's variance slightly negative)
    var = np.maximum(cv2.blur(e * e, box), 0.0)
    sigma = np.sqrt(var / (window * window * np.maximum(den, 1e-3)))
    sigma = np.where(keep, sigma, np.float32(np.inf))
    return np.where(keep, d, disp).astype(np.float32), sigma.astype(np.float32)


def fill_planar_gaps(
    disp: np.ndarray, valid: np.ndarray, max_gap: int, max_step: float
) -> tuple[np.ndarray, np.ndarray]:
    """Row gaps of at most ``max_gap`` px whose two ends differ by at most ``max_step`` px of
    disparity, filled by linear interpolation between the ends.

    A textureless patch on a wall or floor leaves a gap whose two sides lie on the same plane,
    and a plane's disparity is linear along a row, so the interpolation is its depth; a gap
    between two surfaces (an occlusion, a depth edge) has ends that disagree and stays empty."""
    w = disp.shape[1]
    cols = np.broadcast_to(np.arange(w), disp.shape)
    left = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    inner = ~valid & (left >= 0) & (right < w) & (right - left - 1 <= max_gap)
    dl = np.take_along_axis(disp, np.clip(left, 0, w - 1), axis=1)
    dr = np.take_along_axis(disp, np.clip(right, 0, w - 1), axis=1)
    fill = inner & (np.abs(dl - dr) <= max_step)
    t = (cols - left) / np.maximum(right - left, 1).astype(np.float32)
    out = np.where(fill, dl + t * (dr - dl), disp).astype(np.float32)
    return out, valid | fill


def match_exposure(img: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``img`` with gain and offset set so its 2nd-98th percentile span matches ``ref``'s.

    Two cameras with their own auto-exposure see the same scene at different gains; SGBM's
    derivative prefilter removes an offset but not a gain, and a gain mismatch turns into
    wrong matches. Percentiles (not min / max) ignore saturated and dead pixels."""
    m = mask[::2, ::2]  # every 4th pixel: the percentiles of 90 k samples are as good
    a = np.percentile(img[::2, ::2][m], [2.0, 98.0])
    b = np.percentile(ref[::2, ::2][m], [2.0, 98.0])
    if a[1] - a[0] < 1.0:
        return img
    gain = (b[1] - b[0]) / (a[1] - a[0])
    out = (img.astype(np.float32) - a[0]) * gain + b[0]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def auto_denoise_sigma(img: np.ndarray) -> float:
    """Gaussian pre-smoothing [px] for a noisy image: 0 when clean, up to 1.2 px.

    Noise is estimated from the median absolute Laplacian (Immerkaer's estimator is the same
    idea): texture raises it a little, sensor noise a lot."""
    lap = cv2.Laplacian(img, cv2.CV_32F, ksize=1)
    sigma_n = float(np.median(np.abs(lap[::2, ::2]))) * 1.4826 / np.sqrt(20.0)
    if sigma_n < 1.5:
        return 0.0
    return float(min(1.2, 0.4 * sigma_n))


def texture_strength(img: np.ndarray, block: int) -> np.ndarray:
    """Mean |d/dx| over the matching block: too little and the match is a guess."""
    gx = np.abs(cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)) / 4.0
    return cv2.blur(gx, (block, block))


def left_right_consistent(disp_l: np.ndarray, disp_r: np.ndarray, tol: float) -> np.ndarray:
    """Pixels whose left disparity ``d`` lands on a right pixel that maps back within ``tol``.

    Half-occluded pixels (seen by the left camera only) have no true match: whatever SGBM picks
    there is not confirmed by the right image's own best match."""
    w = disp_l.shape[1]
    u = np.arange(w, dtype=np.float32)[None, :]
    ur = np.rint(u - disp_l).astype(np.int64)
    inside = (ur >= 0) & (disp_l > 0)
    back = np.take_along_axis(disp_r, np.clip(ur, 0, w - 1), axis=1)
    return inside & (back > 0) & (np.abs(back - disp_l) <= tol)
