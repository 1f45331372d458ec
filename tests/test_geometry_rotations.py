"""core.geometry's numpy-only rotation conversions against independent computations: the matrix
exponential, quaternion rotation by Hamilton products, and SciPy's ``Rotation`` (which they
replace in `chimera vio`'s imports); and that `chimera vio` loads no keyframe-stage module."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from chimera.core.geometry import (
    matrix_to_quat_wxyz,
    project_to_so,
    quat_wxyz_to_matrix,
    skew,
    so3_exp,
    so3_log,
)

#: the batch sizes that take the scalar path (a few) and the array path (many)
SIZES = (1, 5, 16, 17, 300)


def _rotvecs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Rotation vectors from 1e-7 rad to just under pi, both sides of the 1e-3 series switch."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.exp(rng.uniform(np.log(1e-7), np.log(np.pi - 1e-3), n))
    angle[: min(n, 2)] = [9.99e-4, 1.001e-3][: min(n, 2)]
    return axis * angle[:, None]


def _hamilton(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Product of w-first quaternions."""
    pw, pv, qw, qv = p[0], p[1:], q[0], q[1:]
    return np.r_[pw * qw - pv @ qv, pw * qv + qw * pv + np.cross(pv, qv)]


@pytest.mark.parametrize("n", SIZES)
def test_so3_exp_is_the_matrix_exponential_and_so3_log_its_inverse(n: int) -> None:
    rng = np.random.default_rng(8100 + n)
    w = _rotvecs(rng, n)
    R = so3_exp(w)
    assert R.shape == (n, 3, 3)
    for wk, Rk in zip(w, R, strict=True):
        np.testing.assert_allclose(Rk, expm(skew(wk)), atol=2e-15)
        np.testing.assert_allclose(so3_exp(wk), Rk, rtol=0, atol=0)  # one vector, same bits
    np.testing.assert_allclose(so3_log(R), w, rtol=1e-9, atol=1e-15)
    assert so3_exp(w.reshape(1, n, 3)).shape == (1, n, 3, 3)


def test_so3_log_gives_the_angle_in_zero_to_pi() -> None:
    axis = np.array([2.0, -1.0, 2.0]) / 3.0
    for angle, expected in ((np.pi + 0.5, -(np.pi - 0.5)), (2 * np.pi - 1e-4, -1e-4), (0.0, 0.0)):
        np.testing.assert_allclose(so3_log(so3_exp(angle * axis)), expected * axis, atol=1e-12)


@pytest.mark.parametrize("n", SIZES)
def test_quaternions_rotate_as_their_matrices(n: int) -> None:
    rng = np.random.default_rng(8110 + n)
    q = rng.normal(size=(n, 4)) * rng.uniform(0.1, 10.0, (n, 1))  # not unit: normalized
    R = quat_wxyz_to_matrix(q)
    v = rng.normal(size=3)
    for qk, Rk in zip(q, R, strict=True):
        u = qk / np.linalg.norm(qk)
        rotated = _hamilton(_hamilton(u, np.r_[0.0, v]), u * [1, -1, -1, -1])[1:]
        np.testing.assert_allclose(Rk @ v, rotated, atol=1e-14)
    back = matrix_to_quat_wxyz(R)
    assert np.all(back[:, 0] >= 0)
    u = q / np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(back, u * np.sign(u[:, :1]), atol=1e-14)


@pytest.mark.parametrize("n", SIZES)
def test_conversions_match_scipy_rotation(n: int) -> None:
    """The same formulas as SciPy in the same order: equal to the last bit or two."""
    rng = np.random.default_rng(8120 + n)
    w = _rotvecs(rng, n)
    ref = Rotation.from_rotvec(w)
    np.testing.assert_allclose(so3_exp(w), ref.as_matrix(), rtol=0, atol=5e-16)
    R = ref.as_matrix() + rng.normal(size=(n, 3, 3)) * 1e-9  # off orthogonal: SVD first
    np.testing.assert_allclose(so3_log(R), Rotation.from_matrix(R).as_rotvec(), atol=5e-16)
    xyzw = Rotation.from_matrix(R).as_quat(canonical=False)
    xyzw *= np.where(xyzw[:, 3:] < 0, -1.0, 1.0)
    np.testing.assert_allclose(matrix_to_quat_wxyz(R), xyzw[:, [3, 0, 1, 2]], atol=5e-16)
    q = rng.normal(size=(n, 4))
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), expected, atol=5e-16)


def test_special_rotations_and_bad_input() -> None:
    half_turns = np.array([np.diag(d) for d in ([1.0, -1, -1], [-1.0, 1, -1], [-1.0, -1, 1])])
    for R in (np.eye(3), *half_turns):
        q = matrix_to_quat_wxyz(R)
        np.testing.assert_allclose(quat_wxyz_to_matrix(q), R, atol=1e-15)
        assert abs(np.linalg.norm(so3_log(R)) - (0.0 if R[0, 0] == R[1, 1] == 1 else np.pi)) < 1e-12
    M = so3_exp(np.array([0.3, -0.2, 0.1])) + 1e-4  # far from orthogonal: its nearest rotation
    np.testing.assert_allclose(
        matrix_to_quat_wxyz(M), matrix_to_quat_wxyz(project_to_so(M)), atol=1e-15
    )
    assert matrix_to_quat_wxyz(np.zeros((0, 3, 3))).shape == (0, 4)
    assert so3_exp(np.zeros((0, 3))).shape == (0, 3, 3)
    with pytest.raises(ValueError, match="determinant"):
        matrix_to_quat_wxyz(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="zero norm"):
        quat_wxyz_to_matrix(np.zeros(4))
    with pytest.raises(ValueError, match="zero norm"):
        quat_wxyz_to_matrix(np.array([np.nan, 0.0, 0.0, 1.0]))


def test_chimera_vio_imports_no_keyframe_stage_nor_scipy_spatial() -> None:
    code = (
        "import sys, chimera.cli.commands, chimera.cli.progress, chimera.system.runner; "
        "print(sorted(m for m in sys.modules if m.startswith(('scipy.spatial', 'scipy.sparse', "
        "'chimera.lcd.detector', 'chimera.mesher.mesher', 'chimera.pgo.online', "
        "'chimera.semantics.integrator', 'chimera.semantics.objects'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
