"""Outlier handling of the smart-factor backend against the simulated truth of test_backend:
one keyframe whose observations of 15 landmarks are shifted 6 px (a KLT slip on repeated
texture), exact measurements elsewhere."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.vio.backend import KeyframeMeasurements, NavEstimate, VioBackend
from chimera.vio.config import BackendConfig
from chimera.vio.imu import ImuBuffer
from test_backend import BIAS, KF_EVERY, euroc_imu, ideal_rig, observe, simulate

BAD_KF, SHIFT_PX, N_BAD = 12, 6.0, 15
OLD = BackendConfig(dynamic_outlier_threshold_px=8.0, reupdate_after_rejection=False)
NEW = BackendConfig(dynamic_outlier_threshold_px=4.0, reupdate_after_rejection=True)


def run(cfg: BackendConfig, duration_s: float) -> tuple[VioBackend, list[float]]:
    """Position error of every published keyframe estimate."""
    sim = simulate(duration_s, bias=BIAS)
    rig = ideal_rig()
    be = VioBackend(rig, euroc_imu(), cfg)
    buf = ImuBuffer()
    buf.append(sim.stamps_ns, sim.acc, sim.gyro)
    pos = []
    for j, i in enumerate(range(0, len(sim.stamps_ns), KF_EVERY)):
        ids, meas = observe(sim, rig, i)
        if j == BAD_KF:
            meas = meas.copy()
            meas[:N_BAD, :2] += SHIFT_PX
        kf = KeyframeMeasurements(int(sim.stamps_ns[i]), ids, meas)
        if j == 0:
            est = be.initialize(kf, NavEstimate(kf.stamp_ns, sim.pose(i), sim.v[i], BIAS))
        else:
            est = be.add_keyframe(kf, buf)
        pos.append(float(np.linalg.norm(est.pose[:3, 3] - sim.p[i])))
    return be, pos


@pytest.mark.parametrize("duration_s", [4.0, 5.0])
def test_shifted_observations_pull_the_published_estimate_less(duration_s):
    """The defaults (GTSAM's gate at 8 px, rejections applied from the next keyframe on)
    publish the shifted keyframe 4-5 cm off and the next one 1-13 mm off; the 4 px gate and
    the second update after the rejection publish the next one within 0.1 mm. (The shifted
    keyframe itself: 43 mm on the 4 s path, where the pulled first estimate also rejects good
    observations, exact on the 5 s path.)"""
    _, old = run(OLD, duration_s)
    be, new = run(NEW, duration_s)
    assert old[BAD_KF] > 0.04 and new[BAD_KF] < old[BAD_KF]
    assert old[BAD_KF + 1] > 1e-3 and new[BAD_KF + 1] < 1e-4
    assert be.stats.reupdates >= 1 and be.stats.failures == 0
    assert max(new[:BAD_KF] + new[BAD_KF + 1 :]) < 2e-4
