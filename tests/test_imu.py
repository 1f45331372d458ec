"""IMU buffer and preintegration: consistency with the exact discrete propagation, interval
splitting at arbitrary stamps, explicit covariances, and IMU gaps."""

from __future__ import annotations

import gtsam
import numpy as np

from chimera.core.geometry import so3_log
from chimera.vio.imu import ImuBuffer, gyro_rotation
from test_backend import BIAS, euroc_imu, simulate


def _buffer(sim) -> ImuBuffer:
    buf = ImuBuffer()
    buf.append(sim.stamps_ns, sim.acc, sim.gyro)
    return buf


def _predict(buf, t0_i, t1_ns, sim, params):
    bias = gtsam.imuBias.ConstantBias(BIAS[:3], BIAS[3:])
    pim = gtsam.PreintegratedImuMeasurements(params, bias)
    buf.integrate(pim, int(sim.stamps_ns[t0_i]), t1_ns)
    nav = gtsam.NavState(gtsam.Pose3(sim.pose(t0_i)), sim.v[t0_i])
    return pim, pim.predict(nav, bias)


def test_preintegration_reproduces_the_discrete_propagation():
    sim = simulate(3.0, bias=BIAS)
    buf = _buffer(sim)
    params = euroc_imu().preintegration_params()
    pim, nav = _predict(buf, 40, int(sim.stamps_ns[240]), sim, params)
    assert abs(pim.deltaTij() - 1.0) < 1e-12
    assert np.linalg.norm(nav.position() - sim.p[240]) < 1e-6  # GTSAM tangent-space discretization
    assert np.linalg.norm(nav.velocity() - sim.v[240]) < 1e-6
    assert np.linalg.norm(so3_log(nav.attitude().matrix().T @ sim.R[240])) < 1e-6


def test_intervals_cut_between_samples_compose_exactly():
    sim = simulate(2.0, bias=BIAS)
    buf = _buffer(sim)
    t0, t1 = int(sim.stamps_ns[10]), int(sim.stamps_ns[300])
    cut = t0 + 123_456_789  # not on a sample
    dt = buf.segments(t0, cut)[2]
    dt2 = buf.segments(cut, t1)[2]
    assert abs(dt.sum() - (cut - t0) * 1e-9) < 1e-12
    assert abs(dt2.sum() - (t1 - cut) * 1e-9) < 1e-12
    R_a = gyro_rotation(buf, t0, cut, BIAS[3:])
    R_b = gyro_rotation(buf, cut, t1, BIAS[3:])
    R_true = sim.R[10].T @ sim.R[300]
    assert np.linalg.norm(so3_log((R_a @ R_b).T @ R_true)) < 1e-9
    assert np.linalg.norm(so3_log(gyro_rotation(buf, t0, t1, BIAS[3:]).T @ R_true)) < 1e-9


def test_every_covariance_is_set_from_the_calibration():
    noise = euroc_imu()
    p = noise.preintegration_params()
    np.testing.assert_allclose(p.getGyroscopeCovariance(), np.eye(3) * 1.6968e-4**2)
    np.testing.assert_allclose(p.getAccelerometerCovariance(), np.eye(3) * 2.0e-3**2)
    np.testing.assert_allclose(p.getIntegrationCovariance(), np.eye(3) * 1e-16)
    expected = np.r_[[3e-3 * 0.5] * 3, [1.9393e-5 * 0.5] * 3]  # sqrt(0.25 s) = 0.5
    np.testing.assert_allclose(noise.bias_between_sigmas(0.25), expected)


def test_an_imu_gap_gives_a_well_conditioned_covariance():
    sim = simulate(3.0, bias=BIAS)
    t = (sim.stamps_ns - sim.stamps_ns[0]) * 1e-9
    keep = ~((t >= 1.0) & (t < 1.5))
    buf = ImuBuffer()
    spacing = buf.append(sim.stamps_ns[keep], sim.acc[keep], sim.gyro[keep])
    assert abs(spacing.max() - 0.505) < 1e-9
    params = euroc_imu().preintegration_params()
    inside = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    buf.integrate(inside, int(sim.stamps_ns[220]), int(sim.stamps_ns[260]))  # fully in the gap
    normal = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    buf.integrate(normal, int(sim.stamps_ns[20]), int(sim.stamps_ns[60]))
    assert np.linalg.cond(inside.preintMeasCov()) < 10 * np.linalg.cond(normal.preintMeasCov())


def test_pruning_keeps_the_sample_holding_at_the_cut():
    sim = simulate(1.0)
    buf = _buffer(sim)
    cut = int(sim.stamps_ns[50]) + 1_000_000
    before = buf.segments(cut, int(sim.stamps_ns[100]))
    buf.prune_before(cut)
    assert len(buf) == len(sim.stamps_ns) - 50
    after = buf.segments(cut, int(sim.stamps_ns[100]))
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)
