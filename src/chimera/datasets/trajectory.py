"""Smooth, analytic, drone-like trajectories that patrol a scene's free corridor in laps.

The horizontal path is the scene's patrol polygon convolved with a periodic Gaussian in arc
length (done exactly on its Fourier series): a C-infinity closed curve with rounded corners and
no overshoot. A phase variable advances along it after a rest period, with a smooth speed-up,
so every lap revisits the same places (loop closures). Height, a yaw offset, pitch and roll are
slow sinusoids of the travelled distance, so they freeze while the vehicle rests.

Everything — pose, velocity, acceleration, body angular velocity — is evaluated in closed form,
which makes the simulated IMU exactly consistent with the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chimera.core.geometry import make_pose
from chimera.datasets.camera_model import EUROC_CAM0
from chimera.datasets.scene import Scene

# Level frame L (x forward, y left, z up) → camera axes (x right, y down, z forward).
_R_L_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class MotionState:
    """Closed-form state at times ``t`` (all arrays lead with len(t))."""

    t: np.ndarray
    position: np.ndarray  # (N, 3) body origin in world
    velocity: np.ndarray  # (N, 3) world frame
    acceleration: np.ndarray  # (N, 3) world frame
    rotation: np.ndarray  # (N, 3, 3) R_world_body
    angular_velocity: np.ndarray  # (N, 3) body frame

    @property
    def poses(self) -> np.ndarray:
        return make_pose(self.rotation, self.position)


@dataclass(frozen=True)
class _Sinusoids:
    """sum_i a_i sin(w_i x + phi_i) and its first two derivatives."""

    amp: np.ndarray
    freq: np.ndarray
    phase: np.ndarray

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        amp: np.ndarray | list[float],
        lo: list[float],
        hi: list[float],
    ) -> _Sinusoids:
        """Sines of random periods in [lo, hi] seconds and random phases."""
        return cls(
            np.asarray(amp, dtype=float),
            2 * np.pi / rng.uniform(lo, hi),
            rng.uniform(0, 2 * np.pi, len(lo)),
        )

    def __call__(self, x: np.ndarray, order: int = 0) -> np.ndarray:
        arg = np.outer(x, self.freq) + self.phase
        if order == 0:
            return (self.amp * np.sin(arg)).sum(axis=1)
        if order == 1:
            return (self.amp * self.freq * np.cos(arg)).sum(axis=1)
        return -(self.amp * self.freq**2 * np.sin(arg)).sum(axis=1)


class PatrolTrajectory:
    """Laps around a scene's patrol loop; body frame = IMU frame of the EuRoC rig.

    ``R_body_level`` fixes the body (IMU) axes so that cam0 looks along the level frame's
    forward axis, as on the EuRoC VI-sensor.
    """

    def __init__(
        self,
        scene: Scene,
        duration: float,
        seed: int = 0,
        rest: float = 1.5,
        speed_up: float = 2.5,
        smoothing: float | None = None,
        R_BS_cam0: np.ndarray | None = None,
    ):
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5452414A]))
        self.duration = float(duration)
        self.rest = float(rest)
        self.speed_up = float(speed_up)
        self.speed = scene.speed * rng.uniform(0.92, 1.0)
        loop = np.asarray(scene.patrol_loop, dtype=float)
        if rng.random() < 0.5:
            loop = loop[::-1]
        sigma = smoothing if smoothing is not None else rng.uniform(1.1, 1.3)
        self._k, self._coef, self.lap_length = _smoothed_loop_series(loop, sigma)
        self._phase0 = rng.uniform(0.0, 1.0)
        lo, hi = scene.fly_height
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        self._mid_height = mid
        self._height = _Sinusoids.random(rng, np.array([0.6, 0.35]) * half, [9.0, 4.0], [14.0, 6.0])
        self._yaw = _Sinusoids.random(rng, [0.22, 0.08], [7.0, 3.0], [10.0, 4.5])
        self._pitch0 = rng.uniform(0.0, 0.08)  # slightly nose-down
        self._pitch = _Sinusoids.random(rng, [0.05, 0.02], [5.0, 2.5], [8.0, 3.5])
        self._roll = _Sinusoids.random(rng, [0.05, 0.02], [6.0, 2.0], [9.0, 3.0])
        R_BS = EUROC_CAM0.T_BS[:3, :3] if R_BS_cam0 is None else np.asarray(R_BS_cam0)[:3, :3]
        self.R_level_body = _R_L_CAM @ R_BS.T

    # -- time → distance travelled along the loop --------------------------------------------

    def _distance(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance λ(t) [m] and its two time derivatives; C3 smootherstep speed-up after rest."""
        u = np.clip((t - self.rest) / self.speed_up, 0.0, 1.0)
        ramp = self.speed_up * (u**6 - 3 * u**5 + 2.5 * u**4)
        ramp = np.where(
            t > self.rest + self.speed_up, self.speed_up / 2 + (t - self.rest - self.speed_up), ramp
        )
        ramp_d = 6 * u**5 - 15 * u**4 + 10 * u**3
        ramp_dd = (30 * u**4 - 60 * u**3 + 30 * u**2) / self.speed_up
        return self.speed * ramp, self.speed * ramp_d, self.speed * ramp_dd

    def state(self, t: np.ndarray | float) -> MotionState:
        """Closed-form pose, velocity, acceleration and body rates at time(s) t [s]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        lam, lam_d, lam_dd = self._distance(t)
        s = self._phase0 + lam / self.lap_length
        s_d, s_dd = lam_d / self.lap_length, lam_dd / self.lap_length
        basis = np.exp(2j * np.pi * np.outer(s, self._k))
        w = 2j * np.pi * self._k
        z0 = basis @ self._coef
        z1 = basis @ (self._coef * w)
        z2 = basis @ (self._coef * w * w)
        vel_xy = z1 * s_d
        acc_xy = z2 * s_d**2 + z1 * s_dd
        h = self._mid_height + self._height(lam)
        h_d = self._height(lam, 1) * lam_d
        h_dd = self._height(lam, 2) * lam_d**2 + self._height(lam, 1) * lam_dd

        position = np.stack([z0.real, z0.imag, h], axis=1)
        velocity = np.stack([vel_xy.real, vel_xy.imag, h_d], axis=1)
        acceleration = np.stack([acc_xy.real, acc_xy.imag, h_dd], axis=1)

        yaw = np.angle(z1) + self._yaw(lam)
        yaw_d = (z2 / z1).imag * s_d + self._yaw(lam, 1) * lam_d
        pitch = self._pitch0 + self._pitch(lam)
        pitch_d = self._pitch(lam, 1) * lam_d
        roll = self._roll(lam)
        roll_d = self._roll(lam, 1) * lam_d
        R_wl = _euler_zyx(yaw, pitch, roll)
        # Body rates of R = Rz(yaw) Ry(pitch) Rx(roll), expressed in the level frame.
        cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
        omega_l = np.stack(
            [
                roll_d - yaw_d * sp,
                pitch_d * cr + yaw_d * cp * sr,
                -pitch_d * sr + yaw_d * cp * cr,
            ],
            axis=1,
        )
        rotation = R_wl @ self.R_level_body
        omega_b = omega_l @ self.R_level_body  # R_lb^T ω_l, batched
        return MotionState(t, position, velocity, acceleration, rotation, omega_b)

    def _field(self, t: np.ndarray | float, name: str) -> np.ndarray:
        """One :class:`MotionState` field at ``t``, without the batch axis for a scalar t."""
        x = getattr(self.state(t), name)
        return x[0] if np.ndim(t) == 0 else x

    def pose(self, t: np.ndarray | float) -> np.ndarray:
        """(N, 4, 4) T_world_body (or (4, 4) for a scalar t)."""
        return self._field(t, "poses")

    def velocity(self, t: np.ndarray | float) -> np.ndarray:
        return self._field(t, "velocity")

    def acceleration(self, t: np.ndarray | float) -> np.ndarray:
        return self._field(t, "acceleration")

    def angular_velocity(self, t: np.ndarray | float) -> np.ndarray:
        """Body-frame angular velocity [rad/s]."""
        return self._field(t, "angular_velocity")

    def first_revisit_delay(self) -> float:
        """Seconds of cruising for one full lap: places seen are seen again after this long."""
        return self.lap_length / self.speed


def _euler_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    R = np.empty((*yaw.shape, 3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def _smoothed_loop_series(loop: np.ndarray, sigma: float, samples: int = 4096):
    """Fourier series (k, c_k) of the closed polygon in arc-length phase, Gaussian-smoothed.

    Returns the integer frequencies, the complex coefficients of z = x + iy over phase s in
    [0, 1), and the polygon's perimeter (the phase-to-metres scale).
    """
    closed = np.vstack([loop, loop[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(cum[-1])
    arc = np.arange(samples) * length / samples
    x = np.interp(arc, cum, closed[:, 0])
    y = np.interp(arc, cum, closed[:, 1])
    coef = np.fft.fft(x + 1j * y) / samples
    k = np.fft.fftfreq(samples, 1.0 / samples)
    gain = np.exp(-0.5 * (2 * np.pi * k * sigma / length) ** 2)
    keep = gain > 1e-12
    return k[keep], coef[keep] * gain[keep], length


def make_trajectory(scene: Scene, duration: float, seed: int = 0) -> PatrolTrajectory:
    """Seeded patrol trajectory for ``scene``; checks it keeps ``scene.clearance`` everywhere."""
    traj = PatrolTrajectory(scene, duration, seed)
    t = np.arange(0.0, duration + 1e-9, 0.05)
    st = traj.state(t)
    cams = st.position + st.rotation @ EUROC_CAM0.T_BS[:3, 3]
    clearance = min(
        scene.distance_to_obstacles(st.position).min(), scene.distance_to_obstacles(cams).min()
    )
    if clearance < scene.clearance:
        raise RuntimeError(
            f"trajectory for scene {scene.name!r} seed {seed} passes {clearance:.2f} m from an "
            f"obstacle (needs {scene.clearance} m): scene layout bug"
        )
    return traj
