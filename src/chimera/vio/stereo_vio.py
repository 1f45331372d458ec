"""The per-frame VIO step: IMU buffering, frontend, initialization, backend, IMU-rate propagation.

``StereoVio.process(frame) -> State`` is the whole system for one stereo frame, independent of
how frames arrive (the CLI runner, a notebook, a test). It is two steps that may run in two
threads, as Kimera's frontend and backend do: :meth:`StereoVio.track` (IMU buffering, feature
tracking, IMU-rate prediction) returns the frame's state, or on a keyframe a
:class:`KeyframeJob` for :meth:`StereoVio.estimate` (initialization, the smoother). The job
carries everything the backend reads, its IMU samples included, and the backend publishes each
estimate as one immutable object, so the steps share no mutable state; with both steps in one
thread the result is the sequential, deterministic one.

It never raises on bad sensor data: dropped frames, IMU gaps, blank images and missing right
images are absorbed (IMU prediction, mono-only observations, down-weighted IMU factors,
smoother restarts) and counted in ``report``.
"""

from __future__ import annotations

import enum
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import gtsam
import numpy as np

from chimera.errors import ConfigError, DataError
from chimera.io.euroc import EurocDataset, GroundTruth
from chimera.io.sensor_yaml import ImuCalibration
from chimera.vio.backend import KeyframeMeasurements, NavEstimate, VioBackend
from chimera.vio.camera import StereoRig
from chimera.vio.config import VioConfig
from chimera.vio.frontend import FrontendOutput, StereoFrontend, TrackingStatus
from chimera.vio.imu import ImuBuffer, ImuNoise, gyro_rotation
from chimera.vio.initialization import (
    VisualInertialAligner,
    gravity_aligned_rotation,
    ground_truth_state,
    is_still,
    static_initialization,
)

#: At most this many individual events are listed in the report (counts are always complete).
MAX_LISTED_EVENTS = 200
#: Keyframes with fewer stereo/mono observations than this are reported as vision lost.
MIN_VISION_OBSERVATIONS = 10
#: The frontend and backend threads both record events.
_EVENT_LOCK = threading.Lock()


class Status(enum.StrEnum):
    INITIALIZING = "initializing"
    SKIPPED = "skipped"  # out-of-order frame: ignored
    TRACKING = "tracking"
    STATIONARY = "stationary"
    VISION_LOST = "vision_lost"
    RECOVERED = "recovered"


class FrameLike(Protocol):
    """What ``process`` reads from a frame (``chimera.io.euroc.StereoFrame`` fits)."""

    stamp_ns: int
    imu_stamps_ns: np.ndarray
    imu_acc: np.ndarray
    imu_gyro: np.ndarray

    @property
    def left(self) -> np.ndarray: ...
    @property
    def right(self) -> np.ndarray | None: ...


@dataclass
class State:
    """The estimate after one frame. ``pose`` is T_world_body (4x4); bias is [acc, gyro]."""

    stamp_ns: int
    pose: np.ndarray
    velocity: np.ndarray
    bias: np.ndarray
    is_keyframe: bool
    status: Status
    imu_stamps_ns: np.ndarray  # IMU-rate propagation over this frame's samples
    imu_poses: np.ndarray  # (n, 4, 4)
    frontend: FrontendOutput | None = None

    @property
    def initialized(self) -> bool:
        """The state carries an estimate (the pipeline is initialized, the frame was used)."""
        return self.status not in (Status.INITIALIZING, Status.SKIPPED)

    @property
    def t(self) -> float:
        """Stamp in seconds."""
        return self.stamp_ns * 1e-9


@dataclass
class VioReport:
    """What happened, for status.json."""

    frames: int = 0
    keyframes: int = 0
    init_method: str | None = None
    init_stamp_ns: int | None = None
    dropped_frames: int = 0
    frames_without_right: int = 0
    frames_without_left: int = 0
    blank_frames: int = 0
    imu_gaps: int = 0
    longest_imu_gap_s: float = 0.0
    reinitializations: int = 0
    stationary_keyframes: int = 0
    vision_lost_keyframes: int = 0
    tracked_features: int = 0  # summed over frames
    mono_inliers: int = 0  # summed over keyframes
    stereo_inliers: int = 0
    new_features: int = 0
    frontend_status: dict[str, int] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    n_events: int = 0

    def event(self, stamp_ns: int, kind: str, **detail: Any) -> None:
        with _EVENT_LOCK:
            self.n_events += 1
            if len(self.events) < MAX_LISTED_EVENTS:
                self.events.append({"t": stamp_ns * 1e-9, "kind": kind, **detail})


@dataclass
class KeyframeJob:
    """A keyframe from :meth:`StereoVio.track` to :meth:`StereoVio.estimate`."""

    out: FrontendOutput
    imu: tuple[np.ndarray, np.ndarray, np.ndarray]  # (stamps, acc, gyro) since the last job
    initializing: bool  # the frontend had no estimate yet when it made the job
    init_state: NavEstimate | None  # a start state found at this frame (still / ground truth)
    init_method: str | None
    imu_gap_s: float  # longest IMU gap since the previous keyframe
    reinit_guess: NavEstimate | None  # propagated state: the gap broke the IMU chain
    imu_stamps_ns: np.ndarray  # IMU-rate propagation over this frame's samples
    imu_poses: np.ndarray

    @property
    def stamp_ns(self) -> int:
        return self.out.stamp_ns


class StereoVio:
    """Stereo-inertial odometry, one frame at a time (``process``), or as two steps."""

    def __init__(
        self,
        rig: StereoRig,
        imu_calibration: ImuCalibration,
        config: VioConfig | None = None,
        ground_truth: GroundTruth | None = None,
    ):
        self.config = config or VioConfig()
        c = self.config
        if c.init.method == "ground-truth" and ground_truth is None:
            raise ConfigError("init method 'ground-truth' needs a dataset with ground truth")
        if not np.allclose(imu_calibration.T_BS, np.eye(4), atol=1e-9):
            raise ConfigError(
                "imu0 T_BS must be the identity: the body frame is the IMU frame (EuRoC convention)"
            )
        self.rig = rig
        self.imu_rate_hz = float(imu_calibration.rate_hz)
        self.noise = ImuNoise.from_calibration(imu_calibration, c.imu)
        self.report = VioReport()
        self.frontend_ms: list[float] = []
        self.backend_ms: list[float] = []
        self._pim_params = self.noise.preintegration_params()
        self._latest: NavEstimate | None = None  # the backend's newest estimate, never mutated
        # -- frontend step (track) --
        self.frontend = StereoFrontend(rig, c.frontend)
        self.ground_truth = ground_truth
        self.imu = ImuBuffer()
        self._prev_stamp: int | None = None
        self._first_stamp: int | None = None
        self._frame_period_ns: int | None = None
        self._gap_since_kf = 0.0  # longest IMU gap since the last keyframe (s)
        self._forwarded_ns: int | None = None  # IMU samples up to here went into a job
        self._base: NavEstimate | None = None  # propagation origin: the newest estimate seen
        self._prop_pim: gtsam.PreintegratedImuMeasurements | None = None
        self._prop_t: int = 0
        self._fallback = False  # initialized from gravity alone (start neither still nor aligned)
        # -- backend step (estimate) --
        self.backend = VioBackend(rig, self.noise, c.backend)
        self.aligner = VisualInertialAligner(self.noise, c.init)
        self._backend_imu = ImuBuffer()
        self._recoveries_seen = 0

    @classmethod
    def from_dataset(cls, ds: EurocDataset, config: VioConfig | None = None) -> StereoVio:
        rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
        return cls(rig, ds.imu, config, ds.ground_truth)

    def process(self, frame: FrameLike) -> State:
        """Both steps for one frame."""
        result = self.track(frame)
        return result if isinstance(result, State) else self.estimate(result)

    # -- frontend step -------------------------------------------------------------------

    def track(self, frame: FrameLike) -> State | KeyframeJob:
        """Buffer the IMU and track features: the frame's state, or a keyframe's job."""
        stamp = int(frame.stamp_ns)
        self.report.frames += 1
        if self._prev_stamp is not None and stamp <= self._prev_stamp:
            self.report.event(stamp, "out_of_order_frame")
            return self._no_estimate(stamp, None, Status.SKIPPED)
        latest = self._latest
        if latest is not None and latest is not self._base:
            self._reset_propagation(latest)
        self._check_frame_gap(stamp)
        new_imu = self._add_imu(frame, stamp)
        left, right = self._images(frame, stamp)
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
            self.report.event(stamp, "bad_image", detail=str(e))
            return self._tracked(stamp, self._predicted_state(stamp, None, new_imu))
        self.frontend_ms.append(out.timing_ms)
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
            self.report.event(stamp, "dropped_frames", count=missed, gap_s=gap * 1e-9)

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
                self.report.event(stamp, "imu_gap", seconds=longest)
        if last is None:
            return np.empty(0, np.int64)
        return stamps[stamps > (self._prev_stamp if self._prev_stamp is not None else -1)]

    def _images(self, frame: FrameLike, stamp: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        try:
            left = frame.left
        except (DataError, OSError) as e:
            self.report.frames_without_left += 1
            self.report.event(stamp, "no_left_image", detail=str(e))
            return None, None
        try:
            right = frame.right
        except (DataError, OSError):
            right = None
        if right is None:
            self.report.frames_without_right += 1
            self.report.event(stamp, "no_right_image")
        # every 4th pixel in each direction: a blank frame is blank everywhere
        blank_std = self.config.incidents.blank_image_std
        if left is not None and float(np.std(left[::4, ::4])) < blank_std:
            self.report.blank_frames += 1
            if self.report.blank_frames <= MAX_LISTED_EVENTS // 4:
                self.report.event(stamp, "blank_frame")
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

    # -- initialization (frontend step: is this frame a start?) --------------------------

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

    def vo_body_motion(self, out: FrontendOutput) -> np.ndarray | None:
        """Stereo-VO body motion last KF <- this KF, if the frontend estimated it."""
        if (
            out.R_lkf_cur is None
            or out.t_lkf_cur is None
            or out.stereo_status is not TrackingStatus.VALID
        ):
            return None
        T_c = np.eye(4)
        T_c[:3, :3], T_c[:3, 3] = out.R_lkf_cur, out.t_lkf_cur
        T_BC = self.rig.T_B_Lrect
        return T_BC @ T_c @ np.linalg.inv(T_BC)

    def _uninitialized(self, stamp: int, out: FrontendOutput | None) -> State:
        return self._no_estimate(stamp, out, Status.INITIALIZING)

    @staticmethod
    def _no_estimate(stamp: int, out: FrontendOutput | None, status: Status) -> State:
        nan = np.full(3, np.nan)
        return State(
            stamp,
            np.full((4, 4), np.nan),
            nan,
            np.full(6, np.nan),
            False,
            status,
            np.empty(0, np.int64),
            np.empty((0, 4, 4)),
            out,
        )

    # -- backend step --------------------------------------------------------------------

    def estimate(self, job: KeyframeJob) -> State:
        """Initialize, or add the keyframe to the smoother; publish the new estimate."""
        imu_stamps, acc, gyro = job.imu
        self._backend_imu.append(imu_stamps, acc, gyro)
        if self.backend.initialized:
            state = self._keyframe(job)
        else:
            state = self._initialize(job)
        # keep what the next keyframe integrates from: the newest estimate, or while
        # initializing, the alignment window
        keep_from = job.stamp_ns
        if self.backend.initialized:
            keep_from = min(keep_from, self.backend.latest.stamp_ns)
        elif self.aligner.stamps_ns:
            keep_from = min(keep_from, self.aligner.stamps_ns[0])
        self._backend_imu.prune_before(keep_from)
        return state

    def _publish(self, est: NavEstimate) -> None:
        self._latest = NavEstimate(
            est.stamp_ns, est.pose.copy(), est.velocity.copy(), est.bias.copy()
        )

    def _initialize(self, job: KeyframeJob) -> State:
        out, stamp, init_state = job.out, job.stamp_ns, job.init_state
        method = job.init_method
        if init_state is None and self.config.init.method == "auto":
            self.aligner.add_keyframe(stamp, self.vo_body_motion(out))
            if self.aligner.ready:
                res = self.aligner.solve(self._backend_imu)
                if res is not None:
                    init_state, method = res.state, "visual-inertial-alignment"
        if init_state is None:
            return self._uninitialized(stamp, out)
        init_state.stamp_ns = stamp
        est = self.backend.initialize(self._measurements(out), init_state)
        self.report.init_method = method
        self.report.init_stamp_ns = stamp
        self.report.event(stamp, "initialized", method=method)
        self.report.keyframes += 1
        self._publish(est)
        return self._state(
            est, True, Status.TRACKING, out, np.empty(0, np.int64), np.empty((0, 4, 4))
        )

    # -- keyframes in the smoother ------------------------------------------------------

    def _measurements(self, out: FrontendOutput) -> KeyframeMeasurements:
        return KeyframeMeasurements(
            out.stamp_ns,
            np.asarray(out.landmark_ids, dtype=np.int64),
            np.asarray(out.stereo_meas, dtype=float),
            stationary=out.mono_status is TrackingStatus.LOW_DISPARITY,
        )

    def _keyframe(self, job: KeyframeJob) -> State:
        out, stamp = job.out, job.stamp_ns
        kf = self._measurements(out)
        t0 = time.perf_counter()
        status = Status.TRACKING
        if job.reinit_guess is not None:
            # the IMU chain is broken: restart the smoother at the propagated state
            self.backend.initialize_at(kf, job.reinit_guess)
            self.report.reinitializations += 1
            self.report.event(stamp, "reinitialized", reason="imu_gap", seconds=job.imu_gap_s)
            est, status = self.backend.latest, Status.RECOVERED
        else:
            est = self.backend.add_keyframe(kf, self._backend_imu, imu_gap=job.imu_gap_s > 0.0)
        self.backend_ms.append((time.perf_counter() - t0) * 1e3)
        self.report.keyframes += 1
        if self.backend.stats.recoveries > self._recoveries_seen:
            self._recoveries_seen = self.backend.stats.recoveries
            if status is not Status.RECOVERED:
                self.report.event(stamp, "backend_recovered", failures=self.backend.stats.failures)
            status = Status.RECOVERED
        elif kf.stationary:
            status = Status.STATIONARY
            self.report.stationary_keyframes += 1
        elif int(np.isfinite(kf.stereo_meas[:, 0]).sum()) < MIN_VISION_OBSERVATIONS:
            status = Status.VISION_LOST
            self.report.vision_lost_keyframes += 1
        self._publish(est)
        return self._state(est, True, status, out, job.imu_stamps_ns, job.imu_poses)

    # -- IMU-rate propagation from the last keyframe estimate ----------------------------

    def _reset_propagation(self, est: NavEstimate) -> None:
        self._base = est
        self._prop_pim = gtsam.PreintegratedImuMeasurements(self._pim_params, est.imu_bias())
        self._prop_t = est.stamp_ns

    def _propagate(self, t_ns: int) -> NavEstimate:
        assert self._base is not None and self._prop_pim is not None
        if t_ns > self._prop_t:
            self.imu.integrate(self._prop_pim, self._prop_t, t_ns)
            self._prop_t = t_ns
        nav = self._prop_pim.predict(self._base.nav_state(), self._base.imu_bias())
        return NavEstimate(t_ns, nav.pose().matrix(), np.asarray(nav.velocity()), self._base.bias)

    def _propagate_samples(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._base is None or len(stamps) == 0:
            return np.empty(0, np.int64), np.empty((0, 4, 4))
        stamps = stamps[stamps > self._prop_t]
        poses = np.array([self._propagate(int(s)).pose for s in stamps]).reshape(-1, 4, 4)
        return stamps, poses

    def _predicted_state(
        self, stamp: int, out: FrontendOutput | None, new_imu: np.ndarray
    ) -> State:
        if self._base is None:
            return self._uninitialized(stamp, out)
        imu_stamps, imu_poses = self._propagate_samples(new_imu)
        est = self._propagate(stamp)
        return self._state(est, False, Status.TRACKING, out, imu_stamps, imu_poses)

    @staticmethod
    def _state(
        est: NavEstimate,
        is_kf: bool,
        status: Status,
        out: FrontendOutput | None,
        imu_stamps: np.ndarray,
        imu_poses: np.ndarray,
    ) -> State:
        return State(
            est.stamp_ns,
            est.pose,
            est.velocity,
            est.bias,
            is_kf,
            status,
            imu_stamps,
            imu_poses,
            out,
        )
