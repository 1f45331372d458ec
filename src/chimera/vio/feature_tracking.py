"""Corner detection with grid binning and pyramidal KLT tracking with a forward-backward check.

Both work on the rectified left image.
"""

from __future__ import annotations

import cv2
import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _clear_disks(mask: np.ndarray, centres: np.ndarray, radius: int) -> None:
    """Zero the pixels within ``radius`` of each integer centre (x, y), clipped to the image
    (one loop over rows, not a call per track)."""
    h, w = mask.shape
    r2 = radius * radius
    for i in range(centres.shape[0]):
        cx, cy = centres[i, 0], centres[i, 1]
        for dy in range(-radius, radius + 1):
            y = cy + dy
            if y < 0 or y >= h:
                continue
            dx = int(np.sqrt(r2 - dy * dy))
            x0, x1 = max(cx - dx, 0), min(cx + dx, w - 1)
            for x in range(x0, x1 + 1):
                mask[y, x] = 0


def detect_features(
    image: np.ndarray,
    existing: np.ndarray,
    n_target: int,
    *,
    quality_level: float = 0.001,
    min_distance: float = 20.0,
    block_size: int = 3,
    grid_cols: int = 7,
    grid_rows: int = 5,
    border: int = 8,
    subpix_half_window: int = 5,
    subpix_iterations: int = 20,
) -> np.ndarray:
    """New corners (M, 2) float64, M <= n_target, at least ``min_distance`` from ``existing``.

    GFTT candidates are binned on a grid so features spread over the image (Kimera's
    binning: a per-cell quota, best response first); cells without texture leave their quota
    to the best remaining candidates elsewhere. Corners are refined with cornerSubPix.
    ``border`` keeps corners away from the image edge, where no patch fits.
    """
    if n_target <= 0:
        return np.zeros((0, 2))
    h, w = image.shape
    mask = np.zeros((h, w), np.uint8)
    mask[border : h - border, border : w - border] = 255
    centres = np.rint(np.asarray(existing, dtype=np.float64).reshape(-1, 2)).astype(np.int64)
    _clear_disks(mask, centres, max(round(min_distance), 1))
    corners = cv2.goodFeaturesToTrack(
        image,
        maxCorners=max(4 * n_target, 1),
        qualityLevel=quality_level,
        minDistance=min_distance,
        mask=mask,
        blockSize=block_size,
        useHarrisDetector=False,
    )
    if corners is None:
        return np.zeros((0, 2))
    corners = corners.reshape(-1, 2)  # sorted by response, best first
    cell = np.minimum(
        (corners[:, 1] * grid_rows / h).astype(int), grid_rows - 1
    ) * grid_cols + np.minimum((corners[:, 0] * grid_cols / w).astype(int), grid_cols - 1)
    quota = max(round(n_target / (grid_cols * grid_rows)), 1)
    # Rank of each corner inside its cell (corners are already ordered by response).
    order = np.argsort(cell, kind="stable")
    sorted_cells = cell[order]
    starts = np.searchsorted(sorted_cells, sorted_cells, side="left")
    rank = np.empty(len(cell), int)
    rank[order] = np.arange(len(cell)) - starts
    chosen = np.flatnonzero(rank < quota)[:n_target]
    if len(chosen) < n_target:
        rest = np.flatnonzero(rank >= quota)[: n_target - len(chosen)]
        chosen = np.sort(np.concatenate([chosen, rest]))
    pts: np.ndarray = np.ascontiguousarray(corners[chosen], dtype=np.float32).reshape(-1, 1, 2)
    if subpix_half_window > 0 and len(pts):
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, subpix_iterations, 1e-3)
        win = (subpix_half_window, subpix_half_window)
        refined = cv2.cornerSubPix(image, pts.copy(), win, (-1, -1), criteria)
        # A true corner moves by a fraction of a pixel; a large jump means an edge or blob
        # (it would also break the spacing), so such points keep their integer position.
        moved = np.linalg.norm(refined - pts, axis=2).ravel() > 1.0
        refined[moved] = pts[moved]
        pts = refined
    return pts.reshape(-1, 2).astype(np.float64)


class KltTracker:
    """Pyramidal Lucas-Kanade with initial-flow prediction and a forward-backward check."""

    def __init__(
        self,
        *,
        window: int = 15,
        max_level: int = 3,
        iterations: int = 30,
        epsilon: float = 0.03,
        fb_threshold_px: float = 1.0,
        fb_max_level: int = 1,
        gain_threshold: float = 0.1,
    ) -> None:
        self.gain_threshold = gain_threshold
        self.window = (window, window)
        self.max_level = max_level
        self.fb_max_level = min(fb_max_level, max_level)
        self.criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iterations, epsilon)
        self.fb_threshold_px = fb_threshold_px
        # the last current image and its box means: the next call's previous image
        self._box: tuple[np.ndarray, np.ndarray] | None = None

    def track(
        self,
        img_prev: np.ndarray,
        img_cur: np.ndarray,
        pts_prev: np.ndarray,
        pts_guess: np.ndarray,
        box_cur: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Track (N, 2) points; returns (positions (N, 2), ok (N,) bool). ``box_cur``:
        :func:`box_means` of ``img_cur`` if already computed.

        A track survives if KLT converges both ways, tracking back lands within
        ``fb_threshold_px`` of where it started, and the point stays inside the image. The
        backward pass starts from the forward result minus the predicted flow, not from the
        start point itself, so that it cannot succeed just by staying where it was put; it needs
        only the pyramid levels that cover the forward pass's correction of the prediction
        (``fb_max_level``), not those that found the prediction itself.
        """
        n = len(pts_prev)
        if n == 0:
            return np.zeros((0, 2)), np.zeros(0, bool)
        p0 = np.ascontiguousarray(pts_prev, dtype=np.float32).reshape(-1, 1, 2)
        g = np.ascontiguousarray(pts_guess, dtype=np.float32).reshape(-1, 1, 2)
        cached = self._box is not None and self._box[0] is img_prev
        box_prev = self._box[1] if cached and self._box is not None else box_means(img_prev)
        if box_cur is None:
            box_cur = box_means(img_cur)
        self._box = (img_cur, box_cur)
        gain = exposure_ratio(
            img_prev, img_cur, pts_prev, pts_guess, box_prev=box_prev, box_cur=box_cur
        )
        if abs(np.log(gain)) > self.gain_threshold:
            # KLT minimizes intensity differences: an exposure jump (x1.4 is common for auto
            # exposure) would lose most tracks, so the current image is brought back to the
            # previous one's exposure first
            img_cur = cv2.convertScaleAbs(img_cur, alpha=1.0 / gain)
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(
            img_prev,
            img_cur,
            p0,
            g.copy(),
            winSize=self.window,
            maxLevel=self.max_level,
            criteria=self.criteria,
            flags=flags,
        )
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(
            img_cur,
            img_prev,
            p1,
            p1 - (g - p0),
            winSize=self.window,
            maxLevel=self.fb_max_level,
            criteria=self.criteria,
            flags=flags,
        )
        p1 = p1.reshape(-1, 2).astype(np.float64)
        fb = np.linalg.norm(p0b.reshape(-1, 2) - p0.reshape(-1, 2), axis=1)
        h, w = img_cur.shape[:2]
        inside = (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < self.fb_threshold_px) & inside
        return p1, ok

    def remember(self, img: np.ndarray, box: np.ndarray) -> None:
        """``img`` (with its :func:`box_means`) is the next call's previous image, also when
        this frame had nothing to track."""
        self._box = (img, box)


#: Side of the boxes whose mean intensities :func:`exposure_ratio` compares.
EXPOSURE_BOX_PX = 31


def box_means(img: np.ndarray) -> np.ndarray:
    """Local mean intensity of every pixel (uint8, ``EXPOSURE_BOX_PX`` boxes)."""
    return cv2.blur(img, (EXPOSURE_BOX_PX, EXPOSURE_BOX_PX))


def exposure_ratio(
    img_prev: np.ndarray,
    img_cur: np.ndarray,
    pts_prev: np.ndarray,
    pts_cur: np.ndarray,
    *,
    box_prev: np.ndarray | None = None,
    box_cur: np.ndarray | None = None,
) -> float:
    """Exposure gain of ``img_cur`` relative to ``img_prev``: the median ratio of the local mean
    intensities (31 px boxes) around corresponding points, robust to the few whose prediction
    is off or that are occluded; 1 when there are too few bright enough points to tell.
    ``box_prev`` / ``box_cur``: the images' :func:`box_means` if already computed."""
    if len(pts_prev) < 8:
        return 1.0
    h, w = img_prev.shape[:2]

    def local_means(box: np.ndarray, pts: np.ndarray) -> np.ndarray:
        x = np.clip(np.round(pts[:, 0]).astype(int), 0, w - 1)
        y = np.clip(np.round(pts[:, 1]).astype(int), 0, h - 1)
        return box[y, x].astype(np.float64)

    a = local_means(
        box_prev if box_prev is not None else box_means(img_prev),
        np.asarray(pts_prev).reshape(-1, 2),
    )
    b = local_means(
        box_cur if box_cur is not None else box_means(img_cur), np.asarray(pts_cur).reshape(-1, 2)
    )
    ok = (a > 8) & (b > 8) & (a < 250) & (b < 250)  # neither black nor saturated
    if ok.sum() < 8:
        return 1.0
    return float(np.median(b[ok] / a[ok]))


def predict_with_rotation(
    pts: np.ndarray, K: np.ndarray, R_prev_cur: np.ndarray | None, width: int, height: int
) -> np.ndarray:
    """Where (N, 2) points of the previous frame should appear after the camera rotates.

    Under pure rotation a pixel moves by the homography K R^T K^-1 (R maps current-camera
    rays into the previous camera). Predictions that leave the image keep the old position,
    like Kimera's predictor, so KLT still gets a sensible start.
    """
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if R_prev_cur is None or len(pts) == 0:
        return pts.copy()
    H = K @ R_prev_cur.T @ np.linalg.inv(K)
    hom = np.column_stack([pts, np.ones(len(pts))]) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        pred = hom[:, :2] / hom[:, 2:3]
    bad = ~(
        (hom[:, 2] > 0)
        & (pred[:, 0] >= 0)
        & (pred[:, 0] <= width - 1)
        & (pred[:, 1] >= 0)
        & (pred[:, 1] <= height - 1)
    )
    pred[bad] = pts[bad]
    return pred
