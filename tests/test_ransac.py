"""Mono and stereo RANSAC recover a known relative pose from correspondences with outliers."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.core.geometry import rotation_angle, so3_exp
from chimera.vio.camera import StereoRig
from chimera.vio.ransac import (
    mono_ransac_5point,
    mono_ransac_known_rotation,
    stereo_covariances,
    stereo_ransac_1point,
    stereo_ransac_arun,
)
from test_stereo_camera import CAM0, CAM1

FOCAL = 436.0


def _scene(seed: int, n: int = 200, outlier_ratio: float = 0.3):
    """Points in the current camera, a pose ref <- cur, and which correspondences are outliers."""
    rng = np.random.default_rng(seed)
    p_cur = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(2, 8, n)])
    R = so3_exp(np.array([0.03, -0.05, 0.02]))
    t = np.array([0.25, -0.05, 0.1])
    p_ref = p_cur @ R.T + t
    outlier = rng.random(n) < outlier_ratio
    return rng, p_ref, p_cur, R, t, outlier


def _rays(p: np.ndarray) -> np.ndarray:
    return p / p[:, 2:3]


def _noisy_rays(rng, p: np.ndarray, sigma_px: float) -> np.ndarray:
    x = _rays(p)
    x[:, :2] += rng.normal(0, sigma_px / FOCAL, (len(p), 2))
    return x


def _corrupt(rng, x: np.ndarray, outlier: np.ndarray) -> np.ndarray:
    x = x.copy()
    x[outlier, :2] += (
        rng.uniform(15, 40, (outlier.sum(), 2)) / FOCAL * rng.choice([-1, 1], (outlier.sum(), 2))
    )
    return x


def test_two_point_recovers_translation_direction_and_outliers() -> None:
    rng, p_ref, p_cur, R, t, outlier = _scene(0)
    x_ref = _noisy_rays(rng, p_ref, 0.2)
    x_cur = _corrupt(rng, _noisy_rays(rng, p_cur, 0.2), outlier)
    res = mono_ransac_known_rotation(x_ref, x_cur, R, focal=FOCAL, threshold_px=1.0, rng=rng)
    assert np.array_equal(res.inliers, ~outlier)
    cos = abs(res.t_dir @ t) / np.linalg.norm(t)
    assert np.degrees(np.arccos(min(cos, 1.0))) < 1.0


def test_two_point_with_zero_translation_keeps_everything() -> None:
    _, _, p_cur, R, _, _ = _scene(1, outlier_ratio=0.0)
    x_ref = _rays(p_cur @ R.T)
    res = mono_ransac_known_rotation(x_ref, _rays(p_cur), R, focal=FOCAL)
    assert res.inliers.all()


def test_five_point_recovers_rotation_and_translation() -> None:
    rng, p_ref, p_cur, R, t, outlier = _scene(2)
    x_ref = _noisy_rays(rng, p_ref, 0.2)
    x_cur = _corrupt(rng, _noisy_rays(rng, p_cur, 0.2), outlier)
    res = mono_ransac_5point(x_ref, x_cur, focal=FOCAL, threshold_px=1.0)
    assert np.mean(res.inliers == ~outlier) > 0.97
    assert np.degrees(rotation_angle(res.R.T @ R)) < 0.3
    assert np.degrees(np.arccos(min(res.t_dir @ t / np.linalg.norm(t), 1.0))) < 3.0


def test_mono_with_too_few_points() -> None:
    x = np.array([[0.1, 0.2, 1.0]])
    assert not mono_ransac_known_rotation(x, x, np.eye(3), focal=FOCAL).inliers.any()
    assert mono_ransac_5point(x, x, focal=FOCAL).R is None


def _stereo_problem(seed: int):
    rig = StereoRig.from_calibration(CAM0, CAM1)
    rng, p_ref, p_cur, R, t, outlier = _scene(seed, n=150)
    # Outliers: the current measurement belongs to another point 0.3-1 m away (a bad track or
    # a bad right match).
    wrong = p_cur.copy()
    offset = rng.normal(size=(outlier.sum(), 3))
    offset *= rng.uniform(0.3, 1.0, (outlier.sum(), 1)) / np.linalg.norm(offset, axis=1)[:, None]
    wrong[outlier] += offset
    s_ref = rig.project(p_ref) + rng.normal(0, 0.3, (len(p_ref), 3))
    s_cur = rig.project(wrong) + rng.normal(0, 0.3, (len(p_cur), 3))
    J_ref, J_cur = rig.backproject_jacobian(s_ref), rig.backproject_jacobian(s_cur)
    return (
        rig.backproject(*s_ref.T),
        rig.backproject(*s_cur.T),
        stereo_covariances(J_ref, 0.5),
        stereo_covariances(J_cur, 0.5),
        R,
        t,
        outlier,
    )


def _distinguishable(q_ref, q_cur, c_ref, c_cur, R, t, outlier) -> np.ndarray:
    """Outliers whose squared Mahalanobis residual against the true motion exceeds 12: a wrong
    disparity on a far point can look like noise, and no method can reject those."""
    r = q_ref - q_cur @ R.T - t
    S = c_ref + R @ c_cur @ R.T
    m_true = np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0])
    clear = outlier & (m_true > 12)
    assert clear.sum() > 0.8 * outlier.sum()
    return clear


def test_one_point_stereo_voting() -> None:
    problem = _stereo_problem(3)
    q_ref, q_cur, c_ref, c_cur, R, t, outlier = problem
    res = stereo_ransac_1point(q_ref, q_cur, c_ref, c_cur, R, threshold=1.0)
    assert not (res.inliers & _distinguishable(*problem)).any()
    assert res.inliers[~outlier].mean() > 0.95
    assert np.linalg.norm(res.t - t) < 0.01
    assert res.information.shape == (3, 3)


def test_arun_stereo_ransac() -> None:
    problem = _stereo_problem(4)
    q_ref, q_cur, c_ref, c_cur, R, t, outlier = problem
    res = stereo_ransac_arun(q_ref, q_cur, c_ref, c_cur, rng=np.random.default_rng(0))
    assert not (res.inliers & _distinguishable(*problem)).any()
    assert res.inliers[~outlier].mean() > 0.9
    assert np.degrees(rotation_angle(res.R.T @ R)) < 0.2
    assert np.linalg.norm(res.t - t) < 0.02


def test_stereo_covariance_matches_monte_carlo() -> None:
    """Kimera's tracker test: the first-order covariance of a back-projected stereo point
    agrees with Monte Carlo sampling of pixel noise (within 20 %)."""
    rig = StereoRig.from_calibration(CAM0, CAM1)
    s = np.array([[420.0, 400.0, 230.0]])
    cov = stereo_covariances(rig.backproject_jacobian(s), 0.5)[0]
    rng = np.random.default_rng(5)
    samples = s + rng.normal(0, 0.5, (20000, 3))
    mc = np.cov(rig.backproject(*samples.T).T)
    assert np.allclose(np.diag(cov), np.diag(mc), rtol=0.2)
    assert np.abs(cov - mc).max() < 0.2 * np.abs(mc).max()


@pytest.mark.parametrize("n", [0, 2])
def test_stereo_with_too_few_points(n: int) -> None:
    p = np.ones((n, 3))
    c = np.tile(np.eye(3), (n, 1, 1))
    assert stereo_ransac_arun(p, p, c, c).R is None
    assert stereo_ransac_1point(p, p, c, c, np.eye(3)).inliers.shape == (n,)
