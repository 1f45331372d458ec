"""Initialization: static (gravity + gyro bias) on simulated and real IMU, and visual-inertial
alignment from a moving start against the exact simulator of test_backend."""

from __future__ import annotations

import numpy as np

from chimera.core.geometry import quat_wxyz_to_matrix, rotation_angle
from chimera.io.euroc import read_euroc_ground_truth, read_euroc_imu
from chimera.vio.config import InitConfig
from chimera.vio.imu import ImuBuffer, measured_noise_ratio
from chimera.vio.initialization import (
    VisualInertialAligner,
    gravity_aligned_rotation,
    is_still,
    static_initialization,
)
from test_backend import BIAS, DT_NS, KF_EVERY, euroc_imu, simulate

EZ = np.array([0.0, 0.0, 1.0])


def _buffer(stamps, acc, gyro) -> ImuBuffer:
    buf = ImuBuffer()
    buf.append(stamps, acc, gyro)
    return buf


def test_gravity_aligned_rotation_is_minimal():
    f = np.array([0.3, -0.2, 9.7])
    R = gravity_aligned_rotation(f)
    np.testing.assert_allclose(R @ (f / np.linalg.norm(f)), EZ, atol=1e-12)
    assert abs(np.arccos(f[2] / np.linalg.norm(f)) - rotation_angle(R)) < 1e-12


def test_static_start_on_simulated_imu_with_noise():
    sim = simulate(3.0, bias=BIAS, static_s=2.0)
    rng = np.random.default_rng(1)
    acc = sim.acc + rng.normal(0, 2e-3 * np.sqrt(200), sim.acc.shape)
    gyro = sim.gyro + rng.normal(0, 1.7e-4 * np.sqrt(200), sim.gyro.shape)
    buf = _buffer(sim.stamps_ns, acc, gyro)
    cfg = InitConfig()
    t_still = int(sim.stamps_ns[int(1.5 / (DT_NS * 1e-9))])
    assert is_still(buf, t_still, cfg, 200.0)
    assert not is_still(buf, int(sim.stamps_ns[-1]), cfg, 200.0)  # includes the moving part
    est = static_initialization(buf, t_still, cfg, 9.81)
    # gravity direction in the body frame: true R^T e_z
    i = int(1.5 / (DT_NS * 1e-9))
    g_true = sim.R[i].T @ EZ
    g_est = est.pose[:3, :3].T @ EZ
    tilt_err = np.arccos(np.clip(g_true @ g_est, -1, 1))
    # the acc bias orthogonal to gravity is indistinguishable from tilt: error ~ |b_a,perp| / g
    b_perp = BIAS[:3] - (BIAS[:3] @ g_true) * g_true
    assert tilt_err < np.linalg.norm(b_perp) / 9.81 + 2e-3
    np.testing.assert_allclose(est.bias[3:], BIAS[3:], atol=5e-4)
    assert abs(est.bias[:3] @ g_true - BIAS[:3] @ g_true) < 0.01


def test_static_start_on_real_v1_02_imu(shared_data):
    root = shared_data("euroc_extras", "V1_02_medium_excerpt_40s", "mav0")
    stamps, gyro, acc = read_euroc_imu(root / "imu0" / "data.csv")
    gt = read_euroc_ground_truth(root / "gt0" / "data.csv")
    buf = _buffer(stamps, acc, gyro)
    cfg = InitConfig()
    # rotors off for the first 0.5 s, then idling on the ground (vibration) until ~4 s
    for t, gyro_tol in (
        (int(stamps[0]) + 500_000_000, 2e-3),
        (int(gt.stamps_ns[0]) + 500_000_000, 5e-3),
    ):
        assert is_still(buf, t, cfg, 200.0)
        est = static_initialization(buf, t, cfg, 9.81)
        R_gt = quat_wxyz_to_matrix(gt.quats_wxyz[0])  # it does not move before 4 s
        tilt = np.degrees(np.arccos(np.clip((R_gt.T @ EZ) @ (est.pose[:3, :3].T @ EZ), -1, 1)))
        assert tilt < 1.0  # the acc bias (~0.14 m/s^2) limits this to ~0.8 deg
        np.testing.assert_allclose(est.bias[3:], gt.gyro_bias[0], atol=gyro_tol)
    assert not is_still(buf, int(stamps[0]) + 5_500_000_000, cfg, 200.0)  # flying


def test_noise_ratio_measures_the_white_noise_of_a_still_imu():
    sim = simulate(3.0, bias=BIAS, static_s=2.0)
    noise = euroc_imu()
    t0, t1 = int(sim.stamps_ns[0]), int(sim.stamps_ns[0]) + 1_900_000_000  # still until 2 s
    for k_gyro, k_acc in ((1.0, 1.0), (4.0, 10.0)):
        rng = np.random.default_rng(3)
        acc = sim.acc + rng.normal(0, k_acc * noise.acc_sigma * np.sqrt(200), sim.acc.shape)
        gyro = sim.gyro + rng.normal(0, k_gyro * noise.gyro_sigma * np.sqrt(200), sim.gyro.shape)
        ratios = measured_noise_ratio(_buffer(sim.stamps_ns, acc, gyro), t0, t1, noise)
        assert ratios is not None
        # the noisiest of 3 axes over 380 samples: a few % above the true factor
        np.testing.assert_allclose(ratios, (k_gyro, k_acc), rtol=0.15)
    assert measured_noise_ratio(_buffer(sim.stamps_ns, acc, gyro), t0, t0 + 10**7, noise) is None


def test_real_v1_02_imu_is_noisier_than_its_sensor_yaml(shared_data):
    root = shared_data("euroc_extras", "V1_02_medium_excerpt_40s", "mav0")
    stamps, gyro, acc = read_euroc_imu(root / "imu0" / "data.csv")
    buf = _buffer(stamps, acc, gyro)
    t0 = int(stamps[0])  # rotors off: the datasheet densities hold
    off = measured_noise_ratio(buf, t0, t0 + 500_000_000, euroc_imu())
    t0 = int(read_euroc_ground_truth(root / "gt0" / "data.csv").stamps_ns[0])  # rotors idling
    idle = measured_noise_ratio(buf, t0, t0 + 500_000_000, euroc_imu())
    assert off is not None and idle is not None
    assert max(off) < 2.0  # measured 1.23, 1.92: below the inflation threshold
    g, a = idle  # measured 4.05 and 5.60 (the semi-real sequences start here)
    assert 3.0 < g < 5.5 and 4.0 < a < 7.5


def test_visual_inertial_alignment_from_a_moving_start():
    sim = simulate(4.0, bias=np.r_[0.0, 0.0, 0.0, BIAS[3:]])
    # start moving: skip the smooth ramp, align from t = 1.5 s
    buf = _buffer(sim.stamps_ns, sim.acc, sim.gyro)
    al = VisualInertialAligner(euroc_imu(), InitConfig(alignment_keyframes=8))
    idx = np.arange(int(1.5 / (DT_NS * 1e-9)), len(sim.stamps_ns), KF_EVERY)[:8]
    prev = None
    for i in idx:
        T = sim.pose(i)
        al.add_keyframe(int(sim.stamps_ns[i]), None if prev is None else np.linalg.inv(prev) @ T)
        prev = T
    res = al.solve(buf)
    assert res is not None
    np.testing.assert_allclose(res.gyro_bias, BIAS[3:], atol=1e-6)
    i = idx[-1]
    # the world frame is defined up to yaw: compare the gravity direction and speed
    g_true = sim.R[i].T @ EZ
    g_est = res.state.pose[:3, :3].T @ EZ
    assert np.arccos(np.clip(g_true @ g_est, -1, 1)) < 1e-5
    assert abs(np.linalg.norm(res.state.velocity) - np.linalg.norm(sim.v[i])) < 1e-4
    # velocity in the body frame is yaw-free
    np.testing.assert_allclose(
        res.state.pose[:3, :3].T @ res.state.velocity, sim.R[i].T @ sim.v[i], atol=1e-4
    )
