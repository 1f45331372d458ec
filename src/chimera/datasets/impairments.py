"""Real-sensor impairments of a synthetic dataset: every knob of a camera, IMU and segmenter
that makes real data harder than the renderer's clean output.

``ImpairmentConfig()`` (preset ``none``) reproduces the clean synthesizer bit for bit; the
``difficult`` preset turns on per-camera auto-exposure drift and jumps, vignetting, motion blur,
shot and read noise, textureless patches and 2D segmentation failures (2D mIoU ≈ 0.74 on a room).
``difficult-miscalibrated`` adds a calibration error and an IMU-noise mismatch. Pixel sizes are
given for 752-pixel-wide images and scale with the image.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from numba import njit, prange
from pydantic import Field, ValidationError

from chimera.config import Section, format_validation_error, load_yaml
from chimera.core.geometry import so3_exp
from chimera.datasets.camera_model import CameraModel, ImuModel
from chimera.datasets.scene import Scene
from chimera.datasets.texture import mix64
from chimera.errors import ConfigError

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_LOW16 = np.uint64(0xFFFF)
_REFERENCE_WIDTH = 752.0


class ExposureImpairment(Section):
    """Auto-exposure: each camera's log-gain is a mean-reverting random walk with jumps."""

    drift_sigma: float = Field(0.0, ge=0, description="log-gain random walk [1/sqrt(s)]")
    reversion_s: float = Field(6.0, gt=0, description="time constant pulling the gain back to 1")
    jump_rate_hz: float = Field(0.0, ge=0, description="mean exposure jumps per second, per camera")
    jump_sigma: float = Field(0.0, ge=0, description="log-gain std of one jump")
    right_offset: float = Field(0.0, description="constant log-gain of cam1 relative to cam0")
    max_log_gain: float = Field(1.0, gt=0, description="log-gain clamp (AE limits)")


class CalibrationImpairment(Section):
    """The written sensor.yaml differs from the rendering's true rig by these amounts."""

    focal_rel: float = Field(0.0, ge=-0.2, le=0.2, description="written f = true f x (1 + this)")
    principal_point_px: tuple[float, float] = Field((0.0, 0.0), description="added to cx, cy")
    baseline_rel: float = Field(0.0, ge=-0.5, le=0.5, description="written baseline scale - 1")
    extrinsic_rotation_deg: float = Field(0.0, ge=0, le=10, description="cam1 rotation error")
    rotation_axis: tuple[float, float, float] = Field(
        (0.3, 1.0, 0.2), description="axis of the cam1 rotation error, in cam1's frame"
    )


class LabelImpairment(Section):
    """2D segmentation failures written to semantic0 (clean labels go to semantic0_clean)."""

    boundary_shift_px: int = Field(0, ge=0, description="max per-frame shift of the label map")
    dilate_px: int = Field(0, ge=0, description="one random class per frame grows by this")
    blob_rate: float = Field(0.0, ge=0, description="new wrong-class blobs per frame (mean)")
    blob_radius_px: tuple[float, float] = Field((15.0, 60.0), description="blob radius range")
    blob_lifetime_frames: int = Field(8, ge=1, description="frames a blob persists")
    region_confusion_prob: float = Field(
        0.0, ge=0, le=1, description="chance per frame that a whole region takes a wrong class"
    )


class ImpairmentConfig(Section):
    """All impairment knobs; the defaults are the clean synthesizer."""

    exposure: ExposureImpairment = Field(default_factory=ExposureImpairment)
    vignetting: float = Field(0.0, ge=0, lt=1, description="brightness loss at the corners")
    exposure_time_s: float = Field(0.0, ge=0, le=0.05, description="motion blur window, 0 = off")
    read_noise_sigma: float = Field(1.5, ge=0, description="read noise [grey levels]")
    shot_noise_gain: float = Field(0.0, ge=0, description="shot noise variance per grey level")
    textureless_fraction: float = Field(0.0, ge=0, le=1, description="object faces left flat")
    calibration: CalibrationImpairment = Field(default_factory=CalibrationImpairment)
    imu_noise_scale: float = Field(1.0, gt=0, description="simulated IMU noise / written noise")
    labels: LabelImpairment = Field(default_factory=LabelImpairment)

    @property
    def images_clean(self) -> bool:
        """True when the renderer's clean path (Gaussian noise only) produces the images."""
        e = self.exposure
        return (
            e.drift_sigma == 0
            and e.jump_rate_hz == 0
            and e.right_offset == 0
            and self.vignetting == 0
            and self.exposure_time_s == 0
            and self.shot_noise_gain == 0
        )

    @property
    def labels_clean(self) -> bool:
        lab = self.labels
        return (
            lab.boundary_shift_px == 0
            and lab.dilate_px == 0
            and lab.blob_rate == 0
            and lab.region_confusion_prob == 0
        )


def _difficult() -> ImpairmentConfig:
    return ImpairmentConfig(
        exposure=ExposureImpairment(
            drift_sigma=0.08, jump_rate_hz=0.15, jump_sigma=0.35, right_offset=-0.25
        ),
        vignetting=0.35,
        exposure_time_s=0.008,
        read_noise_sigma=2.0,
        shot_noise_gain=0.12,
        textureless_fraction=0.1,
        labels=LabelImpairment(
            boundary_shift_px=3,
            dilate_px=4,
            blob_rate=0.5,
            blob_radius_px=(15.0, 60.0),
            blob_lifetime_frames=8,
            region_confusion_prob=0.1,
        ),
    )


def _miscalibrated() -> ImpairmentConfig:
    cfg = _difficult()
    cfg.calibration = CalibrationImpairment(
        focal_rel=0.005,
        principal_point_px=(1.5, -1.0),
        baseline_rel=0.01,
        extrinsic_rotation_deg=0.1,
    )
    cfg.imu_noise_scale = 2.0
    return cfg


PRESETS = {
    "none": ImpairmentConfig,
    "difficult": _difficult,
    "difficult-miscalibrated": _miscalibrated,
}


def load_impairments(preset: str = "none", path: str | Path | None = None) -> ImpairmentConfig:
    """A preset, or a YAML file of knobs (missing knobs keep their clean defaults).

    A dataset's ``impairments.yaml`` works too: its ``knobs`` section is what was applied.
    """
    if path is not None:
        data = load_yaml(path)
        if isinstance(data.get("knobs"), dict) and "calibration_truth" in data:
            data = data["knobs"]
        try:
            return ImpairmentConfig.model_validate(data)
        except ValidationError as e:
            raise ConfigError(format_validation_error(e, str(path))) from None
    if preset not in PRESETS:
        raise ConfigError(
            f"unknown impairment preset {preset!r}; choose one of: {', '.join(PRESETS)}"
        )
    return PRESETS[preset]()


# ---------------------------------------------------------------------------------------------
# Scene and calibration


def flatten_textures(scene: Scene, fraction: float, seed: int) -> Scene:
    """A ``fraction`` of the object faces (never walls, floor, ceiling) lose their texture."""
    if fraction <= 0 or scene.n_boxes == 0:
        return scene
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x464C4154]))
    surface = scene.face_surface.copy()
    faces = np.arange(6, len(scene.face_label))
    flat = faces[rng.random(len(faces)) < fraction]
    surface[flat, 1] = 0.0
    return dataclasses.replace(scene, face_surface=surface)


def written_rig(
    cam0: CameraModel, cam1: CameraModel, cal: CalibrationImpairment
) -> tuple[CameraModel, CameraModel]:
    """The calibration written to sensor.yaml: the true rig with ``cal``'s errors applied."""

    def intrinsics(cam: CameraModel) -> tuple[float, float, float, float]:
        fx, fy, cx, cy = cam.intrinsics
        s = 1.0 + cal.focal_rel
        return (fx * s, fy * s, cx + cal.principal_point_px[0], cy + cal.principal_point_px[1])

    T1 = np.array(cam1.T_BS, dtype=float)
    p0 = cam0.T_BS[:3, 3]
    T1[:3, 3] = p0 + (1.0 + cal.baseline_rel) * (T1[:3, 3] - p0)
    axis = np.asarray(cal.rotation_axis, dtype=float)
    axis = axis / max(np.linalg.norm(axis), 1e-12)
    T1[:3, :3] = T1[:3, :3] @ so3_exp(axis * math.radians(cal.extrinsic_rotation_deg))
    T1.setflags(write=False)
    return (
        dataclasses.replace(cam0, intrinsics=intrinsics(cam0)),
        dataclasses.replace(cam1, intrinsics=intrinsics(cam1), T_BS=T1),
    )


def simulated_imu_model(written: ImuModel, scale: float) -> ImuModel:
    """The IMU the simulation draws noise from: the written densities times ``scale``."""
    return dataclasses.replace(
        written,
        gyro_noise_density=written.gyro_noise_density * scale,
        gyro_random_walk=written.gyro_random_walk * scale,
        acc_noise_density=written.acc_noise_density * scale,
        acc_random_walk=written.acc_random_walk * scale,
    )


# ---------------------------------------------------------------------------------------------
# Camera impairments


def exposure_gains(cfg: ExposureImpairment, times: np.ndarray, seed: int) -> np.ndarray:
    """(N, 2) gains of cam0 and cam1 at frame times: independent AE processes per camera."""
    t = np.asarray(times, dtype=float)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x45585053]))
    log_gain = np.zeros((len(t), 2))
    dt = np.diff(t, prepend=t[0])
    x = np.zeros(2)
    decay = np.exp(-dt / cfg.reversion_s)
    for k in range(len(t)):
        x = x * decay[k] + cfg.drift_sigma * math.sqrt(dt[k]) * rng.standard_normal(2)
        jumps = rng.random(2) < cfg.jump_rate_hz * dt[k]
        x = x + jumps * cfg.jump_sigma * rng.standard_normal(2)
        x = np.clip(x, -cfg.max_log_gain, cfg.max_log_gain)
        log_gain[k] = x
    log_gain[:, 1] += cfg.right_offset
    return np.exp(log_gain)


def vignetting_map(camera: CameraModel, strength: float) -> np.ndarray:
    """(H, W) brightness factor 1 - strength (r / r_corner)^2 about the principal point."""
    _, _, cx, cy = camera.intrinsics
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    r2 = (u - cx) ** 2 + (v - cy) ** 2
    corner = max(
        (x - cx) ** 2 + (y - cy) ** 2 for x in (0, camera.width - 1) for y in (0, camera.height - 1)
    )
    return (1.0 - strength * r2 / corner).astype(np.float32)


def exposure_flow(
    depth: np.ndarray,
    rays: np.ndarray,
    camera: CameraModel,
    T_wc: np.ndarray,
    T_wc_end: np.ndarray,
    stride: int = 1,
) -> np.ndarray:
    """(H, W, 2) pixel motion of the surface seen by each pixel from pose ``T_wc`` to
    ``T_wc_end`` (raw distorted pixels); zero where nothing is hit.

    ``stride`` > 1 projects every stride-th pixel and interpolates: the flow is smooth except
    at depth edges, and blur there is approximate anyway.
    """
    import cv2

    d = depth[::stride, ::stride]
    r = rays[::stride, ::stride]
    P = np.concatenate([r * d[..., None], d[..., None]], axis=-1).reshape(-1, 3)
    T = np.linalg.inv(T_wc_end) @ T_wc
    Q = P @ T[:3, :3].T + T[:3, 3]
    h, w = d.shape
    u, v = np.meshgrid(np.arange(w, dtype=float) * stride, np.arange(h, dtype=float) * stride)
    flow = np.zeros((h * w, 2))
    ok = (d.reshape(-1) > 0) & (Q[:, 2] > 0.05)
    flow[ok] = camera.project(Q[ok]) - np.stack([u.reshape(-1), v.reshape(-1)], axis=1)[ok]
    flow = flow.reshape(h, w, 2)
    if stride == 1:
        return flow
    full = cv2.resize(
        flow.astype(np.float32), (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_LINEAR
    )
    return full.astype(float)


def motion_blur(radiance: np.ndarray, flow: np.ndarray, max_samples: int = 17) -> np.ndarray:
    """Average the image along each pixel's motion over the exposure, ``flow`` being the
    displacement from the start to the end of the exposure (centred on the frame time)."""
    import cv2

    length = float(np.abs(flow).max()) if flow.size else 0.0
    if length < 0.25:
        return radiance
    n = int(min(max_samples, max(3, math.ceil(length) + 1)))
    h, w = radiance.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    fx, fy = flow[..., 0].astype(np.float32), flow[..., 1].astype(np.float32)
    acc = np.zeros_like(radiance, dtype=np.float32)
    for s in np.linspace(-0.5, 0.5, n, dtype=np.float32):
        acc += cv2.remap(
            radiance, u - s * fx, v - s * fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )
    return acc / n


@njit(parallel=True, cache=True, nogil=True)
def sensor_expose(radiance, scale, read_sigma, shot_gain, seed, gray):
    """gray = quantize(s + n), s = radiance x scale (gain x vignetting), n ~ N(0, read² + k·s):
    hashed near-Gaussian noise (Irwin-Hall of four uniforms), a pure function of (seed, pixel)."""
    h, w = radiance.shape
    key = mix64(seed ^ _GOLDEN)
    for r in prange(h):
        for c in range(w):
            s = radiance[r, c] * scale[r, c]
            sigma = math.sqrt(read_sigma * read_sigma + shot_gain * max(s, 0.0))
            x = mix64(key + np.uint64(r * w + c) * _GOLDEN)
            u = (
                float(x & _LOW16)
                + float((x >> np.uint64(16)) & _LOW16)
                + float((x >> np.uint64(32)) & _LOW16)
                + float(x >> np.uint64(48))
            )
            v = s + sigma * (u / 65536.0 - 2.0) * 1.7320508075688772
            gray[r, c] = np.uint8(min(max(math.floor(v + 0.5), 0.0), 255.0))


# ---------------------------------------------------------------------------------------------
# 2D segmentation failures

# Classes a segmenter plausibly swaps (whole-region confusions).
_CONFUSABLE = {1: 3, 2: 3, 3: 10, 4: 7, 5: 4, 6: 7, 7: 6, 8: 9, 9: 8, 10: 3}


class LabelCorruptor:
    """Corrupts a sequence of label images the way 2D networks fail; blobs persist a while."""

    def __init__(self, cfg: LabelImpairment, image_width: int, class_ids: np.ndarray, seed: int):
        self.cfg = cfg
        self.px = image_width / _REFERENCE_WIDTH
        self.classes = np.asarray(class_ids, dtype=np.uint8)
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4C41424C]))
        self.blobs: list[tuple[float, float, float, float, float, int, int]] = []

    def __call__(self, labels: np.ndarray) -> np.ndarray:
        import cv2

        cfg, rng = self.cfg, self.rng
        out = labels.copy()
        h, w = out.shape
        shift = round(cfg.boundary_shift_px * self.px)
        if shift > 0:
            dx, dy = (int(v) for v in rng.integers(-shift, shift + 1, 2))
            out = _shift(out, dx, dy)
        grow = round(cfg.dilate_px * self.px)
        present = np.unique(labels)
        present = present[present > 0]
        if grow > 0 and len(present):
            c = int(rng.choice(present))
            mask = cv2.dilate((out == c).astype(np.uint8), np.ones((2 * grow + 1,) * 2, np.uint8))
            out[mask > 0] = c
        if cfg.region_confusion_prob > 0 and rng.random() < cfg.region_confusion_prob:
            out = self._confuse_region(out, labels, rng)
        for _ in range(int(rng.poisson(cfg.blob_rate))):
            r = rng.uniform(*cfg.blob_radius_px) * self.px
            self.blobs.append(
                (
                    rng.uniform(0, w),
                    rng.uniform(0, h),
                    r,
                    r * rng.uniform(0.4, 1.0),
                    rng.uniform(0, 180),
                    int(rng.choice(present if len(present) else self.classes)),
                    cfg.blob_lifetime_frames,
                )
            )
        alive = []
        for x, y, a, b, ang, c, life in self.blobs:
            cv2.ellipse(out, ((x, y), (2 * a, 2 * b), ang), int(c), -1)
            if life > 1:
                # Drift a little from frame to frame, as a network's error follows the content.
                x, y = x + rng.normal(0, 2 * self.px), y + rng.normal(0, 2 * self.px)
                alive.append((x, y, a, b, ang, c, life - 1))
        self.blobs = alive
        out[labels == 0] = 0
        return out

    def _confuse_region(self, out: np.ndarray, clean: np.ndarray, rng) -> np.ndarray:
        import cv2

        present = [c for c in np.unique(clean).tolist() if c in _CONFUSABLE]
        if not present:
            return out
        c = int(rng.choice(present))
        n, comp, stats, _ = cv2.connectedComponentsWithStats(
            (clean == c).astype(np.uint8), connectivity=4
        )
        if n < 2:
            return out
        big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        out[comp == big] = _CONFUSABLE[c]
        return out


def _shift(labels: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """Shift the label map by (dx, dy) pixels, repeating the edge rows and columns."""
    h, w = labels.shape
    ys = np.clip(np.arange(h) - dy, 0, h - 1)
    xs = np.clip(np.arange(w) - dx, 0, w - 1)
    return labels[np.ix_(ys, xs)]


class LabelQuality:
    """Confusion matrix of corrupted against clean labels, accumulated over frames."""

    def __init__(self, n_classes: int):
        self.k = n_classes
        self.counts = np.zeros((n_classes, n_classes), dtype=np.int64)

    def add(self, clean: np.ndarray, noisy: np.ndarray) -> None:
        idx = clean.astype(np.int64).ravel() * self.k + noisy.astype(np.int64).ravel()
        self.counts += np.bincount(idx, minlength=self.k * self.k).reshape(self.k, self.k)

    def report(self, names: dict[int, str]) -> dict:
        """mIoU over the non-void classes present in the clean labels (standard practice)."""
        c = self.counts
        tp = np.diag(c).astype(float)
        union = c.sum(axis=0) + c.sum(axis=1) - tp
        ids = [i for i in range(1, self.k) if c[i].sum() > 0]
        iou = {names.get(i, str(i)): float(tp[i] / union[i]) for i in ids}
        valid = c[1:, :].sum()
        return {
            "miou_2d": float(np.mean(list(iou.values()))) if iou else 1.0,
            "pixel_accuracy": float(tp[1:].sum() / valid) if valid else 1.0,
            "per_class_iou": iou,
            "pixels": int(valid),
            "reference": "mav0/semantic0_clean",
        }
