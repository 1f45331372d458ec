"""Analytic scenes rendered by exact ray casting, for TSDF / label-fusion tests (plain numpy).

Independent of the integrator: depth is the z-depth of the first ray-surface intersection.
"""

from __future__ import annotations

import numpy as np

W, H = 160, 120
K = np.array([[120.0, 0.0, 79.5], [0.0, 120.0, 59.5], [0.0, 0.0, 1.0]])


def camera_rays(K: np.ndarray = K, w: int = W, h: int = H) -> np.ndarray:
    """(H, W, 3) z = 1 pinhole rays, computed independently of the library."""
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    return np.dstack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((h, w))])


def look_at(
    eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0, 0, 1.0])
) -> np.ndarray:
    """T_world_cam of a camera at ``eye`` whose optical axis (z) points at ``target``."""
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([r, d, f])
    T[:3, 3] = eye
    return T


def _world_rays(T: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return T[:3, 3], rays.reshape(-1, 3) @ T[:3, :3].T


def render_sphere(T, center, radius, rays=None) -> np.ndarray:
    """z-depth (H, W) of a sphere, 0 where missed."""
    rays = camera_rays() if rays is None else rays
    o, d = _world_rays(T, rays)
    oc = o - center
    a = (d * d).sum(1)
    b = 2 * d @ oc
    c = oc @ oc - radius**2
    disc = b * b - 4 * a * c
    t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    return t.reshape(rays.shape[:2])


def render_box_inside(T, lo, hi, rays=None) -> tuple[np.ndarray, np.ndarray]:
    """z-depth and face index (0..5: -x,+x,-y,+y,-z,+z) seen from inside an axis-aligned box."""
    rays = camera_rays() if rays is None else rays
    o, d = _world_rays(T, rays)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf))
    axis = np.argmin(t_hi, axis=1)
    t = t_hi[np.arange(len(d)), axis]
    face = 2 * axis + (d[np.arange(len(d)), axis] > 0)
    return t.reshape(rays.shape[:2]), face.reshape(rays.shape[:2])


def render_plane(T, point, normal, rays=None) -> np.ndarray:
    """z-depth of the plane through ``point`` with ``normal`` (0 where behind the camera)."""
    rays = camera_rays() if rays is None else rays
    o, d = _world_rays(T, rays)
    with np.errstate(divide="ignore"):
        t = ((point - o) @ normal) / (d @ normal)
    return np.where(t > 0, t, 0.0).reshape(rays.shape[:2])


def box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance of points inside a box to its nearest face."""
    return np.minimum(p - lo, hi - p).min(axis=1)


# --- Segmentation failures and camera impairments (until `chimera synth` writes its own) ---------


def corrupt_labels(
    labels: list[np.ndarray], label_ids: np.ndarray, seed: int, segment: int = 8,
    shift_px: int = 4, bleed_px: int = 6, blobs: int = 5, confuse_prob: float = 0.3,
) -> list[np.ndarray]:  # fmt: skip
    """Labels failing the way 2D segmenters do, consistently over ``segment`` frames.

    Per segment: every outline shifted by up to ``shift_px``, one class bleeding ``bleed_px``
    into its neighbours, up to ``blobs`` ellipses of a wrong class (fixed in the image for the
    segment), and with ``confuse_prob`` one whole class read as another.
    """
    import cv2

    rng = np.random.default_rng(seed)
    ids = np.asarray([i for i in label_ids if i != 0], np.uint8)
    out = []
    h, w = labels[0].shape
    for k, lab in enumerate(labels):
        if k % segment == 0:
            dx, dy = rng.integers(-shift_px, shift_px + 1, 2)
            bleed = rng.choice(ids)
            ell = [
                (
                    (int(rng.integers(0, w)), int(rng.integers(0, h))),
                    (int(rng.integers(15, 70)), int(rng.integers(15, 50))),
                    float(rng.uniform(0, 180)),
                    int(rng.choice(ids)),
                )
                for _ in range(int(rng.integers(0, blobs + 1)))
            ]
            confuse = (rng.choice(ids), rng.choice(ids)) if rng.random() < confuse_prob else None
        m = np.roll(lab, (int(dy), int(dx)), axis=(0, 1))
        grown = cv2.dilate((m == bleed).astype(np.uint8), np.ones((2 * bleed_px + 1,) * 2))
        m = np.where((grown > 0) & (m != 0), bleed, m).astype(np.uint8)
        for centre, axes, angle, cls in ell:
            mask = np.zeros((h, w), np.uint8)
            cv2.ellipse(mask, centre, axes, angle, 0, 360, 1, -1)
            m[(mask > 0) & (m != 0)] = cls
        if confuse is not None:
            m[lab == confuse[0]] = confuse[1]
        out.append(m)
    return out


def label_miou(predicted: list[np.ndarray], truth: list[np.ndarray]) -> float:
    """Dataset-level 2D mIoU (intersections and unions summed over frames), void not scored."""
    inter: dict[int, int] = {}
    union: dict[int, int] = {}
    for p, t in zip(predicted, truth, strict=True):
        scored = t != 0
        for c in np.union1d(np.unique(p[scored]), np.unique(t[scored])):
            if c == 0:
                continue
            a, b = (p == c) & scored, (t == c) & scored
            inter[c] = inter.get(c, 0) + int(np.sum(a & b))
            union[c] = union.get(c, 0) + int(np.sum(a | b))
    return float(np.mean([inter[c] / union[c] for c in union if union[c] > 0]))


def impair_pair(
    left: np.ndarray, right: np.ndarray, rng: np.random.Generator,
    gain: tuple[float, float] = (0.6, 1.5), offset: float = 20.0, blur_sigma: float = 1.0,
    shot: float = 0.5, read: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """A stereo pair as two real cameras see it: each with its own gain and offset, blur, and
    shot (variance ``shot * signal``) plus read noise; uint8 out."""
    import cv2

    out = []
    for img in (left, right):
        x = img.astype(np.float32) * rng.uniform(*gain) + rng.uniform(-offset, offset)
        if blur_sigma > 0:
            x = cv2.GaussianBlur(x, (0, 0), blur_sigma)
        x = np.clip(x, 0, 255)
        x = x + rng.normal(size=x.shape) * np.sqrt(shot * x + read**2)
        out.append(np.clip(np.rint(x), 0, 255).astype(np.uint8))
    return out[0], out[1]
