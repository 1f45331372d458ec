"""Regular VIO (Rosinol, Sattler, Pollefeys, Carlone, ICRA'19): planes of the local mesh become
smoother variables, and the landmarks on them are held to them.

The third vision strategy, on top of the structureless one. After each keyframe's estimate it
meshes its own landmarks (the backend keeps a :class:`~chimera.mesher.Mesher` of its own, so the
data still flows one way: the system's mesher stage downstream only reads what the backend
publishes), detects planes and tracks them (:mod:`chimera.mesher.planes`). At the next keyframe,
a tracked plane with enough well-observed landmarks becomes an ``OrientedPlane3`` variable P(j)
(with a weak prior at its fit); each of those landmarks leaves its smart factor for an explicit
landmark L(i) (``GenericStereoFactor3D`` per observation, Huber, as in Kimera's
RegularVioBackend: a smart factor eliminates its point, so nothing could hold it to a plane) and
gets a point-on-plane factor ``n·p - d`` with a Huber loss. GTSAM's Python wheel has no
landmark-on-plane factor, so it is a ``gtsam.CustomFactor`` with analytic Jacobians.

Planes and explicit landmarks carry the timestamp of their latest observation and leave with
the smoother's horizon (never removed from iSAM2: Kimera notes that removing planes segfaults).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, P, X

from chimera.mesher.mesher import Mesher
from chimera.mesher.planes import PlaneTracker, detect_planes
from chimera.vio.config import BackendConfig
from chimera.vio.vision_factors import (
    Observations,
    Pose,
    RectifiedStereo,
    SmartStereoFactors,
    SmootherUpdate,
    Track,
    VisionStats,
)


def point_plane_factor(noise: Any, plane_key: int, point_key: int) -> gtsam.CustomFactor:
    """Residual ``n·p - d`` of point ``point_key`` on ``OrientedPlane3`` ``plane_key``.

    Jacobians: ``[pᵀB, -1]`` for the plane (``B``: the normal's tangent basis, the first two
    coordinates of OrientedPlane3's retraction; the third moves d) and ``nᵀ`` for the point.
    """

    def error(_: gtsam.CustomFactor, values: gtsam.Values, H: Any) -> np.ndarray:
        plane = values.atOrientedPlane3(plane_key)
        p = values.atPoint3(point_key)
        normal = plane.normal()
        n = normal.point3()
        if H is not None:
            H[0] = np.r_[p @ normal.basis(), -1.0].reshape(1, 3)
            H[1] = n.reshape(1, 3)
        return np.array([n @ p - plane.distance()])

    return gtsam.CustomFactor(noise, [plane_key, point_key], error)


def plane_prior_factor(noise: Any, key: int, prior: gtsam.OrientedPlane3) -> gtsam.CustomFactor:
    """A prior on a plane: the normal's offset in the prior's tangent plane, and d's offset."""
    B0 = prior.normal().basis()
    d0 = prior.distance()

    def error(_: gtsam.CustomFactor, values: gtsam.Values, H: Any) -> np.ndarray:
        plane = values.atOrientedPlane3(key)
        normal = plane.normal()
        if H is not None:
            J = np.zeros((3, 3))
            J[:2, :2] = B0.T @ normal.basis()
            J[2, 2] = 1.0
            H[0] = J
        return np.r_[B0.T @ normal.point3(), plane.distance() - d0]

    return gtsam.CustomFactor(noise, [key], error)


class RegularFactors(SmartStereoFactors):
    """Structureless vision, plus explicit landmarks held to the planes of the local mesh."""

    def __init__(self, camera: RectifiedStereo, config: BackendConfig, stats: VisionStats):
        super().__init__(camera, config, stats)
        rc = self.rcfg = config.regularity
        huber = gtsam.noiseModel.mEstimator.Huber.Create
        self._stereo_noise = gtsam.noiseModel.Robust.Create(
            huber(config.projection_huber_k),
            gtsam.noiseModel.Isotropic.Sigma(3, config.smart_noise_sigma_px),
        )
        self._plane_noise = gtsam.noiseModel.Robust.Create(
            huber(rc.point_plane_huber_k),
            gtsam.noiseModel.Isotropic.Sigma(1, rc.point_plane_sigma_m),
        )
        self._mono_noise = gtsam.noiseModel.Robust.Create(
            huber(config.projection_huber_k),
            gtsam.noiseModel.Isotropic.Sigma(2, config.smart_noise_sigma_px),
        )
        self._K_mono = gtsam.Cal3_S2(camera.fx, camera.fy, 0.0, camera.cx, camera.cy)
        n_sig, d_sig = rc.plane_prior_normal_sigma, rc.plane_prior_distance_sigma
        self._prior_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([n_sig, n_sig, d_sig]))
        self.counts: dict[str, int] = {
            "planes_detected": 0,
            "planes_active": 0,
            "max_planes_active": 0,
            "planes_merged": 0,
            "planes_retired": 0,
            "landmarks_constrained": 0,
            "landmarks_on_planes": 0,
            "plane_refusals": 0,
            "landmarks_released": 0,
        }
        stats.regularity = self.counts
        self._landmark_counter = 0
        self._plane_counter = 0
        self._live_planes: set[int] = set()  # P(.) indices created and not yet marginalized
        self._new_structure()

    def _new_structure(self) -> None:
        self.mesher = Mesher(self.rcfg.mesher)
        old = getattr(self, "tracker", None)
        self.tracker = PlaneTracker(self.rcfg.planes, self.cfg.lag_keyframes)
        if old is not None:  # counters are per run, not per smoother
            self.tracker.counters = old.counters
        self._plane_var: dict[int, int] = {}  # tracked plane id -> P(.) index
        self._explicit_obs: dict[int, int] = {}  # landmark id -> keyframes observing it
        self._plane_factor_pos: list[tuple[int, int]] = []  # (position in graph, landmark id)
        self._plane_slot: dict[int, int] = {}  # landmark id -> slot of its point-on-plane factor
        self._drop_slots: list[int] = []  # point-on-plane factors the estimate disagrees with

    def reset(self, smoother: gtsam.IncrementalFixedLagSmoother) -> None:
        super().reset(smoother)
        self._live_planes = set()
        self._new_structure()

    # -- factors -------------------------------------------------------------------------

    def _add(self, u: SmootherUpdate, k: int, kf: Observations, guess: Pose) -> list[int]:
        est = self.smoother.calculateEstimate() if self.smoother is not None else gtsam.Values()
        T_wc = guess.pose @ self.T_B_C
        live_from = k - 1 - self.cfg.lag_keyframes
        meas = np.asarray(kf.stereo_meas, dtype=float)
        for lid, m in zip(kf.landmark_ids.tolist(), meas, strict=True):
            tr = self.tracks.get(lid)
            if tr is not None and tr.var is not None:
                if tr.last_kf >= live_from and est.exists(L(tr.var)):
                    self._observe_explicit(u, k, lid, tr, m, T_wc, est)
                    continue
                tr.var, tr.plane = None, None  # left the horizon: a smart track again
                self._explicit_obs.pop(lid, None)
            self._observe(lid, k, m)
        self._plane_factor_pos = []
        remove = self._convert(u, k, est) + self._drop_slots
        self._drop_slots = []
        return remove + self._rebuild(u.graph)

    def _observe_explicit(
        self,
        u: SmootherUpdate,
        k: int,
        lid: int,
        tr: Track,
        m: np.ndarray,
        T_wc: np.ndarray,
        est: gtsam.Values,
    ) -> None:
        """One stereo (or, ``mono_observations``, left-only) factor on explicit landmark
        ``tr.var``, gated on its current estimate."""
        assert tr.var is not None
        mono = not np.isfinite(m[1])
        if not np.all(np.isfinite(m[[0, 2]])) or tr.last_kf == k:
            return
        if mono and not self.rcfg.mono_observations:
            return
        fx, fy, cx, cy, b = self.camera
        pc = T_wc[:3, :3].T @ (est.atPoint3(L(tr.var)) - T_wc[:3, 3])
        if pc[2] <= 1e-6:
            self.stats.rejected_observations += 1
            return
        pred = np.array(
            [fx * pc[0] / pc[2] + cx, fx * (pc[0] - b) / pc[2] + cx, fy * pc[1] / pc[2] + cy]
        )
        rows = [0, 2] if mono else [0, 1, 2]
        if np.linalg.norm(pred[rows] - m[rows]) > self.cfg.max_reprojection_error_px:
            self.stats.rejected_observations += 1
            return
        if mono:
            u.graph.add(self._mono_factor(m, k, tr.var))
        else:
            u.graph.add(
                gtsam.GenericStereoFactor3D(
                    gtsam.StereoPoint2(m[0], m[1], m[2]),
                    self._stereo_noise,
                    X(k),
                    L(tr.var),
                    self.K,
                    self.body_P_cam,
                )
            )
        u.stamps[L(tr.var)] = float(k)
        tr.last_kf = k
        self._explicit_obs[lid] = self._explicit_obs.get(lid, 0) + 1
        if tr.plane is not None:
            if est.exists(P(tr.plane)):
                u.stamps[P(tr.plane)] = float(k)  # the plane lives while its landmarks do
            else:
                tr.plane = None

    def _mono_factor(self, m: np.ndarray, k: int, var: int) -> gtsam.NonlinearFactor:
        """Keyframe ``k``'s left-only observation ``m`` (uL, NaN, v) of explicit landmark
        ``var``: a smart factor uses such views, so dropping them lost information."""
        return gtsam.GenericProjectionFactorCal3_S2(
            gtsam.Point2(m[0], m[2]), self._mono_noise, X(k), L(var), self._K_mono, self.body_P_cam
        )

    def _convert(self, u: SmootherUpdate, k: int, est: gtsam.Values) -> list[int]:
        """Landmarks on tracked planes leave their smart factors for explicit landmarks held to
        a plane variable (created once a plane has enough of them); the slots to remove."""
        rc = self.rcfg
        tol = rc.planes.inlier_distance_m
        remove: list[int] = []
        for plane in self.tracker.planes.values():
            pv = self._plane_var.get(plane.plane_id)
            if pv is not None and not est.exists(P(pv)):
                del self._plane_var[plane.plane_id]
                pv = None
            cands = []
            for lid in sorted(plane.landmark_ids):
                tr = self.tracks.get(lid)
                if tr is None or tr.var is not None or tr.factor is None or tr.slot is None:
                    continue
                stereo = [np.isfinite(m[1]) for m in tr.meas]
                if sum(stereo) < rc.min_landmark_observations:
                    continue
                res = tr.factor.point()
                if not res.valid():
                    continue
                p = res.get()
                if abs(plane.normal @ p - plane.d) > tol:
                    continue
                if self._normal_sigma(p, plane.normal, tr, stereo, est) > rc.max_landmark_sigma_m:
                    self.counts["plane_refusals"] += 1
                    continue
                cands.append((lid, tr, p, stereo))
            if not cands or (pv is None and len(cands) < rc.min_plane_landmarks):
                continue
            if pv is None:
                self._plane_counter += 1
                pv = self._plane_var[plane.plane_id] = self._plane_counter
                value = gtsam.OrientedPlane3(gtsam.Unit3(plane.normal), plane.d)
                u.values.insert(P(pv), value)
                self._live_planes.add(pv)
                u.graph.add(plane_prior_factor(self._prior_noise, P(pv), value))
            u.stamps[P(pv)] = float(k)
            for lid, tr, p, stereo in cands:
                assert tr.slot is not None
                remove.append(tr.slot)
                self._landmark_counter += 1
                var = self._landmark_counter
                u.values.insert(L(var), p)
                u.stamps[L(var)] = float(k)
                for kk, sp, m, ok in zip(tr.kfs, tr.sps, tr.meas, stereo, strict=True):
                    if ok:
                        u.graph.add(
                            gtsam.GenericStereoFactor3D(
                                sp, self._stereo_noise, X(kk), L(var), self.K, self.body_P_cam
                            )
                        )
                    elif rc.mono_observations:
                        u.graph.add(self._mono_factor(m, kk, var))
                self._plane_factor_pos.append((u.graph.size(), lid))
                u.graph.add(point_plane_factor(self._plane_noise, P(pv), L(var)))
                self._explicit_obs[lid] = len(tr.kfs)
                tr.last_kf = max(tr.kfs)
                tr.clear()
                tr.slot, tr.factor, tr.dirty = None, None, False
                tr.var, tr.plane = var, pv
                self.counts["landmarks_constrained"] += 1
        return remove

    def _normal_sigma(
        self, p: np.ndarray, normal: np.ndarray, tr: Track, stereo: list[bool], est: gtsam.Values
    ) -> float:
        """Standard deviation of the triangulated landmark ``p`` along the plane normal.

        The membership test (``|n·p - d| <= inlier_distance_m``) only means something when the
        point is known better than that along the normal: a far landmark's depth error grows
        with the square of its distance. The information of every view (the stereo projection's
        Jacobian at the current poses, pixel noise ``smart_noise_sigma_px``; a left-only view
        has no ``uR`` row) is summed, so parallax counts, and the normal's variance is read off
        its inverse.
        """
        fx, fy, _, _, b = self.camera
        info = np.zeros((3, 3))
        for kk, ok in zip(tr.kfs, stereo, strict=True):
            if not est.exists(X(kk)):
                continue
            T = est.atPose3(X(kk)).compose(self.body_P_cam)
            Rt = T.rotation().matrix().T
            x, y, z = Rt @ (p - T.translation())
            if z <= 1e-6:
                continue
            J = (
                np.array(
                    [
                        [fx / z, 0.0, -fx * x / z**2],
                        [0.0, fy / z, -fy * y / z**2],
                        [fx / z, 0.0, -fx * (x - b) / z**2],
                    ]
                )[: 3 if ok else 2]
                @ Rt
            )
            info += J.T @ J
        info /= self.cfg.smart_noise_sigma_px**2
        if np.linalg.cond(info) > 1e12:
            return float("inf")
        return float(np.sqrt(normal @ np.linalg.solve(info, normal)))

    def after_update(self, new_idx: list[int], k: int) -> None:
        """Smart-factor bookkeeping; forget explicit landmarks that left the horizon."""
        super().after_update(new_idx, k)
        for pos, lid in self._plane_factor_pos:
            if pos < len(new_idx):
                self._plane_slot[lid] = int(new_idx[pos])
        self._plane_factor_pos = []
        self._forget_left_horizon(k)

    def _forget(self, lid: int) -> None:
        super()._forget(lid)
        self._explicit_obs.pop(lid, None)
        self._plane_slot.pop(lid, None)

    def _check_plane_residuals(self, est: gtsam.Values) -> None:
        """Release landmarks the smoother's estimate puts off their plane.

        Huber only caps an inconsistent point-on-plane factor's pull; a landmark that after
        the update still lies more than ``max_plane_residual_sigmas`` point-on-plane sigmas
        from its plane was a wrong member (a box face's edge, a point in front of a wall):
        its factor is removed at the next update and the landmark stays an explicit one.
        """
        limit = self.rcfg.max_plane_residual_sigmas * self.rcfg.point_plane_sigma_m
        if limit <= 0.0 or self.smoother is None:
            return
        factors = self.smoother.getFactors()
        for lid, slot in list(self._plane_slot.items()):
            tr = self.tracks.get(lid)
            if not factors.exists(slot) or tr is None or tr.var is None or tr.plane is None:
                del self._plane_slot[lid]
                continue
            if not (est.exists(L(tr.var)) and est.exists(P(tr.plane))):
                continue
            c = est.atOrientedPlane3(P(tr.plane)).planeCoefficients()
            if abs(c[:3] @ est.atPoint3(L(tr.var)) - c[3]) > limit:
                self._drop_slots.append(slot)
                del self._plane_slot[lid]
                tr.plane = None
                self.counts["landmarks_released"] += 1

    # -- structure -----------------------------------------------------------------------

    def observe_structure(self, k: int, kf: Observations, window: Mapping[int, Pose]) -> None:
        """Mesh the landmarks, detect planes, track them (they enter at the next keyframe)."""
        if self.smoother is None or k not in window:
            return
        est = self.smoother.calculateEstimate()
        self._check_plane_residuals(est)
        T_wc = window[k].pose @ self.T_B_C
        points = self._points(est, self.rcfg.mesher.min_observations, snap=False)
        mesh = self.mesher.update(
            np.asarray(kf.stereo_meas, dtype=float)[:, [0, 2]], kf.landmark_ids, points, T_wc
        )
        for pid, pv in list(self._plane_var.items()):
            if pid in self.tracker.planes and est.exists(P(pv)):
                coef = est.atOrientedPlane3(P(pv)).planeCoefficients()
                self.tracker.set_estimate(pid, coef[:3], float(coef[3]))
            else:
                del self._plane_var[pid]
        fits = detect_planes(mesh, self.rcfg.planes, seed=k)
        self.tracker.update(k, fits, T_wc[:3, 3], set(points))
        for older, younger in self.tracker.last_merges:
            moved = self._plane_var.pop(younger, None)
            if moved is not None and older not in self._plane_var:
                self._plane_var[older] = moved  # the younger variable carries on for both
        c = self.tracker.counters
        self._live_planes = {j for j in self._live_planes if est.exists(P(j))}
        active = len(self._live_planes)
        on_planes = sum(
            tr.plane is not None and tr.var is not None and est.exists(L(tr.var))
            for tr in self.tracks.values()
        )
        self.counts.update(
            planes_detected=c.detected,
            planes_merged=c.merged,
            planes_retired=c.retired,
            planes_active=active,
            max_planes_active=max(self.counts["max_planes_active"], active),
            landmarks_on_planes=on_planes,
        )

    def landmarks(self, min_observations: int) -> dict[int, np.ndarray]:
        """Live landmarks; those held to a plane are snapped onto its current estimate."""
        est = self.smoother.calculateEstimate() if self.smoother is not None else gtsam.Values()
        return self._points(est, min_observations, snap=True)

    def _points(self, est: gtsam.Values, min_observations: int, snap: bool) -> dict[int, Any]:
        out = super().landmarks(min_observations)
        for lid, tr in self.tracks.items():
            if tr.var is None or self._explicit_obs.get(lid, 0) < min_observations:
                continue
            if not est.exists(L(tr.var)):
                continue
            p = est.atPoint3(L(tr.var))
            if snap and tr.plane is not None and est.exists(P(tr.plane)):
                c = est.atOrientedPlane3(P(tr.plane)).planeCoefficients()
                p = p - (c[:3] @ p - c[3]) * c[:3]
            out[lid] = p
        return out
