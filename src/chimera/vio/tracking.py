"""The tracking step of the VIO (Kimera's frontend thread): IMU buffering, feature tracking,
IMU-rate prediction from the newest published estimate, and detection of sensor incidents.

It reads the estimation step's output only as the immutable :class:`NavEstimate` the caller
passes in, and hands keyframes over as :class:`KeyframeJob` objects it never touches again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from chimera.errors import DataError
from chimera.io.euroc import GroundTruth
from chimera.vio.backend import NavEstimate
from chimera.vio.camera import StereoRig
from chimera.vio.config import VioConfig
from chimera.vio.frontend import FrontendOutput, PreparedImage, RightImage, StereoFrontend
from chimera.vio.imu import ImuBuffer, ImuNoise, gyro_rotation, integrate_segment
from chimera.vio.initialization import (
    gravity_aligned_rotation,
    ground_truth_state,
    is_still,
    static_initialization,
)
from chimera.vio.state import MAX_LISTED_EVENTS, EventLog, FrameLike, KeyframeJob, State, Status


@dataclass
class TrackingReport:
    """The tracking step's counters (sensor incidents and feature statistics)."""

    frames: int = 0
    dropped_frames: int = 0
    frames_without_right: int = 0
    frames_without_left: int = 0
    blank_frames: int = 0
    imu_gaps: int = 0
    longest_imu_gap_s: float = 0.0
    tracked_features: int = 0  # summed over frames
    mono_inliers: int = 0  # summed over keyframes
    stereo_inliers: int = 0
    new_features: int = 0
    frontend_status: dict[str, int] = field(default_factory=dict)


class TrackingStep:
    """Per frame: buffer the IMU, track features, predict; a keyframe becomes a job."""

    def __init__(
        self,
        rig: StereoRig,
        noise: ImuNoise,
        imu_rate_hz: float,
        config: VioConfig,
        ground_truth: GroundTruth | None,
        events: EventLog,
    ) -> None:
        self.config = config
        self.noise = noise
        self.imu_rate_hz = imu_rate_hz
        self.ground_truth = ground_truth
        self.events = events
        self.report = TrackingReport()
        self.frontend_ms: list[float] = []
        self._pim_params = noise.preintegration_params()
        self.frontend = StereoFrontend(rig, config.frontend)
        self.imu = ImuBuffer()
        self._prev_stamp: int | None = None
        self._first_stamp: int | None = None
        self._frame_period_ns: int | None = None
        self._gap_since_kf = 0.0  # longest IMU gap since the last keyframe (s)
        self._forwarded_ns: int | None = None  # IMU samples up to here went into a job
        self._base: NavEstimate | None = None  # propagation origin: the newest estimate seen
        self._prop_pim: gtsam.PreintegratedImuMeasurements | None = None
        self._base_gtsam: tuple[gtsam.NavState, gtsam.imuBias.ConstantBias] | None = None
        self._prop_t: int = 0
        self._fallback = False  # initialized from gravity alone (start neither still nor aligned)

    def track(self, frame: FrameLike, latest: NavEstimate | None) -> State | KeyframeJob:
        """The frame's state predicted from ``latest`` (the newest published estimate), or a
        keyframe's job."""
        stamp = int(frame.stamp_ns)
        self.report.frames += 1
        if self._prev_stamp is not None and stamp <= self._prev_stamp:
            self.events.record(stamp, "out_of_order_frame")
            return State.without_estimate(stamp, None, Status.SKIPPED)
        if latest is not None and latest is not self._base:
            self._reset_propagation(latest)
        self._check_frame_gap(stamp)
        new_imu = self._add_imu(frame, stamp)
        try:
            left, right = self._images(frame, stamp)
        except DataError as e:  # wrong image size/type for this frame only
            self.report.frames_without_left += 1
            self.events.record(stamp, "bad_image", detail=str(e))
            left = None
        if left is None:  # unreadable: behave as a dropped frame, keep propagating
            return self._tracked(stamp, self._predicted_state(stamp, None, new_imu))

        bias_g = self._current_bias()[3:]
        R_pred = None
        if self._prev_stamp is not None and len(self.imu):
            R_pred = gyro_rotation(self.imu, self._prev_stamp, stamp, bias_g)

        init_state = None
        if self._base is None:
            init_state = self._initial_state_before_frontend(stamp)
            if init_state is not None:
                self.frontend.force_keyframe()
        try:
            out = self.frontend.process(stamp, left, right, R_pred)
        except DataError as e:  # wrong image size/type for this frame only
            self.report.frames_without_left += 1
            self.events.record(stamp, "bad_image", detail=str(e))
            return self._tracked(stamp, self._predicted_state(stamp, None, new_imu))
        self.frontend_ms.append(out.timing_ms)
        if out.right_failed:
            self.report.frames_without_right += 1
            self.events.record(stamp, "no_right_image")
        self._count_frontend(out)
        if out.is_keyframe:
            return self._tracked(stamp, self._keyframe_job(out, stamp, init_state, new_imu))
        return self._tracked(stamp, self._predicted_state(stamp, out, new_imu))

    def _tracked(self, stamp: int, result: State | KeyframeJob) -> State | KeyframeJob:
        self._prev_stamp = stamp
        self._prune_imu(stamp)
        return result

    def _keyframe_job(
        self, out: FrontendOutput, stamp: int, init_state: NavEstimate | None, new_imu: np.ndarray
    ) -> KeyframeJob:
        imu_stamps, imu_poses = self._propagate_samples(new_imu)
        initializing = self._base is None
        gap, guess = self._gap_since_kf, None
        if not initializing:
            if gap > self.config.incidents.reinit_imu_gap_s:
                guess = self._propagate(stamp)
            self._gap_since_kf = 0.0
        method = None
        if init_state is not None:
            method = "ground-truth" if self.config.init.method == "ground-truth" else "static"
            if self._fallback:
                method = "gravity-only"
        samples = self.imu.samples_after(self._forwarded_ns)
        self._forwarded_ns = self.imu.last_stamp_ns
        return KeyframeJob(
            out, samples, initializing, init_state, method, gap, guess, imu_stamps, imu_poses
        )

    # -- sensors -------------------------------------------------------------------------

    def _check_frame_gap(self, stamp: int) -> None:
        if self._first_stamp is None:
            self._first_stamp = stamp
        if self._prev_stamp is None:
            return
        gap = stamp - self._prev_stamp
        if self._frame_period_ns is None or gap < self._frame_period_ns:
            self._frame_period_ns = gap
        if gap > self.config.incidents.dropped_frame_factor * self._frame_period_ns:
            missed = round(gap / self._frame_period_ns) - 1
            self.report.dropped_frames += missed
            self.events.record(stamp, "dropped_frames", count=missed, gap_s=gap * 1e-9)

    def _add_imu(self, frame: FrameLike, stamp: int) -> np.ndarray:
        stamps = np.asarray(frame.imu_stamps_ns, dtype=np.int64)
        spacing = self.imu.append(stamps, frame.imu_acc, frame.imu_gyro)
        last = self.imu.last_stamp_ns
        # the interval since the last sample also counts (no samples at all this frame)
        pending = (stamp - last) * 1e-9 if last is not None else 0.0
        gaps = [g for g in np.r_[spacing, pending] if g > self.config.imu.max_gap_s]
        if gaps:
            longest = float(max(gaps))
            self._gap_since_kf = max(self._gap_since_kf, longest)
            if any(g > self.config.imu.max_gap_s for g in spacing):
                self.report.imu_gaps += 1
                self.report.longest_imu_gap_s = max(self.report.longest_imu_gap_s, longest)
                self.events.record(stamp, "imu_gap", seconds=longest)
        if last is None:
            return np.empty(0, np.int64)
        return stamps[stamps > (self._prev_stamp if self._prev_stamp is not None else -1)]

    def prepare(self, frame: FrameLike) -> None:
        """Check and rectify the frame's left image ahead of :meth:`track` (the frame reader's
        thread), kept on the frame as ``prepared``; a frame that cannot take it, or whose
        image fails, is left for :meth:`track`, which does the same work and reports."""
        try:
            frame.prepared = self.frontend.prepare(frame.left)  # type: ignore[attr-defined]
        except Exception:  # the tracking step meets it (and reports it) in order
            return

    def _images(self, frame: FrameLike, stamp: int) -> tuple[PreparedImage | None, RightImage]:
        """The left image prepared (DataError when of the wrong size or type), and the right
        one or its loader: a frame that lists its right image (``right_listed``, as the
        dataset reader's frames do) decodes it only when the frontend needs it (keyframes);
        any other frame's is read now."""
        left = getattr(frame, "prepared", None)
        if isinstance(left, PreparedImage):
            frame.prepared = None  # type: ignore[attr-defined]  # queued frames hold it no longer
        if not (isinstance(left, PreparedImage) and left.rig is self.frontend.rig):
            try:
                raw = frame.left
            except (DataError, OSError) as e:
                self.report.frames_without_left += 1
                self.events.record(stamp, "no_left_image", detail=str(e))
                return None, None
            left = self.frontend.prepare(raw)
        right: RightImage
        listed = getattr(frame, "right_listed", None)
        if listed is None:
            try:
                right = frame.right
            except (DataError, OSError):
                right = None
        else:
            right = (lambda: frame.right) if listed else None
        if right is None:
            self.report.frames_without_right += 1
            self.events.record(stamp, "no_right_image")
        # every 4th pixel in each direction: a blank frame is blank everywhere
        if left.std < self.config.incidents.blank_image_std:
            self.report.blank_frames += 1
            if self.report.blank_frames <= MAX_LISTED_EVENTS // 4:
                self.events.record(stamp, "blank_frame")
        return left, right

    def _prune_imu(self, stamp: int) -> None:
        """Keep the static-init window, the propagation origin and what no job carried yet."""
        keep_from = stamp - int((self.config.init.static_window_s + 0.5) * 1e9)
        if self._base is not None:
            keep_from = min(keep_from, self._base.stamp_ns)
        if self._forwarded_ns is not None:
            keep_from = min(keep_from, self._forwarded_ns)
        self.imu.prune_before(keep_from)

    def _count_frontend(self, out: FrontendOutput) -> None:
        r = self.report
        r.tracked_features += out.n_tracked
        if out.is_keyframe:
            r.mono_inliers += out.n_mono_inliers
            r.stereo_inliers += out.n_stereo_inliers
            r.new_features += out.n_new_features
            for s in (f"mono_{out.mono_status.value}", f"stereo_{out.stereo_status.value}"):
                r.frontend_status[s] = r.frontend_status.get(s, 0) + 1

    def _current_bias(self) -> np.ndarray:
        return self._base.bias if self._base is not None else np.zeros(6)

    # -- is this frame a start? (still, ground truth, or waited too long) ---------------

    def _initial_state_before_frontend(self, stamp: int) -> NavEstimate | None:
        """A state at this frame if it can start the backend now (static or ground truth)."""
        c = self.config
        if c.init.method == "ground-truth":
            assert self.ground_truth is not None
            state = ground_truth_state(self.ground_truth, stamp)
            if state is not None and self.ground_truth.gyro_bias is None:
                state.bias = self._biases_at_rest(stamp, state)
            return state
        if is_still(self.imu, stamp, c.init, self.imu_rate_hz):
            return static_initialization(self.imu, stamp, c.init, self.noise.gravity)
        assert self._first_stamp is not None
        if (stamp - self._first_stamp) * 1e-9 > c.incidents.max_init_wait_s:
            return self._gravity_only_state(stamp)
        return None

    def _biases_at_rest(self, stamp: int, gt: NavEstimate) -> np.ndarray:
        """Ground truth without biases (8-column files): if it shows the platform at rest, the
        mean IMU over the static window is bias + gravity; otherwise start from zero."""
        if np.linalg.norm(gt.velocity) > 0.05:
            return np.zeros(6)
        t0 = stamp - int(self.config.init.static_window_s * 1e9)
        acc, _, gyro, _, n = self.imu.mean_and_var(t0, stamp)
        if n == 0:
            return np.zeros(6)
        return np.r_[acc - gt.pose[:3, :3].T @ np.array([0.0, 0.0, self.noise.gravity]), gyro]

    def _gravity_only_state(self, stamp: int) -> NavEstimate:
        """Last resort for a start that is neither still nor alignable: mean acc ≈ gravity."""
        t0 = stamp - int(self.config.init.static_window_s * 1e9)
        acc, _, gyro, _, _ = self.imu.mean_and_var(t0, stamp)
        T = np.eye(4)
        if np.linalg.norm(acc) > 1e-6:
            T[:3, :3] = gravity_aligned_rotation(acc)
        self._fallback = True
        return NavEstimate(stamp, T, np.zeros(3), np.r_[np.zeros(3), gyro])

    # -- IMU-rate propagation from the newest estimate ----------------------------------

    def _reset_propagation(self, est: NavEstimate) -> None:
        self._base = est
        self._base_gtsam = (est.nav_state(), est.imu_bias())
        self._prop_pim = gtsam.PreintegratedImuMeasurements(self._pim_params, est.imu_bias())
        self._prop_t = est.stamp_ns

    def _propagate(self, t_ns: int) -> NavEstimate:
        assert self._base is not None and self._prop_pim is not None
        assert self._base_gtsam is not None
        if t_ns > self._prop_t:
            self.imu.integrate(self._prop_pim, self._prop_t, t_ns)
            self._prop_t = t_ns
        nav = self._prop_pim.predict(*self._base_gtsam)
        return NavEstimate(t_ns, nav.pose().matrix(), np.asarray(nav.velocity()), self._base.bias)

    def _propagate_samples(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pose at each new IMU stamp. The samples' intervals come from one
        :meth:`ImuBuffer.segments` call, each its own piece ending at the next stamp, so the
        same measurements are integrated as by one :meth:`_propagate` per stamp (bit for bit)
        at a fraction of the cost."""
        if self._base is None or len(stamps) == 0:
            return np.empty(0, np.int64), np.empty((0, 4, 4))
        stamps = stamps[stamps > self._prop_t]
        if len(stamps) == 0:
            return stamps, np.empty((0, 4, 4))
        assert self._prop_pim is not None and self._base_gtsam is not None
        pim, base = self._prop_pim, self._base_gtsam
        out = np.empty((len(stamps), 4, 4))
        acc, gyro, dt = self.imu.segments(self._prop_t, int(stamps[-1]))
        first = 0
        if len(dt) != len(stamps):
            # not one piece per stamp (a new estimate starts further back): the first stamp
            # on its own, as one _propagate call would, then one piece per stamp
            out[0] = self._propagate(int(stamps[0])).pose
            first = 1
            acc, gyro, dt = self.imu.segments(self._prop_t, int(stamps[-1]))
            if len(dt) != len(stamps) - 1:  # irregular samples: one call each
                poses = [self._propagate(int(s)).pose for s in stamps[1:]]
                out[1:] = np.array(poses).reshape(-1, 4, 4)
                return stamps, out
        for k in range(first, len(stamps)):
            j = k - first
            integrate_segment(pim, acc[j], gyro[j], float(dt[j]))
            out[k] = pim.predict(*base).pose().matrix()
        self._prop_t = int(stamps[-1])
        return stamps, out

    def _predicted_state(
        self, stamp: int, out: FrontendOutput | None, new_imu: np.ndarray
    ) -> State:
        if self._base is None:
            return State.without_estimate(stamp, out, Status.INITIALIZING)
        imu_stamps, imu_poses = self._propagate_samples(new_imu)
        est = self._propagate(stamp)
        return State.of(est, False, Status.TRACKING, out, imu_stamps, imu_poses)
