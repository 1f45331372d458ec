"""The estimation step of the VIO (Kimera's backend thread): initialization, the fixed-lag
smoother, and publishing each estimate as one immutable :class:`NavEstimate`.

Everything it reads arrives in the :class:`KeyframeJob` (IMU samples included); the tracking
step sees its output only through :attr:`EstimationStep.published`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from chimera.core.geometry import make_pose
from chimera.vio.backend import KeyframeMeasurements, NavEstimate, VioBackend
from chimera.vio.camera import StereoRig
from chimera.vio.config import VioConfig
from chimera.vio.frontend import FrontendOutput, TrackingStatus
from chimera.vio.imu import ImuBuffer, ImuNoise, measured_noise_ratio
from chimera.vio.initialization import VisualInertialAligner
from chimera.vio.state import EventLog, KeyframeJob, State, Status
from chimera.vio.stereo_edges import depth_edge_mask
from chimera.vio.time_offset import TimeOffsetEstimator, vision_rotation

#: Keyframes with fewer stereo/mono observations than this are reported as vision lost.
MIN_VISION_OBSERVATIONS = 10


@dataclass
class EstimationReport:
    """The estimation step's counters (initialization and keyframe outcomes)."""

    keyframes: int = 0
    init_method: str | None = None
    init_stamp_ns: int | None = None
    reinitializations: int = 0
    #: (gyro, acc) factors applied to the IMU noise densities at a static start (1 = sensor.yaml)
    imu_noise_inflation: tuple[float, float] = (1.0, 1.0)
    stationary_keyframes: int = 0
    vision_lost_keyframes: int = 0
    #: camera-IMU time offset in use (s, added to the IMU stamps) and its standard error
    time_offset_s: float = 0.0
    time_offset_std_s: float | None = None
    #: stereo observations whose right measurement was dropped: their patch straddles a depth
    #: edge (``vio.backend.stereo_edge_check``)
    stereo_edge_observations: int = 0


class EstimationStep:
    """Per keyframe job: initialize, or add the keyframe to the smoother; publish."""

    def __init__(self, rig: StereoRig, noise: ImuNoise, config: VioConfig, events: EventLog):
        self.config = config
        self.rig = rig
        self.events = events
        self.report = EstimationReport()
        self.backend_ms: list[float] = []
        self.noise = noise
        self.backend = VioBackend(rig, noise, config.backend)
        self.aligner = VisualInertialAligner(noise, config.init)
        self.imu = ImuBuffer()
        self.time_offset = TimeOffsetEstimator(config.imu)
        self._last_kf: KeyframeMeasurements | None = None
        self._hold_ns: int | None = None
        self._recoveries_seen = 0
        #: the newest estimate, replaced (never mutated) by each keyframe
        self.published: NavEstimate | None = None

    def estimate(self, job: KeyframeJob) -> State:
        """Initialize, or add the keyframe to the smoother; publish the new estimate."""
        imu_stamps, acc, gyro = job.imu
        imu_stamps = np.asarray(imu_stamps, dtype=np.int64)
        if self._hold_ns is None and len(imu_stamps) > 1:
            self._centre_samples(imu_stamps)
        self.imu.append(imu_stamps + self.time_offset.offset_ns, acc, gyro)
        if self.backend.initialized and self.time_offset.enabled:
            self._update_time_offset(job.stamp_ns)
        if self.backend.initialized:
            state = self._keyframe(job)
        else:
            state = self._initialize(job)
        # keep what the next keyframe integrates from: the newest estimate, or while
        # initializing, the alignment window
        keep_from = job.stamp_ns
        if self.backend.initialized:
            keep_from = min(keep_from, self.backend.latest.stamp_ns)
        else:  # the still window a static start measures the IMU noise over
            keep_from -= int(self.config.init.static_window_s * 1e9)
            if self.aligner.stamps_ns:
                keep_from = min(keep_from, self.aligner.stamps_ns[0])
        pending = self.time_offset.keep_from_ns()
        if pending is not None:
            keep_from = min(keep_from, pending)
        self.imu.prune_before(keep_from)
        return state

    def vo_body_motion(self, out: FrontendOutput) -> np.ndarray | None:
        """Stereo-VO body motion last KF <- this KF, if the frontend estimated it."""
        if (
            out.R_lkf_cur is None
            or out.t_lkf_cur is None
            or out.stereo_status is not TrackingStatus.VALID
        ):
            return None
        T_BC = self.rig.T_B_Lrect
        return T_BC @ make_pose(out.R_lkf_cur, out.t_lkf_cur) @ np.linalg.inv(T_BC)

    def _centre_samples(self, stamps: np.ndarray) -> None:
        """Hold each IMU sample over the half periods around its stamp, not the period after it.

        A sample is the motion at its stamp (EuRoC's, and ``chimera synth``'s exact samples);
        holding it over the period after its stamp delays it by half a period (2.5 ms at 200 Hz).
        Semi-real V1_02 tuning seeds 9161 / 9162 / 9131: 3.59 / 3.41 / 4.11 cm held forward,
        2.43 / 2.62 / 3.12 cm centred (synthetic warehouses lost up to 0.6 cm, rooms gained)."""
        self._hold_ns = 0
        if self.config.imu.centred_samples:
            self._hold_ns = -int(np.median(np.diff(stamps))) // 2
            self.time_offset.offset_ns = self._hold_ns
            self.report.time_offset_s = self._hold_ns * 1e-9

    def _update_time_offset(self, stamp: int) -> None:
        """Score the finished intervals; move the IMU stamps when the offset estimate moved."""
        old = self.time_offset.offset_ns
        new = self.time_offset.update(self.imu)
        self.report.time_offset_std_s = self.time_offset.std_s
        if new is None:
            return
        self.imu.shift(new - old)
        self.report.time_offset_s = new * 1e-9
        self.events.record(stamp, "time_offset", seconds=round(new * 1e-9, 4))

    def _publish(self, est: NavEstimate) -> None:
        self.published = NavEstimate(
            est.stamp_ns, est.pose.copy(), est.velocity.copy(), est.bias.copy()
        )

    def _initialize(self, job: KeyframeJob) -> State:
        out, stamp, init_state = job.out, job.stamp_ns, job.init_state
        method = job.init_method
        if init_state is None and self.config.init.method == "auto":
            self.aligner.add_keyframe(stamp, self.vo_body_motion(out))
            if self.aligner.ready:
                res = self.aligner.solve(self.imu)
                if res is not None:
                    init_state, method = res.state, "visual-inertial-alignment"
        if init_state is None:
            return State.without_estimate(stamp, out, Status.INITIALIZING)
        init_state = dataclasses.replace(init_state, stamp_ns=stamp)
        if method == "static":
            self._noise_from_still_window(stamp)
        self._last_kf = self._measurements(out)
        est = self.backend.initialize(self._last_kf, init_state)
        self.report.init_method = method
        self.report.init_stamp_ns = stamp
        self.events.record(stamp, "initialized", method=method)
        self.report.keyframes += 1
        self._publish(est)
        return State.of(est, True, Status.TRACKING, out, np.empty(0, np.int64), np.empty((0, 4, 4)))

    def _noise_from_still_window(self, stamp: int) -> None:
        """Raise the IMU noise model to the noise measured over the still window, if larger."""
        c = self.config.imu
        if not c.noise_from_static_start:
            return
        t0 = stamp - int(self.config.init.static_window_s * 1e9)
        ratios = measured_noise_ratio(self.imu, t0, stamp, self.noise)
        g, a = self.noise.inflation(ratios)
        if (g, a) == (1.0, 1.0):
            return
        self.backend.set_imu_noise(self.noise.scaled(g, a))
        self.report.imu_noise_inflation = (g, a)
        self.events.record(stamp, "imu_noise_inflated", gyro=round(g, 3), acc=round(a, 3))

    def _measurements(self, out: FrontendOutput) -> KeyframeMeasurements:
        """The keyframe's observations, right measurements at depth edges dropped."""
        meas = np.asarray(out.stereo_meas, dtype=float)
        c = self.config.backend
        if c.stereo_edge_check and out.left_rect is not None and out.right_rect is not None:
            edge = depth_edge_mask(out.left_rect, out.right_rect, meas, c)
            if edge.any():
                meas = meas.copy()
                meas[edge, 1] = np.nan
                self.report.stereo_edge_observations += int(edge.sum())
        return KeyframeMeasurements(
            out.stamp_ns,
            np.asarray(out.landmark_ids, dtype=np.int64),
            meas,
            stationary=out.mono_status is TrackingStatus.LOW_DISPARITY,
        )

    def _keyframe(self, job: KeyframeJob) -> State:
        out, stamp = job.out, job.stamp_ns
        t0 = time.perf_counter()
        kf = self._measurements(out)
        status = Status.TRACKING
        if job.reinit_guess is not None:
            # the IMU chain is broken: restart the smoother at the propagated state
            self.backend.initialize_at(kf, job.reinit_guess)
            self.report.reinitializations += 1
            self.events.record(stamp, "reinitialized", reason="imu_gap", seconds=job.imu_gap_s)
            est, status = self.backend.latest, Status.RECOVERED
        else:
            prev = self.backend.latest
            est = self.backend.add_keyframe(kf, self.imu, imu_gap=job.imu_gap_s > 0.0)
            if self.time_offset.enabled and not kf.stationary and self._last_kf is not None:
                guess = np.linalg.inv(prev.pose) @ est.pose
                R_vo = vision_rotation(self.rig, self._last_kf, kf, guess)
                self.time_offset.add_interval(prev.stamp_ns, stamp, R_vo, est.bias[3:])
        self._last_kf = kf
        self.backend_ms.append((time.perf_counter() - t0) * 1e3)
        self.report.keyframes += 1
        stats = self.backend.stats
        if stats.recoveries > self._recoveries_seen:
            self._recoveries_seen = stats.recoveries
            if status is not Status.RECOVERED:
                self.events.record(stamp, "backend_recovered", failures=stats.failures)
            status = Status.RECOVERED
        elif kf.stationary:
            status = Status.STATIONARY
            self.report.stationary_keyframes += 1
        elif int(np.isfinite(kf.stereo_meas[:, 0]).sum()) < MIN_VISION_OBSERVATIONS:
            status = Status.VISION_LOST
            self.report.vision_lost_keyframes += 1
        self._publish(est)
        return State.of(est, True, status, out, job.imu_stamps_ns, job.imu_poses)
