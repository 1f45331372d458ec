"""The backend's two ways to put stereo observations into the smoother, one class each, chosen
once when the backend is built (``BackendConfig.mode``):

* :class:`SmartStereoFactors` (``structureless``): one ``SmartStereoProjectionPoseFactor`` per
  landmark, the point eliminated by the Schur complement. When a track grows, a new factor is
  built from our own observation list (smart factors cannot be cloned) and swapped for the old
  one through ``factorsToRemove``. Tracks whose factor the smoother marginalized are
  *restarted* (their information already lives in the marginal; re-adding a marginalized pose
  key would raise).
* :class:`ProjectionFactors` (``projection``): explicit landmarks L(j) with one
  ``GenericStereoFactor3D`` per observation (Huber loss, iSAM2 Dogleg, which GN needs for far
  points that jump behind the camera).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from itertools import chain
from typing import Any, Protocol, SupportsFloat, SupportsIndex, SupportsInt

import gtsam
import gtsam_unstable
import numpy as np
from gtsam.symbol_shorthand import L, X

from chimera.vio.config import BackendConfig

#: GTSAM key → smoother timestamp, typed as gtsam's stubs for ``FixedLagSmoother.update`` want.
KeyStamps = dict[SupportsInt | SupportsIndex, SupportsFloat | SupportsIndex]


@dataclass
class SmootherUpdate:
    """What one smoother update adds: factors, variables and the variables' timestamps."""

    graph: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)
    values: gtsam.Values = field(default_factory=gtsam.Values)
    stamps: KeyStamps = field(default_factory=dict)


class RectifiedStereo(Protocol):
    """What the backend needs from the frontend's StereoRig: the rectified-left camera."""

    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def baseline(self) -> float: ...
    @property
    def T_B_Lrect(self) -> np.ndarray: ...


class VisionStats(Protocol):
    """The backend counters a vision strategy updates."""

    rejected_observations: int
    active_vision_factors: int
    max_active_vision_factors: int
    regularity: dict[str, int] | None


class Observations(Protocol):
    """One keyframe's stereo observations (``KeyframeMeasurements`` fits)."""

    landmark_ids: np.ndarray
    stereo_meas: np.ndarray
    stationary: bool


class Pose(Protocol):
    """A state guess or estimate with a body pose (``NavEstimate`` fits)."""

    pose: np.ndarray


@dataclass
class Track:
    """One landmark's keyframe observations and, structureless, the slot of its live factor."""

    kfs: list[int] = field(default_factory=list)
    meas: list[np.ndarray] = field(default_factory=list)
    sps: list[gtsam.StereoPoint2] = field(default_factory=list)  # meas, built once for GTSAM
    slot: int | None = None
    dirty: bool = False  # observations changed since the live factor was built
    factor: Any = None  # the live smart factor (read only: never mutate it)
    # projection mode
    var: int | None = None  # index of the live L(.) variable
    last_kf: int = -1
    plane: int | None = None  # regularities: index of the P(.) plane the landmark is held to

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


class VisionFactors(ABC):
    """Landmark tracks and the vision factors built from them (the mode-independent part)."""

    def __init__(self, camera: RectifiedStereo, config: BackendConfig, stats: VisionStats):
        self.cfg = config
        self.stats = stats
        self.K = gtsam.Cal3_S2Stereo(
            camera.fx, camera.fy, 0.0, camera.cx, camera.cy, camera.baseline
        )
        self.body_P_cam = gtsam.Pose3(np.asarray(camera.T_B_Lrect, dtype=float))
        self.T_B_C = np.asarray(camera.T_B_Lrect, dtype=float)
        self.camera = (camera.fx, camera.fy, camera.cx, camera.cy, camera.baseline)
        self.smoother: gtsam.IncrementalFixedLagSmoother | None = None
        self.tracks: dict[int, Track] = {}
        self._pending_slots: list[tuple[int, int]] = []  # (position in graph, landmark id)

    @abstractmethod
    def configure(self, params: gtsam.ISAM2Params) -> None:
        """Adjust a new smoother's iSAM2 parameters for this mode."""

    def reset(self, smoother: gtsam.IncrementalFixedLagSmoother) -> None:
        """Forget every track: the backend rebuilt its smoother."""
        self.smoother = smoother
        self.tracks.clear()
        self._pending_slots = []

    def restart(self, k: int, kf: Observations) -> None:
        """After a recovery: keyframe ``k``'s observations start fresh tracks."""
        for lid, m in zip(kf.landmark_ids.tolist(), kf.stereo_meas, strict=True):
            tr = self.tracks[lid] = Track(last_kf=k)
            tr.add(k, m)

    def add(
        self, u: SmootherUpdate, k: int, kf: Observations, guess: Pose, oldest: int
    ) -> list[int]:
        """Append keyframe ``k``'s observations; return the slots of factors being replaced.

        Stationary keyframes are observed too (Kimera skips them): a static start initializes
        on one, and without its observations the first moving keyframes had no vision link to
        the keyframe that fixes the gauge (semi-real V1_02: 7 cm off after the still start)."""
        self._pending_slots = []
        self._prune(k, oldest)
        if len(kf.landmark_ids) == 0:
            return []
        return self._add(u, k, kf, guess)

    def refresh(self, u: SmootherUpdate) -> list[int]:
        """Rebuild the factors whose observations the outlier check changed into ``u``; the
        slots of the factors they replace (none here: only smart factors are rebuilt)."""
        self._pending_slots = []
        return []

    def after_update(self, new_idx: list[int], k: int) -> None:
        """Record the slots of the factors just added (``new_idx``: the update's indices)."""
        for pos, lid in self._pending_slots:
            tr = self.tracks.get(lid)
            if tr is not None and pos < len(new_idx):
                tr.slot = int(new_idx[pos])

    def _forget_left_horizon(self, k: int) -> None:
        """Forget explicit landmarks (an L(.) variable) that left the window with no buffered
        observations, through ``_forget`` (where a mode keeps more per-landmark state)."""
        live_from = k - self.cfg.lag_keyframes
        dead = [
            lid
            for lid, tr in self.tracks.items()
            if tr.var is not None and tr.last_kf < live_from and not tr.kfs
        ]
        for lid in dead:
            self._forget(lid)

    def _forget(self, lid: int) -> None:
        del self.tracks[lid]

    def observe_structure(  # noqa: B027 (a hook: only Regular VIO looks at the structure)
        self, k: int, kf: Observations, window: Mapping[int, Pose]
    ) -> None:
        """After keyframe ``k``'s estimate: look at the scene structure (Regular VIO only)."""

    @abstractmethod
    def check_outliers(self, window: Mapping[int, Pose]) -> None:
        """Drop observations the current estimate (``window``: keyframe poses) rejects."""

    @abstractmethod
    def landmarks(self, min_observations: int) -> dict[int, np.ndarray]:
        """World points of the live landmarks seen in at least ``min_observations`` keyframes."""

    @abstractmethod
    def _add(self, u: SmootherUpdate, k: int, kf: Observations, guess: Pose) -> list[int]:
        """Add the factors of a non-empty, moving keyframe; the slots to remove."""

    def _prune(self, k: int, oldest_in_smoother: int) -> None:
        """Restart policy: observations at marginalized keyframes never enter a new factor.

        Tracks left empty (restarted, or never seen again) are forgotten: memory stays flat.
        """
        oldest = max(oldest_in_smoother, k - 1 - self.cfg.lag_keyframes) if k > 0 else 0
        dead = []
        for lid, tr in self.tracks.items():
            if tr.slot is None and tr.kfs and tr.kfs[0] < oldest:
                tr.keep([kk >= oldest for kk in tr.kfs])
                tr.dirty = tr.dirty or bool(tr.kfs)
            if not tr.kfs and tr.slot is None and tr.var is None:
                dead.append(lid)
        for lid in dead:
            del self.tracks[lid]


class SmartStereoFactors(VisionFactors):
    """Structureless: one smart stereo factor per landmark, rebuilt when its track grows."""

    def __init__(self, camera: RectifiedStereo, config: BackendConfig, stats: VisionStats):
        super().__init__(camera, config, stats)
        self._noise = gtsam.noiseModel.Isotropic.Sigma(3, config.smart_noise_sigma_px)
        self._params = gtsam.SmartProjectionParams(
            gtsam.LinearizationMode.HESSIAN,
            gtsam.DegeneracyMode.ZERO_ON_DEGENERACY,
            False,
            False,
            config.retriangulation_threshold,
        )
        self._params.setRankTolerance(config.rank_tolerance)
        self._params.setLandmarkDistanceThreshold(config.landmark_distance_threshold_m)
        self._params.setDynamicOutlierRejectionThreshold(config.dynamic_outlier_threshold_px)
        self._params.setEnableEPI(False)

    def configure(self, params: gtsam.ISAM2Params) -> None:
        """Gauss-Newton (iSAM2's default): the points are eliminated, none can flip behind."""

    def landmarks(self, min_observations: int) -> dict[int, np.ndarray]:
        out: dict[int, np.ndarray] = {}
        for lid, tr in self.tracks.items():
            if tr.factor is not None and len(tr.kfs) >= min_observations:
                res = tr.factor.point()
                if res.valid():
                    out[lid] = res.get()
        return out

    def _add(self, u: SmootherUpdate, k: int, kf: Observations, guess: Pose) -> list[int]:
        meas = np.asarray(kf.stereo_meas, dtype=float)
        for lid, m in zip(kf.landmark_ids.tolist(), meas, strict=True):
            self._observe(lid, k, m)
        return self._rebuild(u.graph)

    def refresh(self, u: SmootherUpdate) -> list[int]:
        self._pending_slots = []
        return self._rebuild(u.graph)

    def _observe(self, lid: int, k: int, m: np.ndarray) -> None:
        """Append one observation to landmark ``lid``'s track (its factor is rebuilt)."""
        if not (np.isfinite(m[0]) and np.isfinite(m[2])):
            return
        tr = self.tracks.setdefault(lid, Track())
        if tr.kfs and tr.kfs[-1] == k:
            return  # duplicate id in one keyframe
        tr.add(k, m)
        tr.dirty = True

    def _rebuild(self, graph: gtsam.NonlinearFactorGraph) -> list[int]:
        """New smart factors for the tracks that changed; the slots of the ones they replace."""
        remove: list[int] = []
        for lid, tr in self.tracks.items():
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
                self._noise, self._params, self.body_P_cam
            )
            for kk, sp in zip(tr.kfs, tr.sps, strict=True):
                f.add(sp, X(kk), self.K)
            self._pending_slots.append((graph.size(), lid))
            graph.add(f)
            tr.factor = f
        return remove

    def after_update(self, new_idx: list[int], k: int) -> None:
        """Record new slots; restart tracks whose factor the smoother marginalized."""
        super().after_update(new_idx, k)
        assert self.smoother is not None
        factors = self.smoother.getFactors()
        active = 0
        for tr in self.tracks.values():
            if tr.slot is None:
                continue
            if factors.exists(tr.slot):
                active += 1
            else:  # marginalized: its information is in the marginal, start over
                tr.clear()
                tr.slot, tr.factor, tr.dirty = None, None, False
        self.stats.active_vision_factors = active
        self.stats.max_active_vision_factors = max(self.stats.max_active_vision_factors, active)

    def check_outliers(self, window: Mapping[int, Pose]) -> None:
        """Drop observations whose reprojection error on the current estimate is too large.

        Vectorized over every observation of every live track (hundreds per keyframe).
        """
        if not window:
            return
        tracks, points = [], []
        for tr in self.tracks.values():
            if tr.factor is None:
                continue
            res = tr.factor.point()
            if res.valid():
                tracks.append(tr)
                points.append(res.get())
        if not tracks:
            return
        kf_ids = sorted(window)
        T_wc = np.array([window[k].pose for k in kf_ids]) @ self.T_B_C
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


class ProjectionFactors(VisionFactors):
    """Explicit landmarks: a robust stereo factor per observation, gated when it is added."""

    def __init__(self, camera: RectifiedStereo, config: BackendConfig, stats: VisionStats):
        super().__init__(camera, config, stats)
        self._noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(config.projection_huber_k),
            gtsam.noiseModel.Isotropic.Sigma(3, config.projection_noise_sigma_px),
        )
        self._landmark_counter = 0

    def configure(self, params: gtsam.ISAM2Params) -> None:
        """Dogleg: Gauss-Newton steps can throw far points behind the camera."""
        params.setOptimizationParams(gtsam.ISAM2DoglegParams())

    def check_outliers(self, window: Mapping[int, Pose]) -> None:
        """Nothing to do: the factors are robust (Huber) and each was gated when added."""

    def landmarks(self, min_observations: int) -> dict[int, np.ndarray]:
        out: dict[int, np.ndarray] = {}
        if self.smoother is None:
            return out
        est = self.smoother.calculateEstimate()
        for lid, tr in self.tracks.items():
            if len(tr.kfs) < min_observations:
                continue
            if tr.var is not None and est.exists(L(tr.var)):
                out[lid] = est.atPoint3(L(tr.var))
        return out

    def _add(self, u: SmootherUpdate, k: int, kf: Observations, guess: Pose) -> list[int]:
        """Explicit landmarks: a stereo factor per observation, new L(.) after marginalization."""
        graph, values, stamps = u.graph, u.values, u.stamps
        fx, fy, cx, cy, b = self.camera
        T_wc = guess.pose @ self.T_B_C
        cam = gtsam.StereoCamera(gtsam.Pose3(T_wc), self.K)
        est = self.smoother.calculateEstimate() if self.smoother is not None else gtsam.Values()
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
            tr = self.tracks.setdefault(lid, Track())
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
                        sp, self._noise, X(k), L(tr.var), self.K, self.body_P_cam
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
                        self._noise,
                        X(kk),
                        L(tr.var),
                        self.K,
                        self.body_P_cam,
                    )
                )
            tr.clear()
        return []

    def after_update(self, new_idx: list[int], k: int) -> None:
        """Forget landmarks that left the window with no buffered observations."""
        super().after_update(new_idx, k)
        self._forget_left_horizon(k)
        self.stats.active_vision_factors = sum(tr.var is not None for tr in self.tracks.values())
        self.stats.max_active_vision_factors = max(
            self.stats.max_active_vision_factors, self.stats.active_vision_factors
        )


def vision_factors(
    camera: RectifiedStereo, config: BackendConfig, stats: VisionStats
) -> VisionFactors:
    """The strategy for ``config.mode`` (and ``config.regularities``)."""
    if config.regularities:
        from chimera.vio.regular_factors import RegularFactors

        return RegularFactors(camera, config, stats)
    cls = ProjectionFactors if config.mode == "projection" else SmartStereoFactors
    return cls(camera, config, stats)
