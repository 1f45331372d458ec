"""IMU simulation from a trajectory's closed-form derivatives, with EuRoC's noise model.

gyro = omega_body + b_g + n_g,   acc = R_wb^T (a_world - g) + b_a + n_a,   g = (0, 0, -9.81).

White noise has discrete standard deviation ``density * sqrt(rate)``; the biases follow random
walks with per-sample standard deviation ``random_walk / sqrt(rate)`` from a small random
initial value. The true biases are returned too: they go into the 17-column ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chimera.datasets.camera_model import EUROC_IMU, ImuModel
from chimera.datasets.trajectory import PatrolTrajectory

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class ImuSamples:
    t: np.ndarray  # (M,) seconds
    gyro: np.ndarray  # (M, 3) rad/s, body frame
    acc: np.ndarray  # (M, 3) m/s^2, body frame (specific force)
    gyro_bias: np.ndarray  # (M, 3) true bias at each sample
    acc_bias: np.ndarray  # (M, 3)


def simulate_imu(
    trajectory: PatrolTrajectory,
    t: np.ndarray,
    model: ImuModel = EUROC_IMU,
    seed: int = 0,
    noise: bool = True,
    initial_gyro_bias_sigma: float = 2e-3,
    initial_acc_bias_sigma: float = 2e-2,
) -> ImuSamples:
    """Sample the IMU at times ``t``; ``noise=False`` gives exact, bias-free measurements."""
    t = np.asarray(t, dtype=float)
    st = trajectory.state(t)
    specific = np.einsum("nji,nj->ni", st.rotation, st.acceleration - GRAVITY)
    gyro = st.angular_velocity.copy()
    if not noise:
        zeros = np.zeros_like(gyro)
        return ImuSamples(t, gyro, specific, zeros, zeros.copy())
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x494D55]))
    m = len(t)
    rate = model.rate_hz
    bg = _random_walk(rng, m, initial_gyro_bias_sigma, model.gyro_random_walk / np.sqrt(rate))
    ba = _random_walk(rng, m, initial_acc_bias_sigma, model.acc_random_walk / np.sqrt(rate))
    ng = rng.standard_normal((m, 3)) * model.gyro_noise_density * np.sqrt(rate)
    na = rng.standard_normal((m, 3)) * model.acc_noise_density * np.sqrt(rate)
    return ImuSamples(t, gyro + bg + ng, specific + ba + na, bg, ba)


def _random_walk(rng: np.random.Generator, m: int, sigma0: float, step: float) -> np.ndarray:
    start = rng.standard_normal(3) * sigma0
    steps = rng.standard_normal((m, 3)) * step
    steps[0] = 0.0
    return start + np.cumsum(steps, axis=0)
