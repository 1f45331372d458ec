"""Keyframe-to-keyframe outlier rejection: mono (2-point with known rotation, or 5-point) and
stereo 3D (1-point Mahalanobis voting with known rotation, or Arun 3-point).

Conventions: ``ref`` is the last keyframe, ``cur`` the current frame; rotations and
translations map current-camera coordinates into the reference camera, X_ref = R X_cur + t.
Mono correspondences are rays with z = 1 (normalised image coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from chimera.core.geometry import skew, so3_exp


@dataclass
class MonoResult:
    inliers: np.ndarray  # (N,) bool
    R: np.ndarray | None  # (3, 3) ref <- cur (given or estimated)
    t_dir: np.ndarray | None  # (3,) unit translation direction, ref frame


@dataclass
class StereoResult:
    inliers: np.ndarray  # (N,) bool
    R: np.ndarray | None  # (3, 3) ref <- cur
    t: np.ndarray | None  # (3,) metres
    information: np.ndarray | None  # (3, 3) information of t (1-point voting only)


def _sampson_px(x_ref: np.ndarray, x_cur: np.ndarray, E: np.ndarray, focal: float) -> np.ndarray:
    """Sampson epipolar distance in pixels for each essential matrix in E (K, 3, 3) -> (K, N)."""
    Ex = x_cur @ np.transpose(E, (0, 2, 1))  # (K, N, 3) epipolar lines in the reference image
    Etx = x_ref @ E  # (K, N, 3) lines in the current image
    num = np.sum(x_ref * Ex, axis=2) ** 2
    den = Ex[..., 0] ** 2 + Ex[..., 1] ** 2 + Etx[..., 0] ** 2 + Etx[..., 1] ** 2
    return focal * np.sqrt(num / np.maximum(den, 1e-300))


@numba.njit(cache=True, nogil=True)
def _sampson_inlier_counts(
    x_ref: np.ndarray, x_cur: np.ndarray, E: np.ndarray, threshold: float
) -> np.ndarray:
    """Per essential matrix in E (K, 3, 3): correspondences whose Sampson distance (normalised
    coordinates) is below ``threshold``; the (K, N) errors are never stored."""
    k_hyp, n = E.shape[0], x_ref.shape[0]
    counts = np.zeros(k_hyp, np.int64)
    t2 = threshold * threshold
    for k in range(k_hyp):
        e = E[k]
        c = 0
        for i in range(n):
            r0, r1, r2 = x_ref[i, 0], x_ref[i, 1], x_ref[i, 2]
            q0, q1, q2 = x_cur[i, 0], x_cur[i, 1], x_cur[i, 2]
            ex0 = e[0, 0] * q0 + e[0, 1] * q1 + e[0, 2] * q2
            ex1 = e[1, 0] * q0 + e[1, 1] * q1 + e[1, 2] * q2
            ex2 = e[2, 0] * q0 + e[2, 1] * q1 + e[2, 2] * q2
            et0 = e[0, 0] * r0 + e[1, 0] * r1 + e[2, 0] * r2
            et1 = e[0, 1] * r0 + e[1, 1] * r1 + e[2, 1] * r2
            num = r0 * ex0 + r1 * ex1 + r2 * ex2
            den = max(ex0 * ex0 + ex1 * ex1 + et0 * et0 + et1 * et1, 1e-300)
            if num * num / den < t2:
                c += 1
        counts[k] = c
    return counts


def _samples(rng: np.random.Generator, n: int, k: int, iterations: int) -> np.ndarray:
    """(iterations, k) minimal samples of distinct indices in [0, n), uniformly: the j-th index
    is drawn from the n - j left and shifted past the ones already drawn (k draws per sample,
    not n as in a random permutation)."""
    out = np.empty((iterations, k), np.int64)
    for j in range(k):
        r = rng.integers(0, n - j, size=iterations)
        for c in np.sort(out[:, :j], axis=1).T:  # the chosen ones, ascending
            r += r >= c
        out[:, j] = r
    return out


def mono_ransac_known_rotation(
    x_ref: np.ndarray,
    x_cur: np.ndarray,
    R_ref_cur: np.ndarray,
    *,
    focal: float,
    threshold_px: float = 1.0,
    iterations: int = 100,
    rng: np.random.Generator | None = None,
) -> MonoResult:
    """2-point RANSAC for the translation direction with the rotation fixed (from the IMU).

    Each correspondence constrains t to the plane spanned by x_ref and R x_cur, so two give
    t = n1 x n2 with n = x_ref x R x_cur. With (near) zero translation every point fits any
    hypothesis, which is the right answer: all inliers; stationarity is judged by the caller.
    """
    n = len(x_ref)
    if n < 2:
        return MonoResult(np.zeros(n, bool), R_ref_cur, None)
    rng = rng if rng is not None else np.random.default_rng(0)
    normals = np.cross(x_ref, x_cur @ R_ref_cur.T)
    pairs = _samples(rng, n, 2, iterations)
    t_hyp = np.cross(normals[pairs[:, 0]], normals[pairs[:, 1]])
    norms = np.linalg.norm(t_hyp, axis=1)
    keep = norms > 1e-12
    if not keep.any():
        return MonoResult(np.ones(n, bool), R_ref_cur, None)
    t_hyp = t_hyp[keep] / norms[keep, None]
    E = skew(t_hyp) @ R_ref_cur
    counts = _sampson_inlier_counts(
        np.ascontiguousarray(x_ref), np.ascontiguousarray(x_cur), E, threshold_px / focal
    )
    best = int(np.argmax(counts))
    inliers = _sampson_px(x_ref, x_cur, E[best : best + 1], focal)[0] < threshold_px
    # Least-squares refinement: t is the null vector of the inliers' plane normals.
    t = t_hyp[best]
    if inliers.sum() >= 3:
        _, _, Vt = np.linalg.svd(normals[inliers], full_matrices=False)
        t_ref = Vt[-1] * np.sign(Vt[-1] @ t)
        err_ref = _sampson_px(x_ref, x_cur, (skew(t_ref[None]) @ R_ref_cur), focal)[0]
        refined = err_ref < threshold_px
        if refined.sum() >= inliers.sum():
            t, inliers = t_ref, refined
    return MonoResult(inliers, R_ref_cur, t)


def mono_ransac_5point(
    x_ref: np.ndarray,
    x_cur: np.ndarray,
    *,
    focal: float,
    threshold_px: float = 1.0,
    confidence: float = 0.999,
    max_iterations: int = 1000,
) -> MonoResult:
    """5-point (Nister) RANSAC via ``cv2.findEssentialMat`` on normalised coordinates."""
    n = len(x_ref)
    if n < 5:
        return MonoResult(np.zeros(n, bool), None, None)
    p_ref = np.ascontiguousarray(x_ref[:, :2], dtype=np.float64)
    p_cur = np.ascontiguousarray(x_cur[:, :2], dtype=np.float64)
    # Points1 = current, points2 = reference, so that recoverPose returns ref <- cur.
    try:
        E, mask = cv2.findEssentialMat(
            p_cur,
            p_ref,
            np.eye(3),
            method=cv2.RANSAC,
            prob=confidence,
            threshold=threshold_px / focal,
            maxIters=max_iterations,
        )
    except cv2.error:  # degenerate samples (e.g. no parallax) make its polynomial solver assert
        return MonoResult(np.zeros(n, bool), None, None)
    if E is None or mask is None or E.shape[0] < 3:
        return MonoResult(np.zeros(n, bool), None, None)
    E = E[:3]
    inliers = mask.ravel().astype(bool)
    _, R, t, _ = cv2.recoverPose(E, p_cur, p_ref, np.eye(3), mask=mask.copy())
    return MonoResult(inliers, R, t.ravel() / max(float(np.linalg.norm(t)), 1e-300))


def stereo_covariances(J: np.ndarray, pixel_sigma: float) -> np.ndarray:
    """(N, 3, 3) covariance of back-projected points from isotropic pixel noise."""
    return pixel_sigma**2 * J @ np.transpose(J, (0, 2, 1))


@numba.njit(cache=True, nogil=True)
def _compatibility_counts(t: np.ndarray, cov: np.ndarray, threshold: float) -> np.ndarray:
    """counts[i] = #{j : (t_i - t_j)^T (S_i + S_j)^-1 (t_i - t_j) < threshold}, incl. i."""
    n = t.shape[0]
    compat = np.zeros((n, n), np.bool_)
    for i in range(n):
        compat[i, i] = True
        for j in range(i + 1, n):
            a = cov[i, 0, 0] + cov[j, 0, 0]
            b = cov[i, 0, 1] + cov[j, 0, 1]
            c = cov[i, 0, 2] + cov[j, 0, 2]
            d = cov[i, 1, 1] + cov[j, 1, 1]
            e = cov[i, 1, 2] + cov[j, 1, 2]
            f = cov[i, 2, 2] + cov[j, 2, 2]
            r0 = t[i, 0] - t[j, 0]
            r1 = t[i, 1] - t[j, 1]
            r2 = t[i, 2] - t[j, 2]
            # Inverse of the symmetric [[a b c] [b d e] [c e f]] via cofactors.
            A = d * f - e * e
            B = c * e - b * f
            C = b * e - c * d
            det = a * A + b * B + c * C
            if det <= 0.0:
                continue
            D = a * f - c * c
            E = b * c - a * e
            F = a * d - b * b
            m = (
                A * r0 * r0
                + D * r1 * r1
                + F * r2 * r2
                + 2.0 * (B * r0 * r1 + C * r0 * r2 + E * r1 * r2)
            ) / det
            if m < threshold:
                compat[i, j] = True
                compat[j, i] = True
    return compat


def stereo_ransac_1point(
    p_ref: np.ndarray,
    p_cur: np.ndarray,
    cov_ref: np.ndarray,
    cov_cur: np.ndarray,
    R_ref_cur: np.ndarray,
    *,
    threshold: float = 1.0,
    chi2_threshold: float = 7.8,
    refinements: int = 3,
) -> StereoResult:
    """Kimera's deterministic 1-point voting for the translation with a known rotation, plus a
    consensus refinement.

    Each match proposes t_i = p_ref - R p_cur with covariance S_i = S_ref + R S_cur R^T; the
    seed set is the largest set of proposals compatible (squared Mahalanobis of t_i - t_j with
    S_i + S_j below ``threshold``) with one of them. Kimera stops there, but a far, uncertain
    point is compatible with everything, outliers included; so t is re-estimated as the
    information-weighted mean of the set and the inliers re-selected by their own residual
    against it (chi2 test with ``chi2_threshold``, 7.8 = 95 % for 3 dof), a few times.
    """
    n = len(p_ref)
    if n == 0:
        return StereoResult(np.zeros(0, bool), R_ref_cur, None, None)
    t_i = p_ref - p_cur @ R_ref_cur.T
    S = cov_ref + R_ref_cur @ cov_cur @ R_ref_cur.T
    compat = _compatibility_counts(
        np.ascontiguousarray(t_i), np.ascontiguousarray(S), float(threshold)
    )
    inliers = compat[int(np.argmax(compat.sum(axis=1)))]
    info = np.linalg.inv(S)
    for it in range(refinements + 1):
        info_sum = info[inliers].sum(axis=0)
        t = np.linalg.solve(info_sum, np.einsum("nij,nj->i", info[inliers], t_i[inliers]))
        if it == refinements:
            break
        r = t_i - t
        S_r = S + np.linalg.inv(info_sum)
        m = np.einsum("ni,ni->n", r, np.linalg.solve(S_r, r[..., None])[..., 0])
        new = m < chi2_threshold
        if new.sum() < 1 or np.array_equal(new, inliers):
            break
        inliers = new
    return StereoResult(inliers, R_ref_cur, t, info_sum)


def _kabsch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched Arun/Kabsch: R, t minimising |P - (R Q + t)| for (K, m, 3) point sets."""
    cp = P.mean(axis=1, keepdims=True)
    cq = Q.mean(axis=1, keepdims=True)
    Hm = np.einsum("kni,knj->kij", Q - cq, P - cp)
    U, _, Vt = np.linalg.svd(Hm)
    D = np.ones((len(P), 3))
    D[:, 2] = np.sign(np.linalg.det(np.transpose(Vt, (0, 2, 1)) @ np.transpose(U, (0, 2, 1))))
    R = np.transpose(Vt, (0, 2, 1)) @ (D[:, :, None] * np.transpose(U, (0, 2, 1)))
    t = cp[:, 0] - np.einsum("kij,kj->ki", R, cq[:, 0])
    return R, t


def stereo_ransac_arun(
    p_ref: np.ndarray,
    p_cur: np.ndarray,
    cov_ref: np.ndarray,
    cov_cur: np.ndarray,
    *,
    threshold: float = 7.8,
    iterations: int = 100,
    refinements: int = 3,
    rng: np.random.Generator | None = None,
) -> StereoResult:
    """3-point Arun RANSAC for R, t; a point fits if its squared Mahalanobis residual (with
    covariance S_ref + R S_cur R^T) is below ``threshold`` (7.8 = chi2(3) at 95 %). The winner
    is refined by Gauss-Newton on its inliers' Mahalanobis residuals, re-selecting inliers."""
    n = len(p_ref)
    if n < 3:
        return StereoResult(np.zeros(n, bool), None, None, None)
    rng = rng if rng is not None else np.random.default_rng(0)
    idx = _samples(rng, n, 3, iterations)
    R, t = _kabsch(p_ref[idx], p_cur[idx])

    def residual_inliers(R: np.ndarray, t: np.ndarray, W: np.ndarray | None = None) -> np.ndarray:
        r = p_ref[None] - (p_cur @ np.transpose(R, (0, 2, 1)) + t[:, None, :])
        if W is None:
            Rk = R[:, None]
            W = np.linalg.inv(cov_ref[None] + Rk @ cov_cur[None] @ Rk.swapaxes(2, 3))
        Wr = (W @ r[..., None])[..., 0]
        return np.sum(r * Wr, axis=2) < threshold

    # Hypotheses are scored with the rotation left out of the covariance (inter-keyframe
    # rotations are small); the winner's inliers use the exact one.
    W_approx = np.linalg.inv(cov_ref + cov_cur)[None]
    inl = residual_inliers(R, t, W_approx)
    best = int(np.argmax(inl.sum(axis=1)))
    inliers, R_best, t_best = inl[best], R[best], t[best]
    for _ in range(refinements):
        if inliers.sum() < 3:
            break
        R_ref, t_ref = _refine_pose(
            p_ref[inliers], p_cur[inliers], cov_ref[inliers], cov_cur[inliers], R_best, t_best
        )
        refined = residual_inliers(R_ref[None], t_ref[None])[0]
        if refined.sum() < 3:
            break
        done = np.array_equal(refined, inliers)
        inliers, R_best, t_best = refined, R_ref, t_ref
        if done:
            break
    return StereoResult(inliers, R_best, t_best, None)


def _refine_pose(
    p_ref: np.ndarray,
    p_cur: np.ndarray,
    cov_ref: np.ndarray,
    cov_cur: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    iterations: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on sum r^T S^-1 r, r = p_ref - (R p_cur + t): stereo depth noise is strongly
    anisotropic, so plain (Euclidean) Kabsch is biased by the far points."""
    for _ in range(iterations):
        W = np.linalg.inv(cov_ref + R @ cov_cur @ R.T)
        r = p_ref - (p_cur @ R.T + t)
        # d r / d theta (R <- exp(theta) R) = [R p]_x ; d r / d t = -I
        J = np.zeros((len(r), 3, 6))
        J[:, :, :3] = skew(p_cur @ R.T)
        J[:, :, 3:] = -np.eye(3)
        JtW = np.transpose(J, (0, 2, 1)) @ W
        H = (JtW @ J).sum(axis=0)
        g = (JtW @ r[..., None]).sum(axis=0)[:, 0]
        delta = -np.linalg.solve(H, g)
        R = so3_exp(delta[:3]) @ R
        t = t + delta[3:]
        if np.linalg.norm(delta) < 1e-7:  # ~0.1 mm / 0.1 mrad: far below the noise
            break
    return R, t
