"""GNC on problems with known outliers: linear regression, registration, rotation averaging."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from chimera.core.geometry import rotation_angle, so3_exp
from chimera.gnc import (
    gm_weights,
    gnc,
    initial_mu,
    robust_rotation_averaging,
    tls_weights,
    weighted_umeyama,
)


def test_tls_and_gm_weights_closed_form():
    mu = 2.0
    r2 = np.array([0.0, mu / (mu + 1), 1.0, (mu + 1) / mu, 10.0])
    w = tls_weights(r2, mu)
    assert w[0] == 1.0 and w[1] == 1.0 and w[3] == 0.0 and w[4] == 0.0
    assert w[2] == pytest.approx(np.sqrt(mu * (mu + 1)) - mu)
    np.testing.assert_allclose(gm_weights(np.array([0.0, 1.0]), 1.0), [1.0, 0.25])
    assert initial_mu("tls", 5.0) == pytest.approx(1.0 / 9.0)
    assert initial_mu("gm", 5.0) == pytest.approx(10.0)


def _line_problem(rng, n=200, outlier_rate=0.6):
    x = rng.uniform(-5, 5, n)
    y = 2.5 * x - 1.0 + rng.normal(0, 0.05, n)
    out = rng.random(n) < outlier_rate
    y[out] = rng.uniform(-20, 20, out.sum())
    X = np.column_stack([x, np.ones(n)])

    def solve(w):
        sw = np.sqrt(w)
        return np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]

    return X, y, out, solve


@pytest.mark.parametrize("loss", ["tls", "gm"])
def test_linear_regression_with_60_percent_outliers(loss):
    rng = np.random.default_rng(1)
    X, y, out, solve = _line_problem(rng)
    res = gnc(solve, lambda b: np.abs(X @ b - y), len(y), 0.2, loss=loss)
    assert res.converged
    np.testing.assert_allclose(res.estimate, [2.5, -1.0], atol=0.02)
    assert np.all(res.inliers[~out])  # noise 0.05 << bound 0.2: every inlier kept
    assert (res.inliers & out).sum() <= 0.05 * out.sum()  # outliers that land on the line
    plain = solve(np.ones(len(y)))
    assert abs(plain[0] - 2.5) > 0.3  # least squares alone is ruined


def test_known_inliers_keep_weight_one():
    rng = np.random.default_rng(2)
    X, y, _, solve = _line_problem(rng, outlier_rate=0.3)
    y[0] += 100.0  # an outlier we insist is an inlier
    res = gnc(solve, lambda b: np.abs(X @ b - y), len(y), 0.2, known_inliers=np.array([0]))
    assert res.weights[0] == 1.0 and res.inliers[0]


def test_all_inliers_returns_least_squares_immediately():
    rng = np.random.default_rng(3)
    X, y, _, solve = _line_problem(rng, outlier_rate=0.0)
    res = gnc(solve, lambda b: np.abs(X @ b - y), len(y), 1.0)
    assert res.iterations == 0 and res.inliers.all()


def test_gnc_registration_with_weighted_umeyama():
    """GNC-TLS around weighted Horn/Umeyama: 70 % outlier correspondences, no initial guess."""
    rng = np.random.default_rng(4)
    n = 100
    src = rng.uniform(-1, 1, (n, 3))
    R = Rotation.random(random_state=5).as_matrix()
    t = np.array([0.3, -0.2, 0.5])
    dst = src @ R.T + t + rng.normal(0, 0.002, (n, 3))
    out = rng.random(n) < 0.7
    dst[out] = rng.uniform(-1.5, 1.5, (out.sum(), 3))

    def solve(w):
        return weighted_umeyama(src, dst, w)

    res = gnc(
        solve,
        lambda e: np.linalg.norm(dst - (e[0] * src @ e[1].T + e[2]), axis=1),
        n,
        0.02,
    )
    _, R_est, t_est = res.estimate
    assert np.degrees(rotation_angle(R_est.T @ R)) < 0.5
    assert np.linalg.norm(t_est - t) < 0.005
    np.testing.assert_array_equal(res.inliers, ~out)


def test_robust_rotation_averaging_with_known_odometry():
    rng = np.random.default_rng(6)
    n = 40
    R = Rotation.random(n, random_state=7).as_matrix()
    R = np.swapaxes(R[0], 0, 1)[None] @ R  # anchor: R_0 = I
    edges = np.array(
        [(i, j) for i in range(n) for j in range(i + 1, n) if j == i + 1 or rng.random() < 0.25]
    )
    rel = (
        np.swapaxes(R[edges[:, 0]], 1, 2)
        @ R[edges[:, 1]]
        @ so3_exp(rng.normal(0, 0.005, (len(edges), 3)))
    )
    chain = edges[:, 1] == edges[:, 0] + 1
    out = (rng.random(len(edges)) < 0.4) & ~chain
    rel[out] = Rotation.random(out.sum(), random_state=8).as_matrix()
    res = robust_rotation_averaging(
        n, edges, rel, np.radians(5), known_inliers=np.flatnonzero(chain)
    )
    np.testing.assert_array_equal(res.inliers, ~out)
    err = np.degrees(rotation_angle(np.swapaxes(res.estimate, 1, 2) @ R))
    assert err.max() < 1.0
