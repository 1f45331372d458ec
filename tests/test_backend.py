"""Backend on an exact-measurement synthetic scene: an independent small simulator (landmarks, a
smooth trajectory, IMU from the same discrete propagation GTSAM integrates, stereo projections
through the rectified pinhole model) so that the estimate must match ground truth to ~1e-5."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest

from chimera.core.geometry import so3_exp
from chimera.io.sensor_yaml import ImuCalibration
from chimera.vio.backend import KeyframeMeasurements, NavEstimate, VioBackend
from chimera.vio.camera import StereoRig
from chimera.vio.config import BackendConfig, ImuConfig
from chimera.vio.imu import ImuBuffer, ImuNoise

G = np.array([0.0, 0.0, -9.81])
DT_NS = 5_000_000  # 200 Hz
KF_EVERY = 40  # 0.2 s
# camera looks along body x; image x = -body y, image y = -body z
R_B_C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def ideal_rig() -> StereoRig:
    """A rectified 752x480 rig (f 436 px, 11 cm baseline) mounted off the body's axes."""
    K = np.array([[436.0, 0.0, 364.0], [0.0, 436.0, 257.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = R_B_C @ so3_exp(np.array([0.02, -0.05, 0.03]))
    T[:3, 3] = [0.08, 0.05, -0.03]
    return dataclasses.replace(StereoRig.pinhole(K, 752, 480, 0.11), T_B_Lrect=T)


@dataclass
class Sim:
    stamps_ns: np.ndarray  # (M,) IMU stamps
    R: np.ndarray  # (M, 3, 3)
    p: np.ndarray
    v: np.ndarray
    acc: np.ndarray  # measured
    gyro: np.ndarray
    landmarks: np.ndarray  # (P, 3)
    bias: np.ndarray  # [acc, gyro]

    def pose(self, i: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R[i], self.p[i]
        return T


def simulate(
    duration_s: float = 6.0,
    seed: int = 0,
    bias: np.ndarray | None = None,
    n_landmarks: int = 400,
    static_s: float = 0.0,
) -> Sim:
    """Discrete propagation: R+=Exp(w dt), v+=a dt, p+=v dt + a dt^2/2 (what GTSAM integrates)."""
    rng = np.random.default_rng(seed)
    bias = np.zeros(6) if bias is None else bias
    n = round(duration_s / (DT_NS * 1e-9)) + 1
    t = np.arange(n) * DT_NS * 1e-9
    tm = np.maximum(t - static_s, 0.0)
    ramp = np.clip(tm / 1.0, 0.0, 1.0) ** 2 * (3 - 2 * np.clip(tm / 1.0, 0.0, 1.0))  # smooth start
    w = (
        ramp[:, None]
        * np.c_[0.15 * np.sin(0.7 * tm), 0.1 * np.cos(0.9 * tm), 0.25 * np.sin(0.4 * tm)]
    )
    a = (
        ramp[:, None]
        * np.c_[0.6 * np.cos(0.5 * tm), 0.5 * np.sin(0.8 * tm), 0.3 * np.sin(1.1 * tm)]
    )
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    v = np.empty((n, 3))
    R[0], p[0], v[0] = so3_exp(np.array([0.05, -0.03, 0.4])), np.zeros(3), np.array([0.0, 0.0, 0.0])
    dt = DT_NS * 1e-9
    for i in range(n - 1):
        R[i + 1] = R[i] @ so3_exp(w[i] * dt)
        v[i + 1] = v[i] + a[i] * dt
        p[i + 1] = p[i] + v[i] * dt + 0.5 * a[i] * dt * dt
    acc = np.einsum("nji,nj->ni", R, a - G) + bias[:3]
    gyro = w + bias[3:]
    centre = p.mean(0)
    span = np.ptp(p, axis=0) + 12.0
    lm = centre + (rng.random((n_landmarks, 3)) - 0.5) * span
    return Sim(np.arange(n, dtype=np.int64) * DT_NS + 1_000_000_000, R, p, v, acc, gyro, lm, bias)


def observe(
    sim: Sim, rig: StereoRig, i: int, noise_px: float = 0.0, rng=None
) -> tuple[np.ndarray, np.ndarray]:
    """Stereo (uL, uR, v) of every landmark visible from IMU sample ``i``."""
    T_wc = sim.pose(i) @ rig.T_B_Lrect
    pc = (sim.landmarks - T_wc[:3, 3]) @ T_wc[:3, :3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uL = rig.fx * pc[:, 0] / z + rig.cx
        uR = rig.fx * (pc[:, 0] - rig.baseline) / z + rig.cx
        vv = rig.fy * pc[:, 1] / z + rig.cy
    ok = (
        (z > 0.5)
        & (z < 20.0)
        & (uL > 0)
        & (uL < rig.width)
        & (uR > 0)
        & (vv > 0)
        & (vv < rig.height)
    )
    meas = np.c_[uL, uR, vv][ok]
    if noise_px and rng is not None:
        meas = meas + rng.normal(0.0, noise_px, meas.shape)
    return np.flatnonzero(ok).astype(np.int64), meas


def euroc_imu(scale: float = 1.0) -> ImuNoise:
    cal = ImuCalibration(
        np.eye(4), 200.0, 1.6968e-4 * scale, 1.9393e-5 * scale, 2.0e-3 * scale, 3.0e-3 * scale
    )
    return ImuNoise.from_calibration(cal, ImuConfig(acc_random_walk_scale=1.0))


def run_backend(
    sim: Sim, cfg: BackendConfig, init_bias: np.ndarray, blank_kfs=(), noise_px=0.0, seed=0
):
    rig = ideal_rig()
    rng = np.random.default_rng(seed)
    be = VioBackend(rig, euroc_imu(), cfg)
    buf = ImuBuffer()
    buf.append(sim.stamps_ns, sim.acc, sim.gyro)
    kf_idx = np.arange(0, len(sim.stamps_ns), KF_EVERY)
    ests = []
    for j, i in enumerate(kf_idx):
        ids, meas = observe(sim, rig, i, noise_px, rng)
        if j in blank_kfs:
            ids, meas = ids[:0], meas[:0]
        kf = KeyframeMeasurements(int(sim.stamps_ns[i]), ids, meas)
        if j == 0:
            est = be.initialize(kf, NavEstimate(kf.stamp_ns, sim.pose(i), sim.v[i], init_bias))
        else:
            est = be.add_keyframe(kf, buf)
        ests.append(est)
    return be, kf_idx, ests


def errors(sim: Sim, kf_idx, ests):
    pos = np.array(
        [np.linalg.norm(e.pose[:3, 3] - sim.p[i]) for i, e in zip(kf_idx, ests, strict=True)]
    )
    vel = np.array(
        [np.linalg.norm(e.velocity - sim.v[i]) for i, e in zip(kf_idx, ests, strict=True)]
    )
    return pos, vel


BIAS = np.array([0.05, -0.04, 0.08, 0.003, -0.002, 0.004])


def test_exact_measurements_recover_poses_velocities_biases():
    sim = simulate(6.0, bias=BIAS)
    cfg = BackendConfig(lag_keyframes=10, relinearize_threshold=1e-6, extra_iterations=2)
    be, kf_idx, ests = run_backend(sim, cfg, init_bias=BIAS)
    pos, vel = errors(sim, kf_idx, ests)
    assert pos.max() < 1e-5 and vel.max() < 1e-5
    assert np.abs(ests[-1].bias - BIAS).max() < 1e-5
    assert be.stats.failures == 0 and be.stats.max_active_vision_factors > 50
    # smoothed window agrees too
    for k, w in be.window_estimates().items():
        i = kf_idx[k]
        assert np.linalg.norm(w.pose[:3, 3] - sim.p[i]) < 1e-5


def test_bias_estimated_from_a_wrong_initial_guess():
    sim = simulate(8.0, bias=BIAS)
    cfg = BackendConfig(lag_keyframes=15, relinearize_threshold=1e-5, extra_iterations=2)
    _be, kf_idx, ests = run_backend(sim, cfg, init_bias=np.zeros(6))
    pos, _vel = errors(sim, kf_idx, ests)
    assert np.abs(ests[-1].bias[3:] - BIAS[3:]).max() < 2e-4  # gyro bias
    assert np.abs(ests[-1].bias[:3] - BIAS[:3]).max() < 2e-2  # acc bias (weakly observable)
    assert pos.max() < 2e-2


@pytest.mark.parametrize("mode", ["structureless", "projection"])
def test_noisy_pixels_and_blank_keyframes_keep_running(mode):
    sim = simulate(8.0, bias=BIAS)
    cfg = BackendConfig(mode=mode, smart_noise_sigma_px=1.0, projection_noise_sigma_px=1.0)
    be, kf_idx, ests = run_backend(
        sim, cfg, init_bias=BIAS, blank_kfs=(15, 16, 17, 18, 19), noise_px=1.0
    )
    pos, _ = errors(sim, kf_idx, ests)
    assert be.stats.failures == 0
    assert np.sqrt(np.mean(pos**2)) < 0.05


def test_failed_update_is_recovered(monkeypatch):
    sim = simulate(5.0, bias=BIAS)
    cfg = BackendConfig()
    calls = {"n": 0}
    orig = VioBackend._update

    def flaky(self, kf, pim, guess):
        calls["n"] += 1
        if calls["n"] == 8:
            raise RuntimeError(
                "Indeterminant linear system detected while working near variable x8"
            )
        return orig(self, kf, pim, guess)

    monkeypatch.setattr(VioBackend, "_update", flaky)
    be, kf_idx, ests = run_backend(sim, cfg, init_bias=BIAS)
    pos, _ = errors(sim, kf_idx, ests)
    assert be.stats.failures == 1 and be.stats.recoveries == 1
    assert pos.max() < 1e-3


def test_static_start_links_the_first_moving_keyframe_by_vision():
    """A still start: the smoother starts on a stationary keyframe, the next keyframe comes
    2.4 s later, and the IMU's acc bias is 0.05 m/s^2 off what the estimator believes (the
    IMU alone is then ~14 cm off there). The stationary keyframe's observations must enter the
    vision factors and the update must converge from that poor IMU guess."""
    bias = np.array([0.05, -0.04, 0.0, 0.0, 0.0, 0.0])
    sim = simulate(6.0, bias=bias, static_s=2.4)
    rig = ideal_rig()
    be = VioBackend(rig, euroc_imu(), BackendConfig())
    buf = ImuBuffer()
    buf.append(sim.stamps_ns, sim.acc, sim.gyro)
    still = round(2.4 / (DT_NS * 1e-9))
    kf_idx = [0, still, *range(still + KF_EVERY, len(sim.stamps_ns), KF_EVERY)]
    pos = []
    for j, i in enumerate(kf_idx):
        ids, meas = observe(sim, rig, i)
        kf = KeyframeMeasurements(int(sim.stamps_ns[i]), ids, meas, stationary=j == 0)
        if j == 0:
            est = be.initialize(kf, NavEstimate(kf.stamp_ns, sim.pose(i), sim.v[i], np.zeros(6)))
        else:
            est = be.add_keyframe(kf, buf)
        pos.append(np.linalg.norm(est.pose[:3, 3] - sim.p[i]))
    assert be.stats.failures == 0 and be.stats.rejected_observations == 0
    assert be.stats.convergence_updates > 0  # one step from that guess is not enough
    assert pos[1] < 2e-3  # the first keyframe after the still start, as estimated online
    assert max(pos) < 1e-2
