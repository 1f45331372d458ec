"""Online camera-IMU time offset: which shift of the IMU's stamps makes its gyro agree with the
rotations stereo VO measures between keyframes.

A camera and an IMU that are not triggered together see the same motion a few milliseconds
apart; at a drone's 1 rad/s and 2 m/s a 4 ms offset is a systematic 0.2 deg / 1 cm per
keyframe that the smoother cannot absorb (semi-real V1_02 sequences, whose images follow the
Vicon ground truth and whose IMU is the real one, are 3-5 ms apart). The estimator is
VINS-Mono's idea with a simpler solver: per keyframe interval, the gyro rotation over the
interval shifted by every candidate offset is compared with the VO rotation; the robust
costs are summed over the run (a fixed grid, so memory stays flat), and the minimum, refined
by a parabola, is used once its standard error is small.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from chimera.core.geometry import so3_exp, so3_log
from chimera.vio.backend import KeyframeMeasurements
from chimera.vio.config import ImuConfig
from chimera.vio.imu import ImuBuffer
from chimera.vio.vision_factors import RectifiedStereo

#: Fewest stereo points a keyframe-to-keyframe vision rotation is solved from.
MIN_PNP_POINTS = 15
#: Reprojection error (px) above which a point is left out of the second PnP solve.
PNP_INLIER_PX = 2.0


def vision_rotation(
    rig: RectifiedStereo,
    prev: KeyframeMeasurements,
    cur: KeyframeMeasurements,
    T_prev_cur_guess: np.ndarray,
) -> np.ndarray | None:
    """Body rotation prev <- cur from vision alone: the previous keyframe's stereo points
    re-projected into the current left image (PnP, refined without the >2 px points).

    The frontend's keyframe rotation is the gyro's whenever the gyro agrees with the tracks
    (2-point RANSAC), so it cannot tell the IMU's timing; this one is independent of the IMU
    (the guess only starts the iterations). None when too few points are shared.
    """
    _, ip, ic = np.intersect1d(prev.landmark_ids, cur.landmark_ids, return_indices=True)
    sp, sc = prev.stereo_meas[ip], cur.stereo_meas[ic]
    disp = sp[:, 0] - sp[:, 1]
    ok = np.isfinite(disp) & (disp > 0.5) & np.isfinite(sc[:, 0]) & np.isfinite(sc[:, 2])
    if int(ok.sum()) < MIN_PNP_POINTS:
        return None
    sp, sc = sp[ok], sc[ok]
    z = rig.fx * rig.baseline / (sp[:, 0] - sp[:, 1])
    X = np.stack([(sp[:, 0] - rig.cx) * z / rig.fx, (sp[:, 2] - rig.cy) * z / rig.fy, z], axis=1)
    uv = np.ascontiguousarray(sc[:, [0, 2]], dtype=np.float64)
    K = np.array([[rig.fx, 0.0, rig.cx], [0.0, rig.fy, rig.cy], [0.0, 0.0, 1.0]])
    T_BC = rig.T_B_Lrect
    T_cam = np.linalg.inv(T_BC) @ T_prev_cur_guess @ T_BC  # cam_prev <- cam_cur
    T_cur_prev = np.linalg.inv(T_cam)
    rvec = cv2.Rodrigues(T_cur_prev[:3, :3])[0]
    tvec = T_cur_prev[:3, 3].reshape(3, 1).copy()
    keep = np.ones(len(X), dtype=bool)
    for _ in range(2):
        if int(keep.sum()) < MIN_PNP_POINTS:
            return None
        ok_, rvec, tvec = cv2.solvePnP(
            X[keep], uv[keep], K, None, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE
        )
        if not ok_:
            return None
        proj = cv2.projectPoints(X, rvec, tvec, K, None)[0].reshape(-1, 2)
        keep = np.linalg.norm(proj - uv, axis=1) < PNP_INLIER_PX
    R_cur_prev = cv2.Rodrigues(rvec)[0]
    R_BC = T_BC[:3, :3]
    return np.asarray(R_BC @ R_cur_prev.T @ R_BC.T)


@dataclass
class _Pair:
    t0_ns: int
    t1_ns: int
    R_vo: np.ndarray  # body rotation t0 <- t1 from stereo VO
    gyro_bias: np.ndarray


class TimeOffsetEstimator:
    """Accumulates per-interval gyro-vs-VO rotation costs over a grid of IMU time shifts."""

    def __init__(self, cfg: ImuConfig):
        self.cfg = cfg
        n = round(cfg.max_time_offset_s / cfg.time_offset_step_s)
        #: candidate shifts added to the IMU's raw stamps (ns)
        self.grid_ns = np.round(np.arange(-n, n + 1) * cfg.time_offset_step_s * 1e9).astype(
            np.int64
        )
        self.margin_ns = int(self.grid_ns[-1]) + int(0.02 * 1e9)
        self._cost = np.zeros(len(self.grid_ns))
        self._pending: list[_Pair] = []
        self.intervals = 0
        #: the shift in use (ns, added to raw IMU stamps) and its standard error (s)
        self.offset_ns = 0
        self.std_s: float | None = None

    @property
    def enabled(self) -> bool:
        return self.cfg.estimate_time_offset

    def keep_from_ns(self) -> int | None:
        """Oldest buffer stamp a pending interval still needs (None: nothing pending)."""
        if not self._pending:
            return None
        return self._pending[0].t0_ns + int(self.grid_ns[0]) + self.offset_ns - self.margin_ns

    def add_interval(
        self, t0_ns: int, t1_ns: int, R_vo: np.ndarray | None, gyro_bias: np.ndarray
    ) -> None:
        """A keyframe interval with its VO rotation (None: VO failed, the interval is skipped)."""
        if R_vo is not None and t1_ns > t0_ns:
            self._pending.append(_Pair(t0_ns, t1_ns, R_vo, np.asarray(gyro_bias, float)))

    def update(self, buffer: ImuBuffer) -> int | None:
        """Score the pending intervals the buffer now covers; return a new shift (ns) to apply
        to the IMU stamps when the estimate moved by at least one grid step, else None.

        ``buffer`` holds stamps already shifted by :attr:`offset_ns`.
        """
        last = buffer.last_stamp_ns
        if last is None:
            return None
        late = int(self.grid_ns[-1]) + self.offset_ns  # the newest sample an interval needs
        while self._pending and self._pending[0].t1_ns + late < last:
            self._score(buffer, self._pending.pop(0))
        if self.intervals < self.cfg.time_offset_min_intervals:
            return None
        est, std = self._minimum()
        self.std_s = std
        if est is None or std > self.cfg.time_offset_max_std_s:
            return None
        new = round(est * 1e9 / 1e5) * 100_000  # 0.1 ms resolution
        if abs(new - self.offset_ns) < self.cfg.time_offset_step_s * 1e9:
            return None
        self.offset_ns = new
        return new

    def _score(self, buffer: ImuBuffer, p: _Pair) -> None:
        """Robust cost of the interval at every candidate shift."""
        lo = p.t0_ns + int(self.grid_ns[0]) + self.offset_ns
        hi = p.t1_ns + int(self.grid_ns[-1]) + self.offset_ns
        stamps, _, gyro = buffer.samples_between(lo - self.margin_ns, hi + self.margin_ns)
        if len(stamps) < 3 or stamps[0] > lo or stamps[-1] < hi:
            return
        w = gyro - p.gyro_bias
        dt = np.diff(stamps) * 1e-9
        steps = so3_exp(w[:-1] * dt[:, None])
        cum = np.empty((len(stamps), 3, 3))
        cum[0] = np.eye(3)
        for i, D in enumerate(steps):
            cum[i + 1] = cum[i] @ D

        def rotation_at(t_ns: np.ndarray) -> np.ndarray:
            # camera time t under candidate g is raw time t - g, buffer time t - g + offset
            i = np.clip(np.searchsorted(stamps, t_ns, side="right") - 1, 0, len(stamps) - 1)
            tail = so3_exp(w[i] * ((t_ns - stamps[i]) * 1e-9)[:, None])
            return np.asarray(cum[i] @ tail)

        shift = self.grid_ns - self.offset_ns
        R0 = rotation_at(p.t0_ns - shift)
        R1 = rotation_at(p.t1_ns - shift)
        R_gyro = np.transpose(R0, (0, 2, 1)) @ R1
        r = np.linalg.norm(so3_log(np.transpose(p.R_vo)[None] @ R_gyro), axis=1)
        c = self.cfg.time_offset_residual_cap_rad
        self._cost += np.minimum(r * r, c * c)
        self.intervals += 1

    def _minimum(self) -> tuple[float | None, float]:
        """Parabola-refined minimum of the summed cost (s) and its standard error (s)."""
        j = int(np.argmin(self._cost))
        if j == 0 or j == len(self._cost) - 1:
            return None, float("inf")
        y0, y1, y2 = self._cost[j - 1 : j + 2]
        curv = y0 - 2.0 * y1 + y2
        h = self.cfg.time_offset_step_s
        if curv <= 0.0:
            return None, float("inf")
        frac = 0.5 * (y0 - y2) / curv
        t = (float(self.grid_ns[j]) * 1e-9) + frac * h
        a = curv / (2.0 * h * h)  # cost ≈ a (t - t*)^2 + c
        c = max(y1 - a * (frac * h) ** 2, 0.0)
        sigma2 = c / max(self.intervals - 1, 1)  # per-interval residual variance (3 axes)
        return t, float(np.sqrt(sigma2 / a))
