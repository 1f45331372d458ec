"""Robust 3D registration from putative correspondences, TEASER-style (Yang, Shi, Carlone 2020).

Model: ``dst_i = s R src_i + t + noise`` with ``||noise|| <= noise_bound`` for inliers. The
estimate is decoupled through invariants of pairs of correspondences (translation- and
rotation-invariant measurements, TIMs/TRIMs):

1. scale (optional): adaptive voting on the TRIM ratios ``||dst_ij|| / ||src_ij||``; the few best
   voting peaks are candidate scales;
2. pruning: two correspondences are consistent when
   ``| ||dst_ij|| - s ||src_ij|| | <= 2 noise_bound``; inliers are pairwise consistent, so the
   maximum clique of the consistency graph (exact, see :mod:`chimera.gnc.max_clique`) keeps them
   and drops almost every outlier; with unknown scale the candidate scale with the largest clique
   wins;
3. rotation: GNC-TLS over the TIMs of the clique, with weighted Horn/SVD as the non-minimal solver;
4. translation: adaptive (interval) voting per axis on ``dst_i - s R src_i``;
5. polish: weighted Umeyama on the final inliers (residual <= noise_bound), which removes the bias
   of voting midpoints when the noise is not negligible.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.distance import pdist

from chimera.core.geometry import project_to_so
from chimera.gnc.core import gnc
from chimera.gnc.max_clique import max_clique


@dataclass
class RegistrationResult:
    """``dst ≈ scale * rotation @ src + translation``; ``inliers``: indices of correspondences
    within the noise bound of the estimate; ``clique``: the max-clique survivors."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    inliers: np.ndarray
    clique: np.ndarray
    clique_optimal: bool
    timings: dict[str, float] = field(default_factory=dict)

    def transform(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points) @ self.rotation.T + self.translation


def weighted_umeyama(
    src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None, with_scale: bool = False
) -> tuple[float, np.ndarray, np.ndarray]:
    """Weighted least-squares similarity (or rigid) transform: (s, R, t) minimizing
    sum w ||dst - (s R src + t)||^2, in any dimension."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=float)
    wsum = w.sum()
    if not wsum > 0:
        raise ValueError("weighted_umeyama needs a positive total weight")
    mu_s = w @ src / wsum
    mu_d = w @ dst / wsum
    xs, xd = src - mu_s, dst - mu_d
    cov = (w[:, None] * xd).T @ xs / wsum
    U, S, Vt = np.linalg.svd(cov)
    D = np.ones(src.shape[1])
    D[-1] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = (U * D) @ Vt
    s = 1.0
    if with_scale:
        var_s = float(w @ np.sum(xs * xs, axis=1) / wsum)
        s = float(np.sum(S * D) / var_s) if var_s > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def weighted_horn_rotation(a: np.ndarray, b: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """R minimizing sum w ||b - s R a||^2 for any s > 0 (no centering: a, b are TIMs)."""
    return project_to_so((weights[:, None] * b).T @ a)


def interval_voting(
    values: np.ndarray, bounds: np.ndarray | float, top: int = 1
) -> list[np.ndarray]:
    """Adaptive voting: the point covered by most intervals ``[v - b, v + b]``.

    Returns up to ``top`` consensus sets (indices of the intervals covering each peak), best first;
    later peaks are searched among intervals not covering an earlier one.
    """
    v = np.asarray(values, dtype=float)
    b = np.broadcast_to(np.asarray(bounds, dtype=float), v.shape)
    remaining = np.arange(len(v))
    out: list[np.ndarray] = []
    for _ in range(top):
        if len(remaining) == 0:
            break
        lo, hi = v[remaining] - b[remaining], v[remaining] + b[remaining]
        ends = np.concatenate([lo, hi])
        kind = np.concatenate([np.ones(len(lo)), -np.ones(len(hi))])
        order = np.lexsort((-kind, ends))  # openings before closings at equal coordinates
        depth = np.cumsum(kind[order])
        k = int(np.argmax(depth))
        x = ends[order][k]
        members = remaining[(lo <= x) & (hi >= x)]
        out.append(members)
        remaining = np.setdiff1d(remaining, members, assume_unique=True)
    return out


def _consistency_graph(ds: np.ndarray, dd: np.ndarray, n: int, scale: float, bound2: float):
    """Adjacency of pairwise-consistent correspondences from condensed pair distances."""
    return consistency_adjacency(np.abs(dd - scale * ds) <= bound2, n)


def consistency_adjacency(ok: np.ndarray, n: int) -> np.ndarray:
    """Symmetric (n, n) adjacency from the condensed (pdist-order) consistency of every pair."""
    iu = np.triu_indices(n, 1)
    A = np.zeros((n, n), dtype=bool)
    A[iu[0][ok], iu[1][ok]] = True
    return A | A.T


def sample_tims(
    src: np.ndarray, dst: np.ndarray, members: np.ndarray, max_tims: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Translation-invariant measurements (a, b) of the clique ``members``: every pair, or
    ``max_tims`` random distinct pairs (drawn from ``seed``) when there are more."""
    k = len(members)
    if k * (k - 1) // 2 <= max_tims:
        pi, pj = np.triu_indices(k, 1)
    else:
        rng = np.random.default_rng(seed)
        pi = rng.integers(0, k, max_tims)
        pj = (pi + rng.integers(1, k, max_tims)) % k
    return src[members[pj]] - src[members[pi]], dst[members[pj]] - dst[members[pi]]


def clique_rotation(
    src: np.ndarray,
    dst: np.ndarray,
    members: np.ndarray,
    scale: float,
    bound2: float,
    estimate_scale: bool,
    max_tims: int,
    seed: int,
) -> tuple[float, np.ndarray]:
    """(scale, R) from the TIMs of a clique: their least-squares scale refines ``scale`` when it is
    estimated, then GNC-TLS rotation with the TIMs' residual bound ``bound2``."""
    a, b = sample_tims(src, dst, members, max_tims, seed)
    if estimate_scale:
        scale = float(np.sum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))) / float(
            np.sum(a * a)
        )
    rot = gnc(
        lambda w: weighted_horn_rotation(a, b, w),
        lambda R: np.linalg.norm(b - scale * a @ R.T, axis=1),
        len(a),
        bound2,
        loss="tls",
    )
    return scale, rot.estimate


def polish(
    src: np.ndarray,
    dst: np.ndarray,
    estimate: tuple[float, np.ndarray, np.ndarray],
    noise_bound: float,
    estimate_scale: bool,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """(s, R, t, inliers): the inliers of ``estimate`` = (s, R, t), then, given 3 or more, the
    least-squares transform on them and its own inliers."""
    scale, R, t = estimate
    residual = np.linalg.norm(dst - (scale * src @ R.T + t), axis=1)
    inliers = np.flatnonzero(residual <= noise_bound)
    if len(inliers) >= 3:
        scale, R, t = weighted_umeyama(src[inliers], dst[inliers], with_scale=estimate_scale)
        residual = np.linalg.norm(dst - (scale * src @ R.T + t), axis=1)
        inliers = np.flatnonzero(residual <= noise_bound)
    return scale, R, t, inliers


def as_correspondences(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``src[i] ↔ dst[i]`` as float arrays, both (N, 3) or a ValueError."""
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape != dst.shape:
        raise ValueError(f"src and dst must both be (N, 3), got {src.shape} and {dst.shape}")
    return src, dst


def _check_inputs(src: np.ndarray, dst: np.ndarray, noise_bound: float) -> None:
    if len(src) < 3:
        raise ValueError(f"registration needs at least 3 correspondences, got {len(src)}")
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise ValueError("correspondences contain non-finite coordinates")
    if not noise_bound > 0:
        raise ValueError(f"noise bound must be positive, got {noise_bound}")


def register(
    src: np.ndarray,
    dst: np.ndarray,
    noise_bound: float,
    *,
    estimate_scale: bool = False,
    scale_candidates: int = 5,
    max_tims: int = 5000,
    clique_time_limit: float = 10.0,
    seed: int = 0,
) -> RegistrationResult:
    """Robust similarity/rigid registration of correspondences ``src[i] ↔ dst[i]``.

    ``noise_bound`` bounds the inlier residual norm. Memory grows with N^2 (all pairs are
    tested), so keep N to a few thousand correspondences.
    """
    src, dst = as_correspondences(src, dst)
    _check_inputs(src, dst, noise_bound)
    n = len(src)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    ds, dd = pdist(src), pdist(dst)
    bound2 = 2.0 * noise_bound

    # 1-2: candidate scales, consistency graph, max clique
    if estimate_scale:
        usable = np.flatnonzero(ds > bound2)
        peaks = interval_voting(dd[usable] / ds[usable], bound2 / ds[usable], scale_candidates)
        scales = [float(np.median(dd[usable[p]] / ds[usable[p]])) for p in peaks] or [1.0]
    else:
        scales = [1.0]
    timings["pairs_scale"] = time.perf_counter() - t0
    best = None
    for s in scales:
        clique = max_clique(_consistency_graph(ds, dd, n, s, bound2), time_limit=clique_time_limit)
        if best is None or len(clique.members) > len(best[1].members):
            best = (s, clique)
    assert best is not None
    scale, clique = best
    members = clique.members
    timings["max_clique"] = time.perf_counter() - t0 - timings["pairs_scale"]
    if len(members) < 3:
        members = np.arange(n)  # no structure found: let GNC work on everything

    # 3: rotation by GNC-TLS on TIMs of the clique
    t1 = time.perf_counter()
    scale, R = clique_rotation(src, dst, members, scale, bound2, estimate_scale, max_tims, seed)
    timings["rotation"] = time.perf_counter() - t1

    # 4: translation by per-axis adaptive voting
    t2 = time.perf_counter()
    cand = dst[members] - scale * src[members] @ R.T
    t = np.array([cand[interval_voting(cand[:, ax], noise_bound)[0], ax].mean() for ax in range(3)])
    timings["translation"] = time.perf_counter() - t2

    # 5: polish on the inliers of the estimate
    scale, R, t, inliers = polish(src, dst, (scale, R, t), noise_bound, estimate_scale)
    timings["total"] = time.perf_counter() - t0
    return RegistrationResult(R, t, float(scale), inliers, members, clique.optimal, timings)
