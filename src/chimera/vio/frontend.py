"""Stereo visual frontend (Kimera-VIO design): per-frame KLT tracking on the rectified left image,
and on keyframes mono + stereo RANSAC against the last keyframe, sparse stereo matching and
feature top-up.

Every frame: rectify left, predict track positions with the IMU rotation, KLT with a
forward-backward check, decide whether this is a keyframe. On a keyframe: mono RANSAC (2-point
with the IMU rotation, else 5-point) kills outlier tracks; new corners fill the image; all tracks
are matched into the rectified right image; stereo RANSAC (1-point voting with the IMU rotation,
else Arun) invalidates inconsistent stereo measurements (uR = NaN) while the track survives.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from chimera.errors import DataError
from chimera.vio.camera import StereoRig
from chimera.vio.config import FrontendConfig
from chimera.vio.feature_tracking import (
    KltTracker,
    box_means,
    detect_features,
    predict_with_rotation,
)
from chimera.vio.ransac import (
    mono_ransac_5point,
    mono_ransac_known_rotation,
    stereo_covariances,
    stereo_ransac_1point,
    stereo_ransac_arun,
)
from chimera.vio.stereo_matching import match_stereo

#: The frontend's steps, as :class:`StepClock` accounts for them.
FRONTEND_STEPS = ("rectify", "klt", "ransac", "detect", "stereo", "output")


class StepClock:
    """CPU time of the calling thread per frontend step, summed over frames (ms): where the
    frontend's time goes, exact on a loaded machine (thread CPU time, not wall time; work that
    OpenCV hands its own worker threads is not counted)."""

    def __init__(self) -> None:
        self.ms = dict.fromkeys(FRONTEND_STEPS, 0.0)
        self._t = 0.0

    def start(self) -> None:
        self._t = time.thread_time()

    def lap(self, step: str) -> None:
        t = time.thread_time()
        self.ms[step] += 1e3 * (t - self._t)
        self._t = t


class TrackingStatus(enum.Enum):
    """VALID: RANSAC succeeded. LOW_DISPARITY: camera static since the last keyframe (mono).
    FEW_MATCHES: too few correspondences / inliers. INVALID: estimation failed.
    DISABLED: not attempted (non-keyframe, first keyframe for mono, no right image for stereo)."""

    VALID = "valid"
    LOW_DISPARITY = "low_disparity"
    FEW_MATCHES = "few_matches"
    INVALID = "invalid"
    DISABLED = "disabled"


@dataclass(frozen=True, eq=False)
class PreparedImage:
    """A left image checked, rectified and box-filtered ahead of tracking
    (:meth:`StereoFrontend.prepare`, in the frame reader's thread: OpenCV releases the GIL), so
    that the tracking thread only tracks. Bit for bit what :meth:`StereoFrontend.process` would
    compute itself; valid only for the rig it was made with."""

    rig: StereoRig
    left_rect: np.ndarray  # (H, W) uint8
    box: np.ndarray  # KLT's exposure box means of ``left_rect``
    std: float  # intensity std of every 4th pixel of the raw image (blank-frame check)


#: A right image, or a loader called only on keyframes (the others never use it): PNG
#: decoding is the largest cost of reading a frame. A loader returns None or raises
#: DataError/OSError when the image is missing or unreadable.
RightImage = np.ndarray | Callable[[], np.ndarray | None] | None


@dataclass
class FrontendOutput:
    """One processed frame. Measurement arrays are row-aligned with ``landmark_ids``."""

    stamp_ns: int
    is_keyframe: bool
    mono_status: TrackingStatus
    stereo_status: TrackingStatus
    landmark_ids: np.ndarray  # (N,) int64, global ids, never reused
    stereo_meas: np.ndarray  # (N, 3) (uL, uR, v) rectified pixels, uR = NaN without valid match
    keypoints_raw: np.ndarray  # (N, 2) raw distorted left pixels
    points_cam: np.ndarray  # (N, 3) stereo points in the rectified-left frame (NaN if none)
    R_lkf_cur: np.ndarray | None  # (3, 3) rectified-left(last KF) <- rectified-left(current)
    t_lkf_cur: np.ndarray | None  # (3,) metres, from stereo RANSAC
    n_tracked: int  # tracks carried over from the previous frame by KLT
    n_mono_inliers: int
    n_stereo_inliers: int  # landmarks emitted with a valid (RANSAC-consistent) stereo match
    n_new_features: int
    timing_ms: float
    left_rect: np.ndarray | None = None  # rectified left image (uint8), keyframes only
    right_rect: np.ndarray | None = None  # rectified right image, keyframes with a right image
    right_failed: bool = False  # a keyframe whose right-image loader found none


class _Tracks:
    """Live feature tracks as row-aligned arrays (cheap to filter with one boolean mask)."""

    def __init__(self) -> None:
        self.ids = np.zeros(0, np.int64)
        self.pts = np.zeros((0, 2))  # current rectified-left pixels
        self.age = np.zeros(0, np.int64)  # keyframes seen
        self.lkf_pts = np.zeros((0, 2))  # position at the last keyframe, NaN if born later
        self.lkf_stereo = np.zeros((0, 3))  # (uL, uR, v) at the last keyframe, NaN if none

    def __len__(self) -> int:
        return len(self.ids)

    def keep(self, mask: np.ndarray) -> None:
        self.ids, self.pts, self.age = self.ids[mask], self.pts[mask], self.age[mask]
        self.lkf_pts, self.lkf_stereo = self.lkf_pts[mask], self.lkf_stereo[mask]

    def add(self, ids: np.ndarray, pts: np.ndarray) -> None:
        n = len(ids)
        self.ids = np.concatenate([self.ids, ids])
        self.pts = np.concatenate([self.pts, pts])
        self.age = np.concatenate([self.age, np.ones(n, np.int64)])
        self.lkf_pts = np.concatenate([self.lkf_pts, np.full((n, 2), np.nan)])
        self.lkf_stereo = np.concatenate([self.lkf_stereo, np.full((n, 3), np.nan)])


class StereoFrontend:
    """Per-frame step object; feed frames in time order through :meth:`process`."""

    def __init__(self, rig: StereoRig, config: FrontendConfig | None = None) -> None:
        self.rig = rig
        self.config = config if config is not None else FrontendConfig()
        c = self.config
        self._tracker = KltTracker(
            window=c.klt_window,
            max_level=c.klt_max_level,
            iterations=c.klt_iterations,
            epsilon=c.klt_epsilon,
            fb_threshold_px=c.klt_fb_threshold_px,
            fb_max_level=c.klt_fb_max_level,
        )
        self._rng = np.random.default_rng(c.ransac_seed)
        self._tracks = _Tracks()
        self._next_id = 0
        self._prev_img: np.ndarray | None = None
        self._lkf_stamp_ns: int | None = None
        self._lkf_n_tracks = 0
        self._R_lkf_cur = np.eye(3)  # IMU rotation since the last keyframe (camera frame)
        self._rotation_known = False
        self._last_mono_status = TrackingStatus.DISABLED
        self._force = False
        self.clock = StepClock()
        self._loader: ThreadPoolExecutor | None = None  # loads keyframes' right images

    def prepare(self, left: np.ndarray) -> PreparedImage:
        """The per-frame image work that needs no tracking state (any thread); DataError for a
        wrong size or type."""
        img = self._check_image(left, "left")
        rect = self.rig.rectify_left(img)
        std = float(cv2.meanStdDev(img[::4, ::4])[1][0, 0])  # np.std's value, 7x less CPU
        return PreparedImage(self.rig, rect, box_means(rect), std)

    def close(self) -> None:
        """Stop the right-image loader thread, if one was started."""
        if self._loader is not None:
            self._loader.shutdown()
            self._loader = None

    def force_keyframe(self) -> None:
        """Make the next processed frame a keyframe (e.g. after a backend reset)."""
        self._force = True

    # ------------------------------------------------------------------ per frame
    def process(
        self,
        stamp_ns: int,
        left: np.ndarray | PreparedImage,
        right: RightImage,
        R_body_prev_cur: np.ndarray | None,
    ) -> FrontendOutput:
        """Track into this frame; on keyframes also run RANSAC, detection and stereo matching.

        ``left``: the raw image, or this rig's :meth:`prepare` of it. ``R_body_prev_cur``: body
        rotation previous frame <- this frame from gyro integration (None without IMU).
        ``right=None``: no stereo this frame (uR = NaN); a loader is called on keyframes only.
        """
        t_start = time.perf_counter()
        clock = self.clock
        clock.start()
        if not isinstance(left, PreparedImage):
            left = self.prepare(left)
        elif left.rig is not self.rig:
            raise ValueError("the left image was prepared by another rig's frontend")
        if isinstance(right, np.ndarray):
            right = self._check_image(right, "right")
        left_rect, box = left.left_rect, left.box
        clock.lap("rectify")
        R_cam = None
        if R_body_prev_cur is not None and np.all(np.isfinite(R_body_prev_cur)):
            R_BC = self.rig.R_B_Lrect
            R_cam = R_BC.T @ np.asarray(R_body_prev_cur, dtype=float).reshape(3, 3) @ R_BC

        tr = self._tracks
        if self._prev_img is not None and len(tr):
            guess = predict_with_rotation(
                tr.pts, self.rig.K, R_cam, self.rig.width, self.rig.height
            )
            new_pts, ok = self._tracker.track(self._prev_img, left_rect, tr.pts, guess, box)
            tr.pts = new_pts
            tr.keep(ok)
        n_tracked = len(tr)
        clock.lap("klt")
        if self._prev_img is not None:
            if R_cam is None:
                self._rotation_known = False
            else:
                self._R_lkf_cur = self._R_lkf_cur @ R_cam
        self._prev_img = left_rect
        self._tracker.remember(left_rect, box)

        if self._is_keyframe(stamp_ns):
            out = self._process_keyframe(stamp_ns, left_rect, right, n_tracked)
        else:
            out = self._output(
                stamp_ns,
                False,
                TrackingStatus.DISABLED,
                TrackingStatus.DISABLED,
                np.full(len(tr), np.nan),
                None,
                None,
                n_tracked,
                0,
                0,
            )
            clock.lap("output")
        out.timing_ms = 1e3 * (time.perf_counter() - t_start)
        return out

    def _check_image(self, image: np.ndarray, which: str) -> np.ndarray:
        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] in (3, 4):
            code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            img = cv2.cvtColor(img, code)
        if img.shape != (self.rig.height, self.rig.width):
            raise DataError(
                f"{which} image is {img.shape}, expected ({self.rig.height}, {self.rig.width}) "
                "as in the camera calibration"
            )
        if img.dtype != np.uint8:
            raise DataError(f"{which} image has dtype {img.dtype}, expected 8-bit grey (uint8)")
        return img

    def _median_displacement(self) -> float:
        tr = self._tracks
        shared = ~np.isnan(tr.lkf_pts[:, 0])
        if not shared.any():
            return float("inf")
        return float(np.median(np.linalg.norm(tr.pts[shared] - tr.lkf_pts[shared], axis=1)))

    def _is_keyframe(self, stamp_ns: int) -> bool:
        c = self.config
        if self._lkf_stamp_ns is None or self._force:
            return True
        dt = 1e-9 * (stamp_ns - self._lkf_stamp_ns)
        if dt >= c.max_keyframe_interval_s:
            return True
        n = len(self._tracks)
        if n < c.min_tracks_for_keyframe <= self._lkf_n_tracks:
            return True  # tracks were just lost (fast motion, dropped frames): refill now
        if dt < c.min_keyframe_interval_s:
            return False
        moving = self._median_displacement() >= c.low_disparity_px
        return moving or self._last_mono_status is not TrackingStatus.LOW_DISPARITY

    # ------------------------------------------------------------------ keyframes
    def _load_right(self, right: Callable[[], np.ndarray | None]) -> np.ndarray | None:
        """A keyframe's right image, checked and rectified (None: missing, unreadable, or of
        the wrong size or type: the keyframe goes on without stereo)."""
        try:
            img = right()
            return None if img is None else self.rig.rectify_right(self._check_image(img, "right"))
        except (DataError, OSError):
            return None

    def _right_rect(self, right: RightImage) -> Future[np.ndarray | None] | np.ndarray | None:
        """The rectified right image, or its loading started in the loader thread (decoding
        and rectifying release the GIL: they overlap this keyframe's RANSAC and detection)."""
        if right is None or isinstance(right, np.ndarray):
            return right if right is None else self.rig.rectify_right(right)
        if self._loader is None:
            self._loader = ThreadPoolExecutor(1, thread_name_prefix="chimera-right-image")
        return self._loader.submit(self._load_right, right)

    def _process_keyframe(
        self, stamp_ns: int, left_rect: np.ndarray, right: RightImage, n_tracked: int
    ) -> FrontendOutput:
        c = self.config
        tr = self._tracks
        first = self._lkf_stamp_ns is None
        pending = self._right_rect(right)
        right_failed = False
        R_known = self._R_lkf_cur.copy() if (self._rotation_known and not first) else None

        mono_status, n_mono, R_out = TrackingStatus.DISABLED, 0, None
        if not first:
            mono_status, n_mono, R_out, imu_ok = self._mono_ransac(R_known)
            if not imu_ok:
                R_known = None  # the vision disagrees with the gyro: stereo RANSAC without it
        clock = self.clock
        clock.lap("ransac")

        tr.age += 1
        self._expire_old_tracks()

        n_new = max(c.max_features - len(tr), 0)
        new_pts = detect_features(
            left_rect,
            tr.pts,
            n_new,
            quality_level=c.quality_level,
            min_distance=c.min_distance_px,
            block_size=c.block_size,
            grid_cols=c.grid_cols,
            grid_rows=c.grid_rows,
            subpix_half_window=c.subpix_half_window,
        )
        n_new = len(new_pts)
        tr.add(np.arange(self._next_id, self._next_id + n_new, dtype=np.int64), new_pts)
        self._next_id += n_new
        clock.lap("detect")

        uR = np.full(len(tr), np.nan)
        stereo_status, t_out = TrackingStatus.DISABLED, None
        right_rect = pending.result() if isinstance(pending, Future) else pending
        if isinstance(pending, Future) and right_rect is None:
            right_failed = True
        if right_rect is not None:
            clock.lap("rectify")
            fb = self.rig.fx_baseline
            uR, _, _ = match_stereo(
                left_rect,
                right_rect,
                tr.pts,
                min_disparity=fb / c.max_depth_m,
                max_disparity=fb / c.min_depth_m,
                patch_half_width=c.stereo_patch_half_width,
                patch_half_height=c.stereo_patch_half_height,
                min_ncc=c.stereo_min_ncc,
                uniqueness_margin=c.stereo_uniqueness_margin,
                lr_tolerance_px=c.stereo_lr_tolerance_px,
                min_texture_std=c.stereo_min_texture_std,
                left_right_check=c.stereo_left_right_check,
            )
            clock.lap("stereo")
            stereo_status, R_stereo, t_out = self._stereo_ransac(uR, R_known, first)
            if R_known is None and R_stereo is not None:
                R_out = R_stereo  # 3D-3D (Arun) rotation beats 5-point on short baselines
            clock.lap("ransac")

        out = self._output(
            stamp_ns, True, mono_status, stereo_status, uR, R_out, t_out, n_tracked, n_mono, n_new
        )
        out.left_rect, out.right_rect, out.right_failed = left_rect, right_rect, right_failed
        tr.lkf_pts = tr.pts.copy()
        tr.lkf_stereo = out.stereo_meas.copy()
        self._lkf_stamp_ns = stamp_ns
        self._lkf_n_tracks = len(tr)
        self._R_lkf_cur = np.eye(3)
        self._rotation_known = True
        self._last_mono_status = mono_status
        self._force = False
        clock.lap("output")
        return out

    def _expire_old_tracks(self) -> None:
        """Drop tracks older than ``max_track_age_keyframes``, oldest first, but at most
        ``max_expired_tracks_per_keyframe`` per keyframe: features detected together (all of
        them at the first keyframe) would otherwise expire together and leave one keyframe
        with nothing but first observations."""
        c = self.config
        tr = self._tracks
        expired = np.flatnonzero(tr.age > c.max_track_age_keyframes)
        if len(expired) == 0:
            return
        order = np.lexsort((tr.ids[expired], -tr.age[expired]))  # oldest, then lowest id
        keep = np.ones(len(tr), bool)
        keep[expired[order[: c.max_expired_tracks_per_keyframe]]] = False
        tr.keep(keep)

    def _mono_ransac(
        self, R_known: np.ndarray | None
    ) -> tuple[TrackingStatus, int, np.ndarray | None, bool]:
        """KF-to-KF mono RANSAC on tracks seen at the last keyframe; outliers are killed.

        Returns (status, inliers, rotation, whether the IMU rotation was confirmed). With the
        IMU rotation the 2-point solver runs first; if it explains too few tracks (e.g. the
        gyro bias is still unknown) the 5-point solver is tried and wins if clearly better.
        """
        c = self.config
        tr = self._tracks
        shared = np.flatnonzero(~np.isnan(tr.lkf_pts[:, 0]))
        if len(shared) < c.min_mono_inliers:
            return TrackingStatus.FEW_MATCHES, 0, R_known, True
        x_ref = self.rig.bearings(tr.lkf_pts[shared])
        x_cur = self.rig.bearings(tr.pts[shared])
        res, imu_ok = None, R_known is not None
        if R_known is not None:
            res = mono_ransac_known_rotation(
                x_ref,
                x_cur,
                R_known,
                focal=self.rig.fx,
                threshold_px=c.mono_ransac_threshold_px,
                iterations=c.mono_ransac_iterations,
                rng=self._rng,
            )
        if res is None or res.inliers.mean() < c.mono_imu_check_inlier_ratio:
            res5 = mono_ransac_5point(
                x_ref, x_cur, focal=self.rig.fx, threshold_px=c.mono_ransac_threshold_px
            )
            if res is None or res5.inliers.sum() > 1.2 * res.inliers.sum():
                res, imu_ok = res5, False
        n_inl = int(res.inliers.sum())
        if n_inl < c.min_mono_inliers:
            return TrackingStatus.FEW_MATCHES, n_inl, R_known, imu_ok
        keep = np.ones(len(tr), bool)
        keep[shared[~res.inliers]] = False
        inl = shared[res.inliers]
        disparity = np.median(np.linalg.norm(tr.pts[inl] - tr.lkf_pts[inl], axis=1))
        tr.keep(keep)
        status = (
            TrackingStatus.LOW_DISPARITY if disparity < c.low_disparity_px else TrackingStatus.VALID
        )
        return status, n_inl, res.R, imu_ok

    def _stereo_ransac(
        self, uR: np.ndarray, R_known: np.ndarray | None, first: bool
    ) -> tuple[TrackingStatus, np.ndarray | None, np.ndarray | None]:
        """KF-to-KF 3D RANSAC; inconsistent stereo matches get uR = NaN (in place)."""
        c = self.config
        tr = self._tracks
        valid = ~np.isnan(uR)
        if first:
            ok = valid.sum() >= c.min_stereo_inliers
            return (TrackingStatus.VALID if ok else TrackingStatus.FEW_MATCHES), None, None
        common = np.flatnonzero(valid & ~np.isnan(tr.lkf_stereo[:, 1]))
        if len(common) < c.min_stereo_inliers:
            return TrackingStatus.FEW_MATCHES, None, None
        s_ref = tr.lkf_stereo[common]
        s_cur = np.column_stack([tr.pts[common, 0], uR[common], tr.pts[common, 1]])
        p_ref = self.rig.backproject(s_ref[:, 0], s_ref[:, 1], s_ref[:, 2])
        p_cur = self.rig.backproject(s_cur[:, 0], s_cur[:, 1], s_cur[:, 2])
        sigma = c.stereo_ransac_pixel_sigma
        cov_ref = stereo_covariances(self.rig.backproject_jacobian(s_ref), sigma)
        cov_cur = stereo_covariances(self.rig.backproject_jacobian(s_cur), sigma)
        if R_known is not None:
            res = stereo_ransac_1point(
                p_ref,
                p_cur,
                cov_ref,
                cov_cur,
                R_known,
                threshold=c.stereo_ransac_threshold,
                chi2_threshold=c.stereo_ransac_chi2,
            )
        else:
            res = stereo_ransac_arun(
                p_ref,
                p_cur,
                cov_ref,
                cov_cur,
                threshold=c.stereo_ransac_chi2,
                iterations=c.stereo_ransac_iterations,
                rng=self._rng,
            )
        if res.inliers.sum() < c.min_stereo_inliers:
            return TrackingStatus.FEW_MATCHES, None, None
        uR[common[~res.inliers]] = np.nan
        return TrackingStatus.VALID, res.R, res.t

    def _output(
        self,
        stamp_ns: int,
        is_keyframe: bool,
        mono_status: TrackingStatus,
        stereo_status: TrackingStatus,
        uR: np.ndarray,
        R_lkf_cur: np.ndarray | None,
        t_lkf_cur: np.ndarray | None,
        n_tracked: int,
        n_mono: int,
        n_new: int,
    ) -> FrontendOutput:
        tr = self._tracks
        meas = np.column_stack([tr.pts[:, 0], uR, tr.pts[:, 1]])
        points = (
            self.rig.backproject(meas[:, 0], meas[:, 1], meas[:, 2])
            if is_keyframe
            else np.full((len(tr), 3), np.nan)
        )
        return FrontendOutput(
            stamp_ns=int(stamp_ns),
            is_keyframe=is_keyframe,
            mono_status=mono_status,
            stereo_status=stereo_status,
            landmark_ids=tr.ids.copy(),
            stereo_meas=meas,
            keypoints_raw=self.rig.unrectify_points_left(tr.pts),
            points_cam=points,
            R_lkf_cur=R_lkf_cur,
            t_lkf_cur=t_lkf_cur,
            n_tracked=n_tracked,
            n_mono_inliers=n_mono,
            n_stereo_inliers=int(np.count_nonzero(~np.isnan(uR))),
            n_new_features=n_new,
            timing_ms=0.0,
        )
