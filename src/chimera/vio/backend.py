"""The GTSAM fixed-lag visual-inertial backend (Kimera-VIO's design).

Per keyframe k the state is X(k) (Pose3, body in world), V(k) (world velocity) and B(k) (IMU
bias). Consecutive states are linked by a preintegrated ``ImuFactor`` plus a bias random-walk
``BetweenFactorConstantBias``. Vision enters in one of two modes:

* ``structureless`` (default): one ``SmartStereoProjectionPoseFactor`` per landmark, the point
  eliminated by the Schur complement. When a track grows, a new factor is built from our own
  observation list (smart factors cannot be cloned) and swapped for the old one through
  ``factorsToRemove``. Tracks whose factor the smoother marginalized are *restarted* (their
  information already lives in the marginal; re-adding a marginalized pose key would raise).
* ``projection``: explicit landmarks L(j) with one ``GenericStereoFactor3D`` per observation
  (Huber loss, iSAM2 Dogleg, which GN needs for far points that jump behind the camera).

The smoother is ``IncrementalFixedLagSmoother`` with keyframe indices as timestamps (integers as
floats: no boundary round-off). It is not transactional after an exception, so every new
factor's keys are validated first; when an update still fails, or the estimate diverges, the
smoother is rebuilt from the last good estimate with priors and the run continues.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import chain
from typing import Protocol

import gtsam
import gtsam_unstable
import numpy as np
from gtsam.symbol_shorthand import B, L, V, X

from chimera.vio.config import BackendConfig
from chimera.vio.imu import ImuBuffer, ImuNoise

GTSAM_FAILURES = (RuntimeError, IndexError, ValueError)
MAX_LISTED_FAILURES = 20


class RectifiedStereo(Protocol):
    """What the backend needs from the frontend's StereoRig: the rectified-left camera."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    T_B_Lrect: np.ndarray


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
    active_vision_factors: int = 0
    max_active_vision_factors: int = 0
    failure_reasons: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, int | list[str]]:
        return {
            "keyframes": self.keyframes,
            "updates": self.updates,
            "failures": self.failures,
            "recoveries": self.recoveries,
            "divergences": self.divergences,
            "stationary_keyframes": self.stationary_keyframes,
            "rejected_observations": self.rejected_observations,
            "max_active_vision_factors": self.max_active_vision_factors,
            "failure_reasons": list(self.failure_reasons),
        }


@dataclass
class _Track:
    """One landmark's keyframe observations and, structureless, the slot of its live factor."""

    kfs: list[int] = field(default_factory=list)
    meas: list[np.ndarray] = field(default_factory=list)
    sps: list[gtsam.StereoPoint2] = field(default_factory=list)  # meas, built once for GTSAM
    slot: int | None = None
    dirty: bool = False  # observations changed since the live factor was built
    factor: object | None = None  # the live smart factor (read only: never mutate it)
    # projection mode
    var: int | None = None  # index of the live L(.) variable
    last_kf: int = -1

    def add(self, k: int, m: np.ndarray) -> None:
        self.kfs.append(k)
        self.meas.append(m)
        self.sps.append(gtsam.StereoPoint2(m[0], m[1], m[2]))

    def keep(self, mask: list[bool]) -> None:
        self.kfs = [x for x, ok in zip(self.kfs, mask, strict=True) if ok]
        self.meas = [x for x, ok in zip(self.meas, mask, strict=True) if ok]
        self.sps = [x for x, ok in zip(self.sps, mask, strict=True) if ok]

    def clear(self) -> None:
        self.kfs, self.meas, self.sps = [], [], []


class VioBackend:
    """Fixed-lag smoother over keyframes; ``initialize`` once, then ``add_keyframe`` per KF."""

    def __init__(self, camera: RectifiedStereo, imu_noise: ImuNoise, config: BackendConfig):
        self.cfg = config
        self.noise = imu_noise
        self.K = gtsam.Cal3_S2Stereo(
            camera.fx, camera.fy, 0.0, camera.cx, camera.cy, camera.baseline
        )
        self.body_P_cam = gtsam.Pose3(np.asarray(camera.T_B_Lrect, dtype=float))
        self.T_B_C = np.asarray(camera.T_B_Lrect, dtype=float)
        self.camera = (camera.fx, camera.fy, camera.cx, camera.cy, camera.baseline)
        self.pim_params = imu_noise.preintegration_params()
        self.gap_pim_params = imu_noise.inflated().preintegration_params()
        self.stats = BackendStats()
        self._smart_noise = gtsam.noiseModel.Isotropic.Sigma(3, config.smart_noise_sigma_px)
        self._proj_noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(config.projection_huber_k),
            gtsam.noiseModel.Isotropic.Sigma(3, config.projection_noise_sigma_px),
        )
        self._smart_params = gtsam.SmartProjectionParams(
            gtsam.LinearizationMode.HESSIAN,
            gtsam.DegeneracyMode.ZERO_ON_DEGENERACY,
            False,
            False,
            config.retriangulation_threshold,
        )
        self._smart_params.setRankTolerance(config.rank_tolerance)
        self._smart_params.setLandmarkDistanceThreshold(config.landmark_distance_threshold_m)
        self._smart_params.setDynamicOutlierRejectionThreshold(config.dynamic_outlier_threshold_px)
        self._smart_params.setEnableEPI(False)
        self._tracks: dict[int, _Track] = {}
        self._landmark_counter = 0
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
        out: dict[int, np.ndarray] = {}
        if self._smoother is None:
            return out
        if self.cfg.mode == "projection":
            est = self._smoother.calculateEstimate()
            for lid, tr in self._tracks.items():
                if len(tr.kfs) < min_observations:
                    continue
                if tr.var is not None and est.exists(L(tr.var)):
                    out[lid] = est.atPoint3(L(tr.var))
            return out
        for lid, tr in self._tracks.items():
            if tr.factor is not None and len(tr.kfs) >= min_observations:
                res = tr.factor.point()
                if res.valid():
                    out[lid] = res.get()
        return out

    def initialize(self, kf: KeyframeMeasurements, state: NavEstimate) -> NavEstimate:
        """Start the smoother at ``state`` with Kimera's priors (loose roll/pitch)."""
        self._tracks.clear()
        self._k = 0
        self._oldest = 0
        self._smoother = self._new_smoother()
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        self._insert_state(values, stamps, 0, state)
        c = self.cfg
        self._add_priors(
            graph,
            0,
            state,
            self._world_rotation_cov(
                state.pose[:3, :3], c.prior_roll_pitch_sigma, c.prior_yaw_sigma
            ),
            c.prior_position_sigma,
            c.prior_velocity_sigma,
        )
        self._add_vision(graph, 0, kf, state, values, stamps)
        self._smoother.update(graph, values, stamps, [])
        self._after_update(
            self._pending_slots, list(self._smoother.getISAM2Result().getNewFactorsIndices())
        )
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
        params = self.gap_pim_params if imu_gap else self.pim_params
        pim = gtsam.PreintegratedImuMeasurements(params, prev.imu_bias())
        imu.integrate(pim, prev.stamp_ns, kf.stamp_ns)
        predicted = pim.predict(prev.nav_state(), prev.imu_bias())
        guess = NavEstimate(
            kf.stamp_ns, predicted.pose().matrix(), np.asarray(predicted.velocity()), prev.bias
        )
        self.stats.keyframes += 1
        k_before = self._k
        try:
            self._update(kf, pim, guess)
            self._read_estimate(kf.stamp_ns)
            if self._diverged(self.latest):
                self.stats.divergences += 1
                raise RuntimeError("estimate diverged")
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
        if self.cfg.mode == "projection":
            p.setOptimizationParams(gtsam.ISAM2DoglegParams())
        return gtsam.IncrementalFixedLagSmoother(float(self.cfg.lag_keyframes), p)

    def _insert_state(self, values: gtsam.Values, stamps: dict, k: int, s: NavEstimate) -> None:
        values.insert(X(k), gtsam.Pose3(s.pose))
        values.insert(V(k), np.asarray(s.velocity, dtype=float))
        values.insert(B(k), s.imu_bias())
        for key in (X(k), V(k), B(k)):
            stamps[key] = float(k)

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
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        self._insert_state(values, stamps, k, guess)
        self._add_imu(graph, k, pim)
        if kf.stationary:
            self.stats.stationary_keyframes += 1
            self._add_stationary(graph, k)
        remove = self._add_vision(graph, k, kf, guess, values, stamps)
        self._validate_keys(graph, values)
        self._smoother.update(graph, values, stamps, remove)
        new_idx = list(self._smoother.getISAM2Result().getNewFactorsIndices())  # read it now
        for _ in range(self.cfg.extra_iterations):
            self._smoother.update()
        self.stats.updates += 1
        self._k = k
        self._oldest = max(self._oldest, k - self.cfg.lag_keyframes)
        self._after_update(self._pending_slots, new_idx)

    def _validate_keys(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """Every key must be live or new: a failed update would corrupt the smoother."""
        assert self._smoother is not None
        live = self._smoother.getLinearizationPoint()
        for i in range(graph.size()):
            for key in graph.at(i).keys():
                if not (values.exists(key) or live.exists(key)):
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
        self._check_outliers()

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
        self._tracks.clear()
        self._smoother = self._new_smoother()
        k_prev = self._k
        k = k_prev + 1
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        self._insert_state(values, stamps, k_prev, prev)
        self._insert_state(values, stamps, k, guess)
        self._add_priors(
            graph,
            k_prev,
            prev,
            np.eye(3) * c.recovery_rotation_sigma**2,
            c.recovery_position_sigma,
            c.recovery_velocity_sigma,
        )
        self._add_imu(graph, k, pim)
        if kf.stationary:
            self._add_stationary(graph, k)
        self._pending_slots = []
        try:
            self._smoother.update(graph, values, stamps, [])
            self._k = k
            self._oldest = k_prev
            self._window = {k_prev: prev}
            self._read_estimate(kf.stamp_ns)
            if self._diverged(self.latest):
                raise RuntimeError("estimate diverged after recovery")
            self.stats.recoveries += 1
            # the new keyframe's observations start fresh tracks
            for lid, m in zip(kf.landmark_ids.tolist(), kf.stereo_meas, strict=True):
                tr = self._tracks[lid] = _Track(last_kf=k)
                tr.add(k, m)
        except GTSAM_FAILURES:
            # last resort: restart at the IMU prediction as if initializing afresh
            self._k = k - 1
            self.initialize_at(kf, guess)

    def initialize_at(self, kf: KeyframeMeasurements, state: NavEstimate) -> None:
        """Restart the smoother at ``state`` keeping keyframe numbering increasing."""
        k = self._k + 1
        c = self.cfg
        self._tracks.clear()
        self._smoother = self._new_smoother()
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        self._insert_state(values, stamps, k, state)
        self._add_priors(
            graph,
            k,
            state,
            np.eye(3) * c.recovery_rotation_sigma**2,
            c.recovery_position_sigma,
            c.recovery_velocity_sigma,
        )
        self._smoother.update(graph, values, stamps, [])
        self._k = k
        self._oldest = k
        self._window = {}
        self._read_estimate(kf.stamp_ns)
        self.stats.recoveries += 1

    # -- vision --------------------------------------------------------------------------

    def _add_vision(
        self,
        graph: gtsam.NonlinearFactorGraph,
        k: int,
        kf: KeyframeMeasurements,
        guess: NavEstimate,
        values: gtsam.Values,
        stamps: dict,
    ) -> list[int]:
        """Append keyframe ``k``'s observations; return the slots of factors being replaced."""
        self._pending_slots: list[tuple[int, int]] = []  # (position in graph, landmark id)
        self._prune_tracks(k)
        if kf.stationary or len(kf.landmark_ids) == 0:
            return []
        if self.cfg.mode == "projection":
            return self._add_projection(graph, k, kf, guess, values, stamps)
        remove: list[int] = []
        meas = np.asarray(kf.stereo_meas, dtype=float)
        for lid, m in zip(kf.landmark_ids.tolist(), meas, strict=True):
            if not (np.isfinite(m[0]) and np.isfinite(m[2])):
                continue
            tr = self._tracks.setdefault(lid, _Track())
            if tr.kfs and tr.kfs[-1] == k:
                continue  # duplicate id in one keyframe
            tr.add(k, m)
            tr.dirty = True
        for lid, tr in self._tracks.items():
            if not tr.dirty:
                continue
            tr.dirty = False
            if tr.slot is not None:
                remove.append(tr.slot)
                tr.slot, tr.factor = None, None
            if len(tr.kfs) < self.cfg.min_track_length or not any(
                np.isfinite(m[1]) for m in tr.meas
            ):
                continue
            f = gtsam_unstable.SmartStereoProjectionPoseFactor(
                self._smart_noise, self._smart_params, self.body_P_cam
            )
            for kk, sp in zip(tr.kfs, tr.sps, strict=True):
                f.add(sp, X(kk), self.K)
            self._pending_slots.append((graph.size(), lid))
            graph.add(f)
            tr.factor = f
        return remove

    def _prune_tracks(self, k: int) -> None:
        """Restart policy: observations at marginalized keyframes never enter a new factor.

        Tracks left empty (restarted, or never seen again) are forgotten: memory stays flat.
        """
        oldest = max(self._oldest, k - 1 - self.cfg.lag_keyframes) if k > 0 else 0
        dead = []
        for lid, tr in self._tracks.items():
            if tr.slot is None and tr.kfs and tr.kfs[0] < oldest:
                tr.keep([kk >= oldest for kk in tr.kfs])
                tr.dirty = tr.dirty or bool(tr.kfs)
            if not tr.kfs and tr.slot is None and tr.var is None:
                dead.append(lid)
        for lid in dead:
            del self._tracks[lid]

    def _after_update(self, graph_slots: list[tuple[int, int]], new_idx: list[int]) -> None:
        """Record new slots; restart tracks whose factor the smoother marginalized."""
        assert self._smoother is not None
        for pos, lid in graph_slots:
            tr = self._tracks.get(lid)
            if tr is not None and pos < len(new_idx):
                tr.slot = int(new_idx[pos])
        if self.cfg.mode == "projection":
            self._expire_landmarks()
            return
        factors = self._smoother.getFactors()
        active = 0
        for tr in self._tracks.values():
            if tr.slot is None:
                continue
            if factors.exists(tr.slot):
                active += 1
            else:  # marginalized: its information is in the marginal, start over
                tr.clear()
                tr.slot, tr.factor, tr.dirty = None, None, False
        self.stats.active_vision_factors = active
        self.stats.max_active_vision_factors = max(self.stats.max_active_vision_factors, active)

    def _check_outliers(self) -> None:
        """Drop observations whose reprojection error on the current estimate is too large.

        Vectorized over every observation of every live track (hundreds per keyframe).
        """
        if self.cfg.mode == "projection" or not self._window:
            return
        tracks, points = [], []
        for tr in self._tracks.values():
            if tr.factor is None:
                continue
            res = tr.factor.point()
            if res.valid():
                tracks.append(tr)
                points.append(res.get())
        if not tracks:
            return
        kf_ids = sorted(self._window)
        T_wc = np.array([self._window[k].pose for k in kf_ids]) @ self.T_B_C
        counts = np.array([len(tr.kfs) for tr in tracks])
        owner = np.repeat(np.arange(len(tracks)), counts)
        kfs = np.fromiter(
            chain.from_iterable(tr.kfs for tr in tracks), dtype=np.int64, count=counts.sum()
        )
        meas = np.array(list(chain.from_iterable(tr.meas for tr in tracks))).reshape(-1, 3)
        ids = np.asarray(kf_ids)
        idx = np.clip(np.searchsorted(ids, kfs), 0, len(ids) - 1)
        known = ids[idx] == kfs
        R, t = T_wc[idx, :3, :3], T_wc[idx, :3, 3]
        pc = np.einsum("nji,nj->ni", R, np.asarray(points)[owner] - t)
        fx, fy, cx, cy, b = self.camera
        z = np.where(pc[:, 2] > 1e-9, pc[:, 2], np.nan)
        uL = fx * pc[:, 0] / z + cx
        err2 = (uL - meas[:, 0]) ** 2 + (fy * pc[:, 1] / z + cy - meas[:, 2]) ** 2
        has_r = np.isfinite(meas[:, 1])
        err2[has_r] += (uL[has_r] - fx * b / z[has_r] - meas[has_r, 1]) ** 2
        bad = known & ~(err2 <= self.cfg.max_reprojection_error_px**2)  # NaN (behind) is bad
        if not bad.any():
            return
        self.stats.rejected_observations += int(bad.sum())
        offsets = np.r_[0, np.cumsum(counts)]
        for j in np.unique(owner[bad]).tolist():
            tr = tracks[j]
            keep = ~bad[offsets[j] : offsets[j + 1]]
            tr.keep(keep.tolist())
            tr.dirty = True

    # -- projection mode -----------------------------------------------------------------

    def _add_projection(
        self,
        graph: gtsam.NonlinearFactorGraph,
        k: int,
        kf: KeyframeMeasurements,
        guess: NavEstimate,
        values: gtsam.Values,
        stamps: dict,
    ) -> list[int]:
        """Explicit landmarks: a stereo factor per observation, new L(.) after marginalization."""
        fx, fy, cx, cy, b = self.camera
        T_wc = guess.pose @ self.T_B_C
        cam = gtsam.StereoCamera(gtsam.Pose3(T_wc), self.K)
        est = self._smoother.calculateEstimate() if self._smoother is not None else gtsam.Values()
        live_from = k - 1 - self.cfg.lag_keyframes
        gate = 3.0 * self.cfg.max_reprojection_error_px
        for lid, m in zip(kf.landmark_ids.tolist(), np.asarray(kf.stereo_meas, float), strict=True):
            if not np.all(np.isfinite(m)):
                continue
            disp = m[0] - m[1]
            if (
                disp < self.cfg.min_disparity_px
                or fx * b / disp > self.cfg.landmark_distance_threshold_m
            ):
                continue
            tr = self._tracks.setdefault(lid, _Track())
            if tr.var is not None and (tr.last_kf < live_from or not est.exists(L(tr.var))):
                tr.var = None
            sp = gtsam.StereoPoint2(m[0], m[1], m[2])
            if tr.var is not None:
                p = est.atPoint3(L(tr.var))
                pc = T_wc[:3, :3].T @ (p - T_wc[:3, 3])
                if pc[2] <= 0:
                    self.stats.rejected_observations += 1
                    continue
                pred = np.array(
                    [
                        fx * pc[0] / pc[2] + cx,
                        fx * (pc[0] - b) / pc[2] + cx,
                        fy * pc[1] / pc[2] + cy,
                    ]
                )
                if np.linalg.norm(pred - m) > gate:
                    self.stats.rejected_observations += 1
                    continue
                graph.add(
                    gtsam.GenericStereoFactor3D(
                        sp, self._proj_noise, X(k), L(tr.var), self.K, self.body_P_cam
                    )
                )
                stamps[L(tr.var)] = float(k)
                tr.last_kf = k
                continue
            tr.add(k, m)
            if len(tr.kfs) < self.cfg.min_track_length:
                continue
            # create the landmark from this keyframe's stereo point, with every buffered observation
            self._landmark_counter += 1
            tr.var = self._landmark_counter
            values.insert(L(tr.var), cam.backproject(sp))
            stamps[L(tr.var)] = float(k)
            tr.last_kf = k
            for kk, sp_k in zip(tr.kfs, tr.sps, strict=True):
                graph.add(
                    gtsam.GenericStereoFactor3D(
                        sp_k,
                        self._proj_noise,
                        X(kk),
                        L(tr.var),
                        self.K,
                        self.body_P_cam,
                    )
                )
            tr.clear()
        return []

    def _expire_landmarks(self) -> None:
        live_from = self._k - self.cfg.lag_keyframes
        dead = [
            lid
            for lid, tr in self._tracks.items()
            if tr.var is not None and tr.last_kf < live_from and not tr.kfs
        ]
        for lid in dead:
            del self._tracks[lid]
        self.stats.active_vision_factors = sum(tr.var is not None for tr in self._tracks.values())
        self.stats.max_active_vision_factors = max(
            self.stats.max_active_vision_factors, self.stats.active_vision_factors
        )
