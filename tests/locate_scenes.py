"""Procedural test objects and cluttered scenes with exact poses (for the locate/objects tests)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: an asymmetric object: base slab, an off-centre tower and a side arm (centre, size), metres
PARTS = (
    ((0.0, 0.0, 0.03), (0.20, 0.12, 0.06)),
    ((0.06, 0.03, 0.12), (0.05, 0.05, 0.12)),
    ((-0.07, -0.04, 0.075), (0.04, 0.03, 0.03)),
)


def box_surface(center, size, spacing: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Random points on an axis-aligned box's six faces (density 1/spacing^2) with normals."""
    c, s = np.asarray(center, float), np.asarray(size, float)
    pts, nrm = [], []
    for ax in range(3):
        u, w = [a for a in range(3) if a != ax]
        area = s[u] * s[w]
        for sign in (-1.0, 1.0):
            n = max(int(area / spacing**2), 4)
            p = np.empty((n, 3))
            p[:, u] = rng.uniform(-s[u] / 2, s[u] / 2, n)
            p[:, w] = rng.uniform(-s[w] / 2, s[w] / 2, n)
            p[:, ax] = sign * s[ax] / 2
            nn = np.zeros((n, 3))
            nn[:, ax] = sign
            pts.append(p + c)
            nrm.append(nn)
    return np.concatenate(pts), np.concatenate(nrm)


def inside(p: np.ndarray, center, size, eps: float = 1e-9) -> np.ndarray:
    return np.all(np.abs(p - np.asarray(center)) < np.asarray(size) / 2 - eps, axis=1)


def compound_object(spacing: float, rng, parts=PARTS) -> tuple[np.ndarray, np.ndarray]:
    """Surface samples of the union of boxes (points inside another part removed)."""
    pts, nrm = [], []
    for k, (c, s) in enumerate(parts):
        p, n = box_surface(c, s, spacing, rng)
        keep = np.ones(len(p), bool)
        for j, (c2, s2) in enumerate(parts):
            if j != k:
                keep &= ~inside(p, c2, s2)
        pts.append(p[keep])
        nrm.append(n[keep])
    return np.concatenate(pts), np.concatenate(nrm)


def cluttered_scene(model_pts, model_nrm, poses, spacing, noise, rng, n_clutter=8, floor=True):
    """The model placed at each (R, t) plus random boxes and a floor, with Gaussian noise."""
    pts, nrm = [], []
    for R, t in poses:
        pts.append(model_pts @ R.T + t)
        nrm.append(model_nrm @ R.T)
    for _ in range(n_clutter):
        size = rng.uniform(0.03, 0.15, 3)
        c = np.array([*rng.uniform(-0.8, 0.8, 2), size[2] / 2])
        p, n = box_surface(np.zeros(3), size, spacing, rng)
        R = Rotation.from_euler("z", rng.uniform(0, 360), degrees=True).as_matrix()
        pts.append(p @ R.T + c)
        nrm.append(n @ R.T)
    if floor:
        n = int(1.0 / spacing**2)
        p = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)])
        pts.append(p)
        nrm.append(np.tile([0.0, 0.0, 1.0], (n, 1)))
    P = np.concatenate(pts)
    return P + rng.normal(0, noise, P.shape), np.concatenate(nrm)


def random_poses(k: int, rng, spread: float = 0.6):
    """k upright-ish poses on the floor, at least 0.35 m apart."""
    out: list[tuple[np.ndarray, np.ndarray]] = []
    while len(out) < k:
        t = np.array([*rng.uniform(-spread, spread, 2), 0.0])
        if all(np.linalg.norm(t - u) > 0.35 for _, u in out):
            R = Rotation.from_euler("z", rng.uniform(0, 360), degrees=True).as_matrix()
            out.append((R, t))
    return out
