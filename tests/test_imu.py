"""IMU buffer and preintegration: consistency with the exact discrete propagation, interval
splitting at arbitrary stamps, explicit covariances, and IMU gaps."""

from __future__ import annotations

import itertools

import gtsam
import numpy as np

from chimera.core.geometry import so3_exp, so3_log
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


def _vibrating(scale_acc: np.ndarray, scale_gyro: np.ndarray, seed: int = 0) -> ImuBuffer:
    """A still IMU whose white noise is ``scale`` times the EuRoC densities, per axis."""
    noise = euroc_imu()
    rng = np.random.default_rng(seed)
    n = 400
    stamps = np.arange(n, dtype=np.int64) * 5_000_000
    white = rng.normal(size=(n, 3)) * np.sqrt(200)
    acc = np.r_[0.0, 0.0, 9.81] + white * scale_acc * noise.acc_sigma
    gyro = rng.normal(size=(n, 3)) * np.sqrt(200) * scale_gyro * noise.gyro_sigma
    buf = ImuBuffer()
    buf.append(stamps, acc, gyro)
    return buf


def test_an_interval_model_follows_the_vibration_of_each_axis():
    noise = euroc_imu()  # defaults: half the measured noise, per axis, above 2x the model
    buf = _vibrating(np.array([1.0, 30.0, 8.0]), np.array([1.0, 1.0, 12.0]))
    model = noise.for_interval(buf, 0, 2_000_000_000)
    np.testing.assert_allclose(model.acc_axes, (1.0, 15.0, 4.0), rtol=0.2, atol=0.01)
    np.testing.assert_allclose(model.gyro_axes, (1.0, 1.0, 6.0), rtol=0.2, atol=0.01)
    cov = model.preintegration_params().getAccelerometerCovariance()
    np.testing.assert_allclose(np.sqrt(np.diag(cov)) / noise.acc_sigma, model.acc_axes)
    quiet = _vibrating(np.ones(3), np.ones(3))
    assert noise.for_interval(quiet, 0, 2_000_000_000) is noise  # the datasheet model holds
    assert noise.for_interval(buf, 0, 50_000_000) is noise  # too few samples to measure


def test_a_centred_hold_integrates_instantaneous_samples_more_accurately():
    # gyro samples are the rate at their stamps (EuRoC, chimera synth); compare both holds
    # against the exact rotation of w(t) = (0.8 sin 3t, 0.5 cos 2t, 0.3 sin 5t)
    def rate(t):
        return np.c_[0.8 * np.sin(3 * t), 0.5 * np.cos(2 * t), 0.3 * np.sin(5 * t)]

    fine = np.arange(0, 2.0, 1e-5)
    R_true = np.eye(3)
    for D in so3_exp(rate(fine + 0.5e-5) * 1e-5):
        R_true = R_true @ D
    stamps = np.arange(0, 401, dtype=np.int64) * 5_000_000
    gyro = rate(stamps * 1e-9)
    errors = []
    for shift in (0, -2_500_000):
        buf = ImuBuffer()
        buf.append(stamps + shift, np.zeros_like(gyro), gyro)
        R = gyro_rotation(buf, 0, 2_000_000_000, np.zeros(3))
        errors.append(np.linalg.norm(so3_log(R.T @ R_true)))
    assert errors[1] < 0.2 * errors[0]  # measured: forward 2.2e-3 rad, centred 4.6e-6


def test_the_time_offset_estimator_finds_a_shifted_gyro():
    # the body turns with w(t); the "vision" rotations between keyframes are exact, the gyro
    # sample stamped s is w(s - 4 ms) with white noise: the IMU's stamps are 4 ms late
    from chimera.vio.config import ImuConfig
    from chimera.vio.time_offset import TimeOffsetEstimator

    def rate(t):
        return np.c_[0.8 * np.sin(3 * t), 0.5 * np.cos(2.3 * t), 0.4 * np.sin(1.7 * t)]

    fine_dt = 1e-4
    fine = np.arange(0, 12.0, fine_dt)
    R_fine = np.empty((len(fine) + 1, 3, 3))
    R_fine[0] = np.eye(3)
    for i, D in enumerate(so3_exp(rate(fine + 0.5 * fine_dt) * fine_dt)):
        R_fine[i + 1] = R_fine[i] @ D
    stamps = np.arange(0, 2401, dtype=np.int64) * 5_000_000
    rng = np.random.default_rng(1)
    gyro = rate(stamps * 1e-9 - 0.004) + rng.normal(0, 5e-3, (len(stamps), 3))
    est = TimeOffsetEstimator(ImuConfig(estimate_time_offset=True, time_offset_min_intervals=20))
    est.offset_ns = -2_500_000  # centred samples
    buf = ImuBuffer()
    buf.append(stamps + est.offset_ns, np.zeros_like(gyro), gyro)
    kf = np.arange(1, 56) * 200_000_000
    shift = None
    for t0, t1 in itertools.pairwise(kf):
        i0, i1 = round(t0 * 1e-9 / fine_dt), round(t1 * 1e-9 / fine_dt)
        est.add_interval(int(t0), int(t1), R_fine[i0].T @ R_fine[i1], np.zeros(3))
        old = est.offset_ns
        new = est.update(buf)
        if new is not None:
            buf.shift(new - old)  # what the estimation step does
            shift = new
    assert shift is not None and est.std_s is not None and est.std_s < 1e-3
    # held forward, stamps + offset: -4 ms for the lateness, -2.5 ms to centre the samples
    assert abs(shift * 1e-9 - (-0.004 - 0.0025)) < 5e-4


def test_the_vision_rotation_ignores_the_imu_guess():
    from chimera.vio.backend import KeyframeMeasurements
    from chimera.vio.time_offset import vision_rotation
    from test_backend import ideal_rig, observe

    sim = simulate(3.0, bias=BIAS)
    rig = ideal_rig()
    i0, i1 = 200, 240  # 0.2 s apart
    R_true = sim.R[i0].T @ sim.R[i1]
    off = np.eye(4)
    off[:3, :3] = R_true @ so3_exp(np.array([0.0, 0.02, 0.0]))  # a gyro 1.1 deg off
    errors = []
    for noise_px in (0.0, 0.5):
        rng = np.random.default_rng(4)
        kfs = [KeyframeMeasurements(0, *observe(sim, rig, i, noise_px, rng)) for i in (i0, i1)]
        for guess in (off, np.eye(4)):
            R = vision_rotation(rig, kfs[0], kfs[1], guess)
            assert R is not None
            errors.append(np.degrees(np.linalg.norm(so3_log(R.T @ R_true))))
    assert max(errors[:2]) < 1e-4  # exact without pixel noise, whatever the guess
    assert abs(errors[2] - errors[3]) < 1e-4 and errors[2] < 0.3  # 39 points, 0.5 px: 0.12 deg
    few = KeyframeMeasurements(0, kfs[1].landmark_ids[:10], kfs[1].stereo_meas[:10])
    assert vision_rotation(rig, kfs[0], few, off) is None
