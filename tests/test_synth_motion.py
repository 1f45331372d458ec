"""Synthetic trajectory and IMU: analytic derivatives, drone-like motion, IMU consistency, noise."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.core.geometry import so3_exp, so3_log
from chimera.datasets import (
    EUROC_CAM0,
    EUROC_IMU,
    GRAVITY,
    make_scene,
    make_trajectory,
    simulate_imu,
)


@pytest.fixture(scope="module", params=["room", "warehouse"])
def world(request):
    scene = make_scene(request.param, seed=3)
    return scene, make_trajectory(scene, 60.0, seed=3)


def test_derivatives_match_finite_differences(world):
    _, traj = world
    t = np.linspace(0.0, 60.0, 2001)
    h = 1e-5
    st, ahead, behind = traj.state(t), traj.state(t + h), traj.state(t - h)
    np.testing.assert_allclose((ahead.position - behind.position) / (2 * h), st.velocity, atol=1e-7)
    np.testing.assert_allclose(
        (ahead.velocity - behind.velocity) / (2 * h), st.acceleration, atol=1e-6
    )
    dR = np.swapaxes(behind.rotation, 1, 2) @ ahead.rotation
    np.testing.assert_allclose(so3_log(dR) / (2 * h), st.angular_velocity, atol=1e-6)


def test_motion_is_drone_like(world):
    scene, traj = world
    t = np.arange(0.0, 60.0, 0.005)
    st = traj.state(t)
    speed = np.linalg.norm(st.velocity, axis=1)
    # At rest for the first second (exactly: no motion, no rotation).
    rest = t < 1.0
    assert np.all(speed[rest] == 0.0) and np.all(st.angular_velocity[rest] == 0.0)
    cruise = t > traj.rest + traj.speed_up
    assert 0.3 <= speed[cruise].min() and speed.max() <= 1.2
    assert np.abs(st.angular_velocity).max() < 1.3
    # Camera mostly horizontal: optical axis within 15 degrees of the horizon.
    optical = (st.rotation @ EUROC_CAM0.T_BS[:3, :3])[:, :, 2]
    assert np.degrees(np.abs(np.arcsin(optical[:, 2]))).max() < 15.0
    cams = st.position + st.rotation @ EUROC_CAM0.T_BS[:3, 3]
    assert scene.distance_to_obstacles(cams[::20]).min() >= 0.5


def test_places_are_revisited_after_15_s(world):
    _, traj = world
    t = np.arange(0.0, 60.0, 0.1)
    st = traj.state(t)
    heading = (st.rotation @ EUROC_CAM0.T_BS[:3, :3])[:, :, 2]
    revisits = 0
    for i in range(0, len(t), 10):
        later = t >= t[i] + 15.0
        close = np.linalg.norm(st.position[later] - st.position[i], axis=1) < 0.3
        similar = heading[later] @ heading[i] > np.cos(np.radians(20))
        revisits += bool(np.any(close & similar))
    assert revisits >= 10


def test_same_seed_same_motion_other_seed_differs():
    scene = make_scene("room", 1)
    t = np.linspace(0, 20, 50)
    a = make_trajectory(scene, 20, 5).pose(t)
    assert np.array_equal(a, make_trajectory(scene, 20, 5).pose(t))
    assert not np.allclose(a, make_trajectory(scene, 20, 6).pose(t))


def _integrate(R0, v0, p0, gyro, acc, dt):
    """Trapezoidal strapdown integration (midpoint rotation), from the true initial state."""
    R, v, p = R0.copy(), v0.copy(), p0.copy()
    a_prev = R @ acc[0] + GRAVITY
    for k in range(len(gyro) - 1):
        R_next = R @ so3_exp(0.5 * (gyro[k] + gyro[k + 1]) * dt)
        a_next = R_next @ acc[k + 1] + GRAVITY
        p = p + v * dt + (2 * a_prev + a_next) / 6 * dt * dt
        v = v + 0.5 * (a_prev + a_next) * dt
        R, a_prev = R_next, a_next
    return R, v, p


@pytest.mark.parametrize("t0", [0.0, 6.0, 20.0])
def test_noise_free_imu_integrates_to_ground_truth(world, t0):
    _, traj = world
    t = t0 + np.arange(0, 1001) / EUROC_IMU.rate_hz  # 5 s at 200 Hz
    imu = simulate_imu(traj, t, noise=False)
    st = traj.state(t)
    R, v, p = _integrate(
        st.rotation[0], st.velocity[0], st.position[0], imu.gyro, imu.acc, 1.0 / EUROC_IMU.rate_hz
    )
    assert np.linalg.norm(p - st.position[-1]) < 0.01
    assert np.linalg.norm(v - st.velocity[-1]) < 0.01
    assert np.degrees(np.linalg.norm(so3_log(R.T @ st.rotation[-1]))) < 0.1


def test_imu_at_rest_measures_gravity_in_body_frame(world):
    _, traj = world
    imu = simulate_imu(traj, np.arange(0, 100) / 200.0, noise=False)
    R = traj.state(0.0).rotation[0]
    np.testing.assert_allclose(imu.acc, np.tile(R.T @ -GRAVITY, (100, 1)), atol=1e-12)
    np.testing.assert_allclose(imu.gyro, 0.0, atol=1e-15)
    # EuRoC rig: the IMU's x axis points up when cam0 looks at the horizon.
    assert imu.acc[0, 0] > 9.5


def test_imu_noise_and_bias_statistics():
    scene = make_scene("room", 0)
    traj = make_trajectory(scene, 200.0, 0)
    t = np.arange(0, 40001) / EUROC_IMU.rate_hz
    clean = simulate_imu(traj, t, noise=False)
    noisy = simulate_imu(traj, t, seed=4)
    rate = EUROC_IMU.rate_hz
    gyro_white = noisy.gyro - clean.gyro - noisy.gyro_bias
    acc_white = noisy.acc - clean.acc - noisy.acc_bias
    np.testing.assert_allclose(
        gyro_white.std(axis=0), EUROC_IMU.gyro_noise_density * rate**0.5, rtol=0.05
    )
    np.testing.assert_allclose(
        acc_white.std(axis=0), EUROC_IMU.acc_noise_density * rate**0.5, rtol=0.05
    )
    gyro_steps = np.diff(noisy.gyro_bias, axis=0).std(axis=0)
    acc_steps = np.diff(noisy.acc_bias, axis=0).std(axis=0)
    np.testing.assert_allclose(gyro_steps, EUROC_IMU.gyro_random_walk / rate**0.5, rtol=0.05)
    np.testing.assert_allclose(acc_steps, EUROC_IMU.acc_random_walk / rate**0.5, rtol=0.05)
    assert 0 < np.abs(noisy.gyro_bias[0]).max() < 0.01
    assert 0 < np.abs(noisy.acc_bias[0]).max() < 0.1
