"""Automatic initialization without ground truth.

* Static start: when the last ~0.5 s of IMU is still (small acc/gyro variance), gravity gives
  roll and pitch (yaw is free: the world frame's yaw is arbitrary), the mean gyro is the gyro
  bias, and the specific-force magnitude error is the acc bias along gravity (Kimera's rule).
* Moving start: visual-inertial alignment (after Qin & Shen, IROS'17; Kimera's unwired
  ``OnlineGravityAlignment``). Stereo VO gives metric relative body poses over a few keyframes;
  the gyro bias comes from rotation residuals against the preintegrated rotations, then one
  linear least-squares solve gives every keyframe velocity and gravity in the first keyframe's
  frame, refined on the sphere |g| = 9.81. Gravity then fixes the world's roll and pitch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from chimera.core.geometry import quat_wxyz_to_matrix, skew, so3_exp, so3_log
from chimera.io.euroc import GroundTruth
from chimera.vio.backend import NavEstimate
from chimera.vio.config import InitConfig
from chimera.vio.imu import ImuBuffer, ImuNoise


def gravity_aligned_rotation(f_body: np.ndarray) -> np.ndarray:
    """Minimal rotation R_world_body taking the measured specific-force direction to +z."""
    a = f_body / np.linalg.norm(f_body)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(a, z)
    s, c = np.linalg.norm(axis), float(a @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return so3_exp(axis / s * np.arctan2(s, c))


def is_still(buffer: ImuBuffer, t_end_ns: int, cfg: InitConfig, rate_hz: float) -> bool:
    """Enough samples, and the 0.1 s means of acc and gyro stable over the window.

    Means over short chunks, not raw variances: a multicopter standing with its rotors on
    (EuRoC's starts) vibrates at ~1 m/s^2 per sample, yet its low-passed IMU is steady.
    """
    t0 = t_end_ns - int(cfg.static_window_s * 1e9)
    chunk = int(cfg.still_chunk_s * 1e9)
    n_chunks = max(round(cfg.static_window_s / cfg.still_chunk_s), 2)
    acc_means, gyro_means = [], []
    for c in range(n_chunks):
        a, _, w, _, n = buffer.mean_and_var(t0 + c * chunk, t0 + (c + 1) * chunk - 1)
        if n < 0.5 * cfg.still_chunk_s * rate_hz:
            return False
        acc_means.append(a)
        gyro_means.append(w)
    return bool(
        np.all(np.std(acc_means, axis=0) < cfg.max_acc_std)
        and np.all(np.std(gyro_means, axis=0) < cfg.max_gyro_std)
    )


def static_initialization(
    buffer: ImuBuffer, t_end_ns: int, cfg: InitConfig, gravity: float
) -> NavEstimate:
    """State at ``t_end_ns`` from a still IMU window: attitude from gravity, biases from means."""
    t0 = t_end_ns - int(cfg.static_window_s * 1e9)
    acc_mean, _, gyro_mean, _, _ = buffer.mean_and_var(t0, t_end_ns)
    R = gravity_aligned_rotation(acc_mean)
    acc_bias = acc_mean - R.T @ np.array([0.0, 0.0, gravity])
    T = np.eye(4)
    T[:3, :3] = R
    return NavEstimate(t_end_ns, T, np.zeros(3), np.r_[acc_bias, gyro_mean])


@dataclass
class AlignmentResult:
    state: NavEstimate  # at the newest keyframe
    gravity_b0: np.ndarray  # unconstrained gravity estimate in the first keyframe frame
    gyro_bias: np.ndarray


@dataclass
class VisualInertialAligner:
    """Collects keyframes with stereo-VO relative poses, then aligns them with the IMU."""

    noise: ImuNoise
    cfg: InitConfig
    stamps_ns: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)  # T_b0_bk

    def reset(self) -> None:
        self.stamps_ns.clear()
        self.poses.clear()

    def add_keyframe(self, stamp_ns: int, T_prev_cur: np.ndarray | None) -> None:
        """``T_prev_cur``: body pose of this KF in the previous one (None breaks the chain)."""
        if not self.stamps_ns:
            self.stamps_ns.append(stamp_ns)
            self.poses.append(np.eye(4))
            return
        if T_prev_cur is None:
            self.reset()
            self.add_keyframe(stamp_ns, None)
            return
        self.stamps_ns.append(stamp_ns)
        self.poses.append(self.poses[-1] @ T_prev_cur)
        if len(self.stamps_ns) > self.cfg.alignment_keyframes:
            del self.stamps_ns[0]
            T0_inv = np.linalg.inv(self.poses[1])
            del self.poses[0]
            self.poses = [T0_inv @ T for T in self.poses]

    @property
    def ready(self) -> bool:
        return len(self.stamps_ns) >= self.cfg.alignment_keyframes

    def _pims(
        self, buffer: ImuBuffer, gyro_bias: np.ndarray
    ) -> list[gtsam.PreintegratedImuMeasurements]:
        params = self.noise.preintegration_params()
        bias = gtsam.imuBias.ConstantBias(np.zeros(3), gyro_bias)
        out = []
        for t0, t1 in zip(self.stamps_ns[:-1], self.stamps_ns[1:], strict=True):
            pim = gtsam.PreintegratedImuMeasurements(params, bias)
            buffer.integrate(pim, t0, t1)
            out.append(pim)
        return out

    def _gyro_bias(self, buffer: ImuBuffer) -> tuple[np.ndarray, float]:
        """Gauss-Newton on Log(dR(b)^T R_k^T R_k+1) with a numerical Jacobian (2 iterations)."""
        bg = np.zeros(3)
        R = [T[:3, :3] for T in self.poses]
        eps = 1e-4

        def residuals(b: np.ndarray) -> np.ndarray:
            return np.concatenate(
                [
                    so3_log(p.deltaRij().matrix().T @ R[i].T @ R[i + 1])
                    for i, p in enumerate(self._pims(buffer, b))
                ]
            )

        for _ in range(2):
            r = residuals(bg)
            J = np.stack([(residuals(bg + eps * e) - r) / eps for e in np.eye(3)], axis=1)
            bg = bg - np.linalg.lstsq(J, r, rcond=None)[0]
        r = residuals(bg).reshape(-1, 3)
        return bg, float(np.linalg.norm(r, axis=1).max())

    def solve(self, buffer: ImuBuffer) -> AlignmentResult | None:
        """Gravity, velocities and gyro bias; None when the alignment is not trustworthy."""
        if not self.ready:
            return None
        bg, rot_res = self._gyro_bias(buffer)
        if rot_res > self.cfg.max_alignment_gyro_residual:
            return None
        pims = self._pims(buffer, bg)
        n = len(self.poses)
        R = [T[:3, :3] for T in self.poses]
        p = [T[:3, 3] for T in self.poses]
        g_mag = self.noise.gravity

        def linear_system(g_fixed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
            cols = 3 * n + (3 if g_fixed is None else 0)
            rows_A, rows_b = [], []
            for k, pim in enumerate(pims):
                dt = pim.deltaTij()
                alpha, beta = np.asarray(pim.deltaPij()), np.asarray(pim.deltaVij())
                A1, A2 = np.zeros((3, cols)), np.zeros((3, cols))
                b1 = p[k + 1] - p[k] - R[k] @ alpha
                b2 = R[k] @ beta
                A1[:, 3 * k : 3 * k + 3] = np.eye(3) * dt
                A2[:, 3 * k : 3 * k + 3] = -np.eye(3)
                A2[:, 3 * k + 3 : 3 * k + 6] = np.eye(3)
                if g_fixed is None:
                    A1[:, 3 * n :] = np.eye(3) * 0.5 * dt * dt
                    A2[:, 3 * n :] = -np.eye(3) * dt
                else:
                    b1 = b1 - 0.5 * dt * dt * g_fixed
                    b2 = b2 + dt * g_fixed
                rows_A += [A1, A2]
                rows_b += [b1, b2]
            return np.vstack(rows_A), np.concatenate(rows_b)

        A, b = linear_system(None)
        x = np.linalg.lstsq(A, b, rcond=None)[0]
        g = x[3 * n :]
        if abs(np.linalg.norm(g) - g_mag) > self.cfg.max_alignment_gravity_error:
            return None
        g_raw = g.copy()
        # refine on the sphere |g| = g_mag: two tangent directions, a few relinearizations
        g = g / np.linalg.norm(g) * g_mag
        for _ in range(4):
            gh = g / np.linalg.norm(g)
            Bt = np.linalg.svd(skew(gh))[0][:, :2]  # basis orthogonal to gh
            A0, b0 = linear_system(g)
            # g(δ) = g + g_mag * Bt δ enters linearly: move its columns to the left side
            Ag, _ = linear_system(None)
            Gcols = Ag[:, 3 * n :] @ (g_mag * Bt)
            sol = np.linalg.lstsq(np.hstack([A0, Gcols]), b0, rcond=None)[0]
            g = g + g_mag * Bt @ sol[3 * n :]
            g = g / np.linalg.norm(g) * g_mag
            x = sol
        v = x[: 3 * n].reshape(n, 3)
        R_w_b0 = gravity_aligned_rotation(-g)  # -g (gravity points down) maps to +z
        T = np.eye(4)
        T[:3, :3] = R_w_b0 @ R[-1]
        T[:3, 3] = R_w_b0 @ p[-1]
        state = NavEstimate(self.stamps_ns[-1], T, R_w_b0 @ v[-1], np.r_[np.zeros(3), bg])
        return AlignmentResult(state, g_raw, bg)


def ground_truth_state(ground_truth: GroundTruth, stamp_ns: int) -> NavEstimate | None:
    """Ground-truth state at ``stamp_ns`` (experiments only); None outside its time span."""
    s = ground_truth.stamps_ns
    if len(s) < 2 or stamp_ns < s[0] or stamp_ns > s[-1]:
        return None
    i = int(np.clip(np.searchsorted(s, stamp_ns), 1, len(s) - 1))
    j = i if abs(int(s[i]) - stamp_ns) <= abs(int(s[i - 1]) - stamp_ns) else i - 1
    T = np.eye(4)
    T[:3, :3] = quat_wxyz_to_matrix(ground_truth.quats_wxyz[j])
    T[:3, 3] = ground_truth.positions[j]
    if ground_truth.velocities is not None:
        vel = ground_truth.velocities[j]
    else:
        dt = (int(s[i]) - int(s[i - 1])) * 1e-9
        vel = (ground_truth.positions[i] - ground_truth.positions[i - 1]) / dt
    bias = np.zeros(6)
    if ground_truth.acc_bias is not None and ground_truth.gyro_bias is not None:
        bias = np.r_[ground_truth.acc_bias[j], ground_truth.gyro_bias[j]]
    return NavEstimate(stamp_ns, T, np.asarray(vel, float), bias)
