"""core: SE(d) helpers against independent computations, the tangent reorder, lazy packages."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from scipy.linalg import expm, logm

from chimera.core.geometry import (
    adjoint,
    invert_pose,
    make_pose,
    rotation_angle,
    se3_exp,
    se_log,
    skew,
    so3_exp,
)
from chimera.core.pose_graph import swap_tangent


def _hat(xi: np.ndarray) -> np.ndarray:
    """se(3) matrix of a twist [v, omega] (independent of the code under test)."""
    X = np.zeros((4, 4))
    X[:3, :3] = skew(xi[3:])
    X[:3, 3] = xi[:3]
    return X


def test_se3_exp_and_log_match_the_matrix_exponential() -> None:
    rng = np.random.default_rng(3)
    xi = np.concatenate([rng.normal(0, 2, (20, 3)), rng.normal(0, 1, (20, 3))], axis=1)
    T = se3_exp(xi)
    for x, Tk in zip(xi, T, strict=True):
        np.testing.assert_allclose(Tk, expm(_hat(x)), atol=1e-12)
    np.testing.assert_allclose(se_log(T), xi, atol=1e-10)
    # batched over leading axes, and exact at the identity
    assert se_log(T.reshape(4, 5, 4, 4)).shape == (4, 5, 6)
    np.testing.assert_array_equal(se_log(np.eye(4)), np.zeros(6))


def test_se_log_near_pi_and_in_2d() -> None:
    w = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0) * (np.pi - 1e-6)
    T = make_pose(so3_exp(w), np.array([0.3, -0.2, 1.0]))
    # the axis comes from (R + I) / 2 there: first-order accurate in pi - theta
    np.testing.assert_allclose(se3_exp(se_log(T)), T, atol=1e-5)
    th = 0.7
    T2 = make_pose(np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]), [1.0, 2.0])
    L = np.real(logm(T2))
    np.testing.assert_allclose(se_log(T2), [L[0, 2], L[1, 2], L[1, 0]], atol=1e-12)


def test_adjoint_moves_a_twist_across_a_pose() -> None:
    rng = np.random.default_rng(4)
    T = make_pose(so3_exp(rng.normal(size=3)), rng.normal(size=3))
    xi = 0.1 * rng.normal(size=6)
    np.testing.assert_allclose(
        T @ se3_exp(xi) @ invert_pose(T), se3_exp(adjoint(T) @ xi), atol=1e-12
    )
    # SE(2): the same identity through the matrix exponential
    th, t = 0.4, np.array([1.5, -0.5])
    T2 = make_pose(np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]), t)
    x2 = np.array([0.05, -0.02, 0.03])
    X2 = np.array([[0, -x2[2], x2[0]], [x2[2], 0, x2[1]], [0, 0, 0]])
    Y = adjoint(T2) @ x2
    Y2 = np.array([[0, -Y[2], Y[0]], [Y[2], 0, Y[1]], [0, 0, 0]])
    np.testing.assert_allclose(T2 @ expm(X2) @ invert_pose(T2), expm(Y2), atol=1e-12)


def test_swap_tangent_is_the_g2o_gtsam_permutation() -> None:
    M = np.arange(36.0).reshape(6, 6)
    S = swap_tangent(M)
    np.testing.assert_array_equal(S[:3, :3], M[3:, 3:])
    np.testing.assert_array_equal(S[:3, 3:], M[3:, :3])
    np.testing.assert_array_equal(swap_tangent(S), M)
    np.testing.assert_array_equal(swap_tangent(np.eye(3) * 2), np.eye(3) * 2)


def test_config_modules_do_not_import_the_heavy_solvers() -> None:
    code = (
        "import sys, chimera.pgo.config, chimera.gnc, chimera.core; "
        "print(sorted(m for m in ('gtsam', 'cv2', 'numba') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_public_function_named_like_its_module_stays_the_function() -> None:
    code = (
        "import chimera.gnc.max_clique, chimera.pgo.solve; "
        "from chimera.gnc import max_clique; from chimera.pgo import solve; "
        "print(type(max_clique).__name__, type(solve).__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["function", "function"]


def test_rotation_angle_is_accurate_from_tiny_angles_to_pi() -> None:
    axis = np.array([0.6, 0.0, 0.8])
    angles = np.array([1e-9, 1e-5, 0.3, 2.0, np.pi - 1e-7])
    R = so3_exp(angles[:, None] * axis)
    np.testing.assert_allclose(rotation_angle(R), angles, rtol=1e-7)
    assert rotation_angle(np.eye(3)) == 0.0
