"""Find a known object in a scene cloud, every instance of it, from FPFH correspondences that are
mostly wrong (TEASER++: Yang, Shi, Carlone, T-RO 2020; sequential instance removal).

Per hypothesis (:func:`estimate_pose`), with ``scene ≈ s R model + t`` and inlier noise
``||e|| <= beta``:

1. scale: TLS adaptive voting on the TRIMs ``||b_ij|| / ||a_ij||`` with bounds
   ``2 beta / ||a_ij||`` (the paper's unit-free cost, solved exactly), or s = 1;
2. pruning: pairs consistent with the scale form a graph whose maximum clique
   (:func:`chimera.gnc.max_clique`) keeps the inliers; fewer than ``min_clique`` members means
   no hypothesis (never a fall-back to every correspondence);
3. rotation: GNC-TLS (:func:`chimera.gnc.gnc`) on the clique's TIMs, bound ``2 beta / s``;
4. translation: TLS adaptive voting per axis, bound beta; Umeyama polish on the final inliers;
5. optionally a DRS optimality certificate (:mod:`chimera.gnc.certify`) on the clique's chain
   TIMs: ``certified`` means the global TLS optimum of that rotation problem is proven (to 0.1 %)
   and selects exactly the inlier TIMs the reported rotation selects.

:func:`locate` loops: match the model against the scene points not yet explained, estimate,
*verify* (fraction of model points landing on scene points: clique size alone cannot rank
hypotheses on symmetric objects), then accept and remove the explained scene points, or reject and
drop only the clique's scene points from matching, until ``max_instances`` or ``max_failures``
consecutive rejections.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from chimera.gnc.certify import certify_rotation
from chimera.gnc.core import gnc
from chimera.gnc.correspondences import match_features
from chimera.gnc.features import estimate_normals, fpfh, voxel_downsample
from chimera.gnc.max_clique import max_clique
from chimera.gnc.registration import weighted_horn_rotation, weighted_umeyama


def tls_voting(values: np.ndarray, bounds: np.ndarray | float, cbar2: float = 1.0):
    """Exact scalar TLS, ``argmin_x sum_i min((x - v_i)^2 / b_i^2, cbar2)``, by adaptive voting:
    between consecutive interval endpoints the consensus set is fixed and its optimum is the
    1/b^2-weighted mean. Returns (x, inlier mask |x - v_i| <= b_i)."""
    v = np.asarray(values, dtype=float)
    b = np.broadcast_to(np.asarray(bounds, dtype=float), v.shape)
    if len(v) == 0:
        raise ValueError("tls_voting needs at least one value")
    w = 1.0 / (b * b)
    ends = np.concatenate([v - b, v + b])
    sign = np.concatenate([np.ones(len(v)), -np.ones(len(v))])
    order = np.lexsort((-sign, ends))  # openings before closings at equal coordinates
    sg = sign[order]
    ww = np.tile(w, 2)[order] * sg
    vv = np.tile(v, 2)[order]
    sw, swx, swx2 = np.cumsum(ww), np.cumsum(ww * vv), np.cumsum(ww * vv * vv)
    count = np.cumsum(sg)
    ok = count > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = swx2 - swx * swx / sw + cbar2 * (len(v) - count)
    cost = np.where(ok, cost, np.inf)
    k = int(np.argmin(cost))
    x = float(swx[k] / sw[k])
    return x, np.abs(v - x) <= b * (1 + 1e-12)


@dataclass
class PoseEstimate:
    """``scene ≈ scale * rotation @ model + translation``; indices refer to the correspondences."""

    valid: bool
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    inliers: np.ndarray
    clique: np.ndarray
    clique_optimal: bool
    certified: bool = False
    suboptimality: float = float("nan")
    timings: dict[str, float] = field(default_factory=dict)


def _invalid(clique: np.ndarray, optimal: bool, timings: dict[str, float]) -> PoseEstimate:
    return PoseEstimate(
        False, np.eye(3), np.zeros(3), 1.0, np.zeros(0, int), clique, optimal, timings=timings
    )


def estimate_pose(
    src: np.ndarray,
    dst: np.ndarray,
    noise_bound: float,
    *,
    estimate_scale: bool = False,
    min_clique: int = 3,
    certify: bool = False,
    certify_max_tims: int = 100,
    max_tims: int = 5000,
    clique_time_limit: float = 10.0,
    seed: int = 0,
) -> PoseEstimate:
    """TEASER-style robust pose from correspondences ``src[i] ↔ dst[i]`` (see the module doc)."""
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"src and dst must both be (N, 3), got {src.shape} and {dst.shape}")
    if not noise_bound > 0:
        raise ValueError(f"noise bound must be positive, got {noise_bound}")
    n = len(src)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if n < max(min_clique, 3):
        return _invalid(np.zeros(0, int), True, timings)
    ds, dd = pdist(src), pdist(dst)
    bound2 = 2.0 * noise_bound
    scale = 1.0
    if estimate_scale:
        usable = ds > bound2
        if not usable.any():
            return _invalid(np.zeros(0, int), True, timings)
        scale, _ = tls_voting(dd[usable] / ds[usable], bound2 / ds[usable])
        ok = np.abs(dd - scale * ds) <= bound2 * np.maximum(scale, 1.0)
    else:
        ok = np.abs(dd - ds) <= bound2
    iu = np.triu_indices(n, 1)
    A = np.zeros((n, n), dtype=bool)
    A[iu[0][ok], iu[1][ok]] = True
    A |= A.T
    timings["graph"] = time.perf_counter() - t0
    clique = max_clique(A, time_limit=clique_time_limit)
    members = clique.members
    timings["max_clique"] = time.perf_counter() - t0 - timings["graph"]
    if len(members) < max(min_clique, 3):
        return _invalid(members, clique.optimal, timings)

    t1 = time.perf_counter()
    k = len(members)
    if k * (k - 1) // 2 <= max_tims:
        pi, pj = np.triu_indices(k, 1)
    else:
        rng = np.random.default_rng(seed)
        pi = rng.integers(0, k, max_tims)
        pj = (pi + rng.integers(1, k, max_tims)) % k
    a = src[members[pj]] - src[members[pi]]
    b = dst[members[pj]] - dst[members[pi]]
    if estimate_scale:  # LS scale on the clique's TIMs refines the voted one
        scale = float(np.sum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)) / np.sum(a * a))
    b = b / scale
    c_rot = bound2 / scale
    rot = gnc(
        lambda w: weighted_horn_rotation(a, b, w),
        lambda R: np.linalg.norm(b - a @ R.T, axis=1),
        len(a),
        c_rot,
        loss="tls",
    )
    R = rot.estimate
    timings["rotation"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    cand = dst[members] - scale * src[members] @ R.T
    t = np.array([tls_voting(cand[:, ax], noise_bound)[0] for ax in range(3)])
    residual = np.linalg.norm(dst - (scale * src @ R.T + t), axis=1)
    inliers = np.flatnonzero(residual <= noise_bound)
    if len(inliers) >= 3:
        scale, R, t = weighted_umeyama(src[inliers], dst[inliers], with_scale=estimate_scale)
        residual = np.linalg.norm(dst - (scale * src @ R.T + t), axis=1)
        inliers = np.flatnonzero(residual <= noise_bound)
    timings["translation"] = time.perf_counter() - t2

    certified, gap = False, float("nan")
    if certify:
        t3 = time.perf_counter()
        chain = members[np.unique(np.linspace(0, k - 1, min(k, certify_max_tims)).astype(int))]
        nxt = np.roll(chain, -1)
        ca = src[nxt] - src[chain]
        cb = (dst[nxt] - dst[chain]) / scale
        c_cert = bound2 / scale
        mask = np.linalg.norm(cb - ca @ R.T, axis=1) <= c_cert
        if mask.sum() >= 2:  # certify the exact TLS minimizer for R's inlier set
            R_c = weighted_horn_rotation(ca, cb, mask.astype(float))
            cert = certify_rotation(R_c, ca, cb, c_cert)
            same = np.array_equal(np.linalg.norm(cb - ca @ R_c.T, axis=1) <= c_cert, mask)
            certified, gap = cert.certified and same, cert.suboptimality
        timings["certify"] = time.perf_counter() - t3
    timings["total"] = time.perf_counter() - t0
    return PoseEstimate(
        True, R, t, float(scale), inliers, members, clique.optimal, certified, gap, timings
    )


@dataclass(frozen=True)
class DescribedCloud:
    """A cloud at the working voxel size with oriented normals and FPFH descriptors."""

    points: np.ndarray
    normals: np.ndarray
    features: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def describe(
    points: np.ndarray,
    voxel: float,
    *,
    normals: np.ndarray | None = None,
    viewpoint: np.ndarray | None = None,
    outward: bool = False,
    normal_radius: float = 2.0,
    feature_radius: float = 5.0,
) -> DescribedCloud:
    """Voxel-downsample, orient normals (given ones are averaged per voxel; otherwise PCA toward
    ``viewpoint`` or ``outward`` from the centroid) and compute FPFH; radii in voxels."""
    p, inverse = voxel_downsample(points, voxel)
    if normals is not None and len(p):
        nsum = np.zeros_like(p)
        np.add.at(nsum, inverse, np.asarray(normals, dtype=float))
        norm = np.linalg.norm(nsum, axis=1)
        good = norm > 1e-9
        pca, _ = estimate_normals(
            p, normal_radius * voxel, 30, viewpoint=viewpoint, outward=outward
        )
        # mesh normals fix the sign; PCA over the voxel neighbourhood gives the same smoothing
        # as a cloud without normals
        ref = np.where(good[:, None], nsum / np.maximum(norm, 1e-300)[:, None], pca)
        flip = np.einsum("ij,ij->i", pca, ref) < 0
        nr = np.where(flip[:, None], -pca, pca)
    else:
        nr, _ = estimate_normals(p, normal_radius * voxel, 30, viewpoint=viewpoint, outward=outward)
    return DescribedCloud(p, nr, fpfh(p, nr, feature_radius * voxel, 100))


@dataclass
class Instance:
    """One located object: ``scene ≈ scale * rotation @ model + translation``."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    inliers: int
    correspondences: int
    score: float  # fraction of model points on explained scene surface (verification fitness)
    certified: bool
    suboptimality: float
    clique: int

    def to_json(self) -> dict[str, object]:
        return {
            "R": self.rotation.tolist(),
            "t": self.translation.tolist(),
            "s": float(self.scale),
            "inliers": int(self.inliers),
            "correspondences": int(self.correspondences),
            "score": float(self.score),
            "certified": bool(self.certified),
            "suboptimality": float(self.suboptimality),
            "clique": int(self.clique),
        }


def fitness(
    model_points: np.ndarray, tree: cKDTree | None, threshold: float, pose: PoseEstimate
) -> float:
    """Fraction of transformed model points within ``threshold`` of a scene point."""
    if tree is None or len(model_points) == 0:
        return 0.0
    placed = pose.scale * model_points @ pose.rotation.T + pose.translation
    d, _ = tree.query(placed, k=1, distance_upper_bound=threshold)
    return float(np.mean(np.isfinite(d)))


def locate(
    model: DescribedCloud,
    scene: DescribedCloud,
    voxel: float,
    noise_bound: float,
    *,
    max_instances: int = 1,
    estimate_scale: bool = False,
    mutual: bool = True,
    top_k: int = 1,
    max_correspondences: int = 1000,
    min_clique: int = 10,
    min_fitness: float = 0.5,
    max_failures: int = 3,
    certify: bool = False,
    clique_time_limit: float = 10.0,
) -> list[Instance]:
    """Every verified instance of ``model`` in ``scene``, best first (see the module doc)."""
    alive = np.ones(len(scene), dtype=bool)  # not yet explained by an accepted instance
    matchable = np.ones(len(scene), dtype=bool)
    found: list[Instance] = []
    centres: list[np.ndarray] = []
    radius = float(np.max(np.linalg.norm(model.points - model.points.mean(0), axis=1), initial=0))
    failures = 0
    while len(found) < max_instances and failures < max_failures:
        cand = np.flatnonzero(alive & matchable)
        if len(cand) < min_clique:
            break
        pairs = match_features(
            model.features,
            scene.features[cand],
            mutual=mutual,
            k=top_k,
            max_correspondences=max_correspondences,
        )
        if len(pairs) < min_clique:
            break
        si = cand[pairs[:, 1]]
        est = estimate_pose(
            model.points[pairs[:, 0]],
            scene.points[si],
            noise_bound,
            estimate_scale=estimate_scale,
            min_clique=min_clique,
            certify=certify,
            clique_time_limit=clique_time_limit,
        )
        if not est.valid:
            break  # no consistent structure left among the remaining matches
        live = scene.points[alive]
        tree = cKDTree(live) if len(live) else None
        score = fitness(model.points, tree, 1.5 * voxel, est)
        centre = est.scale * model.points.mean(0) @ est.rotation.T + est.translation
        duplicate = any(np.linalg.norm(centre - c) < 0.5 * radius for c in centres)
        if score >= min_fitness and len(est.inliers) >= min_clique and not duplicate:
            found.append(
                Instance(
                    est.rotation,
                    est.translation,
                    est.scale,
                    len(est.inliers),
                    len(pairs),
                    score,
                    est.certified,
                    est.suboptimality,
                    len(est.clique),
                )
            )
            centres.append(centre)
            placed = est.scale * model.points @ est.rotation.T + est.translation
            d, _ = cKDTree(placed).query(scene.points, k=1, distance_upper_bound=2 * voxel)
            alive &= ~np.isfinite(d)
            failures = 0
        else:
            matchable[si[est.clique]] = False
            failures += 1
    return found
