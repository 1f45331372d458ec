"""The per-frame VIO step: IMU buffering, frontend, initialization, backend, IMU-rate propagation.

``StereoVio.process(frame) -> State`` is the whole system for one stereo frame, independent of
how frames arrive (the CLI runner, a notebook, a test). It is two steps that may run in two
threads, as Kimera's frontend and backend do: :meth:`StereoVio.track` (the
:class:`~chimera.vio.tracking.TrackingStep`: IMU buffering, feature tracking, IMU-rate
prediction) returns the frame's state, or on a keyframe a :class:`KeyframeJob` for
:meth:`StereoVio.estimate` (the :class:`~chimera.vio.estimation.EstimationStep`:
initialization, the smoother). The two step objects own their state; the job carries everything
the backend reads, its IMU samples included, and the backend publishes each estimate as one
immutable object, so they share no mutable state but the incident log (which has its own lock).
With both steps in one thread the result is the sequential, deterministic one.

It never raises on bad sensor data: dropped frames, IMU gaps, blank images and missing right
images are absorbed (IMU prediction, mono-only observations, down-weighted IMU factors,
smoother restarts) and counted in ``report``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chimera.errors import ConfigError
from chimera.io.euroc import EurocDataset, GroundTruth
from chimera.io.sensor_yaml import ImuCalibration
from chimera.vio.backend import VioBackend
from chimera.vio.camera import StereoRig
from chimera.vio.config import VioConfig
from chimera.vio.estimation import EstimationReport, EstimationStep
from chimera.vio.frontend import FrontendOutput
from chimera.vio.imu import ImuNoise
from chimera.vio.remote import BackendView, RemoteEstimation
from chimera.vio.state import EventLog, FrameLike, KeyframeJob, State, Status
from chimera.vio.tracking import TrackingReport, TrackingStep

__all__ = ["FrameLike", "KeyframeJob", "State", "Status", "StereoVio", "VioReport"]


@dataclass
class VioReport(EstimationReport, TrackingReport):
    """What happened, for status.json: the tracking step's counters, the estimation step's,
    and the incident log."""

    events: list[dict[str, Any]] = field(default_factory=list)
    n_events: int = 0


def _counters(report: TrackingReport | EstimationReport) -> dict[str, Any]:
    """A step report's fields, containers copied in one C-level call each (the step may be
    updating them in another thread)."""
    out = {}
    for f in dataclasses.fields(report):
        v = getattr(report, f.name)
        out[f.name] = dict(v) if isinstance(v, dict) else v
    return out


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
        noise = ImuNoise.from_calibration(imu_calibration, c.imu)
        self._noise = noise
        self.events = EventLog()
        self.tracking = TrackingStep(
            rig, noise, float(imu_calibration.rate_hz), c, ground_truth, self.events
        )
        self.estimation: EstimationStep | RemoteEstimation = EstimationStep(
            rig, noise, c, self.events
        )

    @classmethod
    def from_dataset(cls, ds: EurocDataset, config: VioConfig | None = None) -> StereoVio:
        rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
        return cls(rig, ds.imu, config, ds.ground_truth)

    def estimate_in_process(self, landmark_min_observations: int | None = None) -> None:
        """From now on the estimation step runs in a child process (before the first frame):
        the smoother then never holds the GIL the frontend needs. ``landmark_min_observations``:
        landmarks the :attr:`backend` view returns after each keyframe (None: none)."""
        if isinstance(self.estimation, RemoteEstimation):
            return
        if self.estimation.report.keyframes or self.estimation.published is not None:
            raise RuntimeError("the estimation step moves to a process before the first keyframe")
        self.estimation = RemoteEstimation(
            self.rig, self._noise, self.config, self.events, landmark_min_observations
        )

    def close(self) -> None:
        """Stop the estimation process, if any (its counters stay readable), and the
        frontend's image loader."""
        self.tracking.frontend.close()
        if isinstance(self.estimation, RemoteEstimation):
            self.estimation.close()

    def prepare(self, frame: FrameLike) -> None:
        """The frame's image work that needs no tracking state, done ahead in the caller's
        thread (a frame reader): :meth:`track` then only tracks. Optional; the result is the
        same either way."""
        self.tracking.prepare(frame)

    def process(self, frame: FrameLike) -> State:
        """Both steps for one frame."""
        result = self.track(frame)
        return result if isinstance(result, State) else self.estimate(result)

    def track(self, frame: FrameLike) -> State | KeyframeJob:
        """Buffer the IMU and track features: the frame's state, or a keyframe's job."""
        return self.tracking.track(frame, self.estimation.published)

    def estimate(self, job: KeyframeJob) -> State:
        """Initialize, or add the keyframe to the smoother; publish the new estimate."""
        return self.estimation.estimate(job)

    def vo_body_motion(self, out: FrontendOutput) -> np.ndarray | None:
        """Stereo-VO body motion last KF <- this KF, if the frontend estimated it."""
        return self.estimation.vo_body_motion(out)

    @property
    def report(self) -> VioReport:
        """A snapshot of both steps' counters and the incident log."""
        events, n_events = self.events.snapshot()
        return VioReport(
            **_counters(self.tracking.report),
            **_counters(self.estimation.report),
            events=events,
            n_events=n_events,
        )

    @property
    def backend(self) -> VioBackend | BackendView:
        return self.estimation.backend

    @property
    def frontend_ms(self) -> list[float]:
        return self.tracking.frontend_ms

    @property
    def backend_ms(self) -> list[float]:
        return self.estimation.backend_ms
