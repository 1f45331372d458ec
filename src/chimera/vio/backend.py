"""The GTSAM fixed-lag visual-inertial backend (Kimera-VIO's design).

Per keyframe k the state is X(k) (Pose3, body in world), V(k) (world velocity) and B(k) (IMU
bias). Consecutive states are linked by a preintegrated ``ImuFactor`` plus a bias random-walk
``BetweenFactorConstantBias``. Vision enters through one of two strategies
(:mod:`chimera.vio.vision_factors`), chosen once from ``BackendConfig.mode``: structureless smart
stereo factors (default) or projection factors with explicit landmarks; with
``BackendConfig.regularities``, Regular VIO (:mod:`chimera.vio.regular_factors`): smart factors,
and explicit landmarks constrained to the planes of the local mesh.

The smoother is ``IncrementalFixedLagSmoother`` with keyframe indices as timestamps (integers as
floats: no boundary round-off). It is not transactional after an exception, so every new
factor's keys are validated first; when an update still fails, or the estimate diverges, the
smoother is rebuilt from the last good estimate with priors and the run continues.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from chimera.vio.config import BackendConfig
from chimera.vio.imu import ImuBuffer, ImuNoise
from chimera.vio.vision_factors import RectifiedStereo, SmootherUpdate, vision_factors

GTSAM_FAILURES = (RuntimeError, IndexError, ValueError)
MAX_LISTED_FAILURES = 20


@dataclass
class NavEstimate:
    """A navigation state: ``pose`` is T_world_body (4x4), ``bias`` is [acc(3), gyro(3)]."""

    stamp_ns: int
    pose: np.ndarray
    velocity: np.ndarray
    bias: np.ndarray

    def nav_state(self) -> gtsam.NavState:
        return gtsam.NavState(gtsam.Pose3(self.pose), self.velocity)

    def imu_bias(self) -> gtsam.imuBias.ConstantBias:
        return gtsam.imuBias.ConstantBias(self.bias[:3], self.bias[3:])


@dataclass
class KeyframeMeasurements:
    """The frontend's keyframe output as the backend needs it."""

    stamp_ns: int
    landmark_ids: np.ndarray  # (N,) int64
    stereo_meas: np.ndarray  # (N, 3) rectified (uL, uR, v); uR NaN = left-only observation
    stationary: bool = False  # frontend LOW_DISPARITY: zero-velocity / no-motion factors


@dataclass
class BackendStats:
    """Counters for status.json."""

    keyframes: int = 0
    updates: int = 0
    failures: int = 0
    recoveries: int = 0
    divergences: int = 0
    stationary_keyframes: int = 0
    rejected_observations: int = 0
    convergence_updates: int = 0  # iterations added until the newest state stopped moving
    reupdates: int = 0  # updates run again without the observations the outlier check rejected
    active_vision_factors: int = 0
    max_active_vision_factors: int = 0
    failure_reasons: list[str] = field(default_factory=list)
    #: Regular VIO's counters (planes detected/active/merged, landmarks constrained), or None
    regularity: dict[str, int] | None = None

    def as_dict(self) -> dict[str, int | list[str] | dict[str, int]]:
        out: dict[str, int | list[str] | dict[str, int]] = {
            "keyframes": self.keyframes,
            "updates": self.updates,
            "failures": self.failures,
            "recoveries": self.recoveries,
            "divergences": self.divergences,
            "stationary_keyframes": self.stationary_keyframes,
            "rejected_observations": self.rejected_observations,
            "convergence_updates": self.convergence_updates,
            "reupdates": self.reupdates,
            "max_active_vision_factors": self.max_active_vision_factors,
            "failure_reasons": list(self.failure_reasons),
        }
        if self.regularity is not None:
            out["regularity"] = dict(self.regularity)
        return out


class VioBackend:
    """Fixed-lag smoother over keyframes; ``initialize`` once, then ``add_keyframe`` per KF."""

    def __init__(self, camera: RectifiedStereo, imu_noise: ImuNoise, config: BackendConfig):
        self.cfg = config
        self.noise = imu_noise
        self.pim_params = imu_noise.preintegration_params()
        self.gap_pim_params = imu_noise.inflated().preintegration_params()
        self.stats = BackendStats()
        self._vision = vision_factors(camera, config, self.stats)
        self._k = -1  # index of the newest keyframe state
        self._oldest = 0  # oldest keyframe index still in the smoother
        self._estimate: NavEstimate | None = None
        self._window: dict[int, NavEstimate] = {}
        self._smoother: gtsam.IncrementalFixedLagSmoother | None = None

    # -- public --------------------------------------------------------------------------

    @property
    def initialized(self) -> bool:
        return self._estimate is not None

    @property
    def latest(self) -> NavEstimate:
        if self._estimate is None:
            raise RuntimeError("backend not initialized")
        return self._estimate

    @property
    def keyframe_index(self) -> int:
        return self._k

    def window_estimates(self) -> dict[int, NavEstimate]:
        """Smoothed states of the keyframes still in the window, by keyframe index."""
        return dict(self._window)

    def landmarks(self, min_observations: int = 0) -> dict[int, np.ndarray]:
        """World points of the live landmarks seen in at least ``min_observations`` keyframes
        (for the mesher, which wants well-constrained vertices, and visualization)."""
        return self._vision.landmarks(min_observations)

    def set_imu_noise(self, imu_noise: ImuNoise) -> None:
        """Use ``imu_noise`` for the IMU factors from now on (before ``initialize``)."""
        self.noise = imu_noise
        self.pim_params = imu_noise.preintegration_params()
        self.gap_pim_params = imu_noise.inflated().preintegration_params()

    def initialize(self, kf: KeyframeMeasurements, state: NavEstimate) -> NavEstimate:
        """Start the smoother at ``state`` with Kimera's priors (loose roll/pitch)."""
        self._k = 0
        self._oldest = 0
        self._smoother = self._new_smoother()
        self._vision.reset(self._smoother)
        u = SmootherUpdate()
        self._insert_state(u, 0, state)
        c = self.cfg
        self._add_priors(
            u.graph,
            0,
            state,
            self._world_rotation_cov(
                state.pose[:3, :3], c.prior_roll_pitch_sigma, c.prior_yaw_sigma
            ),
            c.prior_position_sigma,
            c.prior_velocity_sigma,
        )
        self._vision.add(u, 0, kf, state, self._oldest)
        self._smoother.update(u.graph, u.values, u.stamps, [])
        new_idx = list(self._smoother.getISAM2Result().getNewFactorsIndices())
        self._vision.after_update(new_idx, self._k)
        self.stats.keyframes += 1
        self._estimate = state
        self._window = {0: state}
        self._read_estimate(kf.stamp_ns)
        return self.latest

    def add_keyframe(
        self, kf: KeyframeMeasurements, imu: ImuBuffer, imu_gap: bool = False
    ) -> NavEstimate:
        """Add keyframe ``kf`` (IMU from the previous keyframe's stamp) and return its estimate.

        ``imu_gap``: samples are missing in the interval, so its IMU factor is down-weighted.
        """
        prev = self.latest
        if imu_gap:
            params = self.gap_pim_params
        else:
            noise = self.noise.for_interval(imu, prev.stamp_ns, kf.stamp_ns)
            params = self.pim_params if noise is self.noise else noise.preintegration_params()
        pim = gtsam.PreintegratedImuMeasurements(params, prev.imu_bias())
        imu.integrate(pim, prev.stamp_ns, kf.stamp_ns)
        predicted = pim.predict(prev.nav_state(), prev.imu_bias())
        guess = NavEstimate(
            kf.stamp_ns, predicted.pose().matrix(), np.asarray(predicted.velocity()), prev.bias
        )
        self.stats.keyframes += 1
        k_before = self._k
        try:
            rejected = self.stats.rejected_observations
            self._update(kf, pim, guess)
            self._read_estimate(kf.stamp_ns)
            if self.cfg.reupdate_after_rejection and self.stats.rejected_observations > rejected:
                self._reupdate(kf.stamp_ns)
            if self._diverged(self.latest):
                self.stats.divergences += 1
                raise RuntimeError("estimate diverged")
            self._vision.observe_structure(self._k, kf, self._window)
        except GTSAM_FAILURES as e:
            self.stats.failures += 1
            self._k = k_before  # the failed keyframe is re-added by the recovery
            if len(self.stats.failure_reasons) < MAX_LISTED_FAILURES:
                self.stats.failure_reasons.append(
                    f"KF {k_before + 1}: {type(e).__name__}: {str(e).strip()[:200]}"
                )
            self._recover(kf, pim, prev, guess)
        return self.latest

    # -- smoother plumbing ---------------------------------------------------------------

    def _new_smoother(self) -> gtsam.IncrementalFixedLagSmoother:
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        p.relinearizeSkip = self.cfg.relinearize_skip
        p.findUnusedFactorSlots = True
        p.setFactorization("CHOLESKY")
        self._vision.configure(p)
        return gtsam.IncrementalFixedLagSmoother(float(self.cfg.lag_keyframes), p)

    def _insert_state(self, u: SmootherUpdate, k: int, s: NavEstimate) -> None:
        u.values.insert(X(k), gtsam.Pose3(s.pose))
        u.values.insert(V(k), np.asarray(s.velocity, dtype=float))
        u.values.insert(B(k), s.imu_bias())
        for key in (X(k), V(k), B(k)):
            u.stamps[key] = float(k)

    @staticmethod
    def _world_rotation_cov(R: np.ndarray, rp_sigma: float, yaw_sigma: float) -> np.ndarray:
        """World-frame (roll, pitch, yaw) sigmas expressed in the body tangent space."""
        cov_w = np.diag([rp_sigma**2, rp_sigma**2, yaw_sigma**2])
        return R.T @ cov_w @ R

    def _add_priors(
        self,
        graph: gtsam.NonlinearFactorGraph,
        k: int,
        s: NavEstimate,
        rot_cov: np.ndarray,
        pos_sigma: float,
        vel_sigma: float,
    ) -> None:
        cov = np.zeros((6, 6))
        cov[:3, :3] = rot_cov
        cov[3:, 3:] = np.eye(3) * pos_sigma**2
        graph.add(
            gtsam.PriorFactorPose3(
                X(k), gtsam.Pose3(s.pose), gtsam.noiseModel.Gaussian.Covariance(cov)
            )
        )
        graph.add(
            gtsam.PriorFactorVector(
                V(k), np.asarray(s.velocity, float), gtsam.noiseModel.Isotropic.Sigma(3, vel_sigma)
            )
        )
        bias_sig = np.r_[
            np.full(3, self.cfg.prior_acc_bias_sigma), np.full(3, self.cfg.prior_gyro_bias_sigma)
        ]
        graph.add(
            gtsam.PriorFactorConstantBias(
                B(k), s.imu_bias(), gtsam.noiseModel.Diagonal.Sigmas(bias_sig)
            )
        )

    def _add_imu(
        self, graph: gtsam.NonlinearFactorGraph, k: int, pim: gtsam.PreintegratedImuMeasurements
    ) -> None:
        graph.add(gtsam.ImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), pim))
        sig = self.noise.bias_between_sigmas(pim.deltaTij())
        graph.add(
            gtsam.BetweenFactorConstantBias(
                B(k - 1), B(k), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(sig)
            )
        )

    def _add_stationary(self, graph: gtsam.NonlinearFactorGraph, k: int) -> None:
        c = self.cfg
        graph.add(
            gtsam.PriorFactorVector(
                V(k), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, c.zero_velocity_sigma)
            )
        )
        sig = np.r_[np.full(3, c.no_motion_rotation_sigma), np.full(3, c.no_motion_position_sigma)]
        graph.add(
            gtsam.BetweenFactorPose3(
                X(k - 1), X(k), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig)
            )
        )

    def _update(
        self, kf: KeyframeMeasurements, pim: gtsam.PreintegratedImuMeasurements, guess: NavEstimate
    ) -> None:
        assert self._smoother is not None
        k = self._k + 1
        u = SmootherUpdate()
        self._insert_state(u, k, guess)
        self._add_imu(u.graph, k, pim)
        if kf.stationary:
            self.stats.stationary_keyframes += 1
            self._add_stationary(u.graph, k)
        remove = self._vision.add(u, k, kf, guess, self._oldest)
        self._validate_keys(u)
        self._smoother.update(u.graph, u.values, u.stamps, remove)
        new_idx = list(self._smoother.getISAM2Result().getNewFactorsIndices())  # read it now
        for _ in range(self.cfg.extra_iterations):
            self._smoother.update()
        self._converge(k, guess.pose[:3, 3])
        self.stats.updates += 1
        self._k = k
        self._oldest = max(self._oldest, k - self.cfg.lag_keyframes)
        self._vision.after_update(new_idx, k)

    def _reupdate(self, stamp_ns: int) -> None:
        """Apply the outlier check's rejections at once: one more update with the rebuilt
        factors, so the keyframe's published estimate is not the one the outliers pulled."""
        assert self._smoother is not None
        u = SmootherUpdate()
        remove = self._vision.refresh(u)
        if not remove and u.graph.size() == 0:
            return
        self._validate_keys(u)
        self._smoother.update(u.graph, u.values, u.stamps, remove)
        new_idx = list(self._smoother.getISAM2Result().getNewFactorsIndices())
        self._vision.after_update(new_idx, self._k)
        self.stats.reupdates += 1
        self._read_estimate(stamp_ns)

    def _converge(self, k: int, before: np.ndarray) -> None:
        """More iterations while the newest position still moves by more than
        ``convergence_step_m``: one iSAM2 step from a poor IMU guess (a long still interval of a
        vibrating real IMU: 7 cm off at V1_02's first keyframe in flight) stops short of the
        optimum, and the outlier check that follows would reject the good observations."""
        assert self._smoother is not None
        for _ in range(self.cfg.convergence_iterations):
            now = self._smoother.calculateEstimatePose3(X(k)).translation()
            if np.linalg.norm(now - before) <= self.cfg.convergence_step_m:
                return
            before = now
            self._smoother.update()
            self.stats.convergence_updates += 1

    def _validate_keys(self, u: SmootherUpdate) -> None:
        """Every key must be live or new: a failed update would corrupt the smoother."""
        assert self._smoother is not None
        live = self._smoother.getLinearizationPoint()
        for i in range(u.graph.size()):
            for key in u.graph.at(i).keys():
                if not (u.values.exists(key) or live.exists(key)):
                    raise RuntimeError(
                        f"factor references a dead key {gtsam.DefaultKeyFormatter(key)}"
                    )

    def _read_estimate(self, stamp_ns: int) -> None:
        assert self._smoother is not None
        est = self._smoother.calculateEstimate()
        k = self._k
        self._estimate = NavEstimate(
            stamp_ns,
            est.atPose3(X(k)).matrix(),
            np.asarray(est.atVector(V(k))),
            est.atConstantBias(B(k)).vector(),
        )
        stamps = {i: w.stamp_ns for i, w in self._window.items()}
        stamps[k] = stamp_ns
        self._window = {
            i: NavEstimate(
                stamps[i],
                est.atPose3(X(i)).matrix(),
                np.asarray(est.atVector(V(i))),
                est.atConstantBias(B(i)).vector(),
            )
            for i in range(self._oldest, k + 1)
            if i in stamps and est.exists(X(i))
        }
        self._vision.check_outliers(self._window)

    def _diverged(self, s: NavEstimate) -> bool:
        c = self.cfg
        return bool(
            not np.all(np.isfinite(s.pose))
            or np.linalg.norm(s.velocity) > c.max_speed
            or np.linalg.norm(s.bias[:3]) > c.max_acc_bias
            or np.linalg.norm(s.bias[3:]) > c.max_gyro_bias
        )

    def _recover(
        self,
        kf: KeyframeMeasurements,
        pim: gtsam.PreintegratedImuMeasurements,
        prev: NavEstimate,
        guess: NavEstimate,
    ) -> None:
        """Rebuild the smoother from the last good estimate: priors there, IMU to the new KF."""
        c = self.cfg
        self._smoother = self._new_smoother()
        self._vision.reset(self._smoother)
        k_prev = self._k
        k = k_prev + 1
        u = SmootherUpdate()
        self._insert_state(u, k_prev, prev)
        self._insert_state(u, k, guess)
        self._add_priors(
            u.graph,
            k_prev,
            prev,
            np.eye(3) * c.recovery_rotation_sigma**2,
            c.recovery_position_sigma,
            c.recovery_velocity_sigma,
        )
        self._add_imu(u.graph, k, pim)
        if kf.stationary:
            self._add_stationary(u.graph, k)
        try:
            self._smoother.update(u.graph, u.values, u.stamps, [])
            self._k = k
            self._oldest = k_prev
            self._window = {k_prev: prev}
            self._read_estimate(kf.stamp_ns)
            if self._diverged(self.latest):
                raise RuntimeError("estimate diverged after recovery")
            self.stats.recoveries += 1
            self._vision.restart(k, kf)
        except GTSAM_FAILURES:
            # last resort: restart at the IMU prediction as if initializing afresh
            self._k = k - 1
            self.initialize_at(kf, guess)

    def initialize_at(self, kf: KeyframeMeasurements, state: NavEstimate) -> None:
        """Restart the smoother at ``state`` keeping keyframe numbering increasing."""
        k = self._k + 1
        c = self.cfg
        self._smoother = self._new_smoother()
        self._vision.reset(self._smoother)
        u = SmootherUpdate()
        self._insert_state(u, k, state)
        self._add_priors(
            u.graph,
            k,
            state,
            np.eye(3) * c.recovery_rotation_sigma**2,
            c.recovery_position_sigma,
            c.recovery_velocity_sigma,
        )
        self._smoother.update(u.graph, u.values, u.stamps, [])
        self._k = k
        self._oldest = k
        self._window = {}
        self._read_estimate(kf.stamp_ns)
        self.stats.recoveries += 1
