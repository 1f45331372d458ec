"""Generate a complete synthetic (or semi-real) EuRoC-format visual-inertial dataset.

Synthetic: scene, motion, IMU and ground truth all from a seed. Semi-real: real EuRoC IMU rows
and ground truth, with the cameras rendered along the recorded motion. Either can be impaired
(:mod:`chimera.datasets.impairments`).

The dataset is assembled in a hidden staging folder beside ``out_dir`` and moved into place
only when complete, so an interrupted run never leaves a half-written dataset that looks valid.
"""

from __future__ import annotations

import os
import shutil
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from chimera import __version__
from chimera.core.geometry import matrix_to_quat_wxyz
from chimera.datasets import euroc_writer as ew
from chimera.datasets.camera_model import EUROC_CAM0, EUROC_CAM1, EUROC_IMU, CameraModel
from chimera.datasets.impairments import (
    ImpairmentConfig,
    LabelCorruptor,
    LabelQuality,
    exposure_flow,
    exposure_gains,
    flatten_textures,
    motion_blur,
    sensor_expose,
    simulated_imu_model,
    vignetting_map,
    written_rig,
)
from chimera.datasets.imu import simulate_imu
from chimera.datasets.recorded import RecordedMotion, covered_imu_span, read_recorded_imu
from chimera.datasets.renderer import ray_table, render, render_raw
from chimera.datasets.scene import LABELS, SCENES, Scene, make_scene, scene_around_path
from chimera.datasets.trajectory import make_trajectory
from chimera.errors import ConfigError, DataError
from chimera.io.atomic import atomic_write_json, atomic_write_text

#: First timestamp of every synthetic dataset (2017-07-14T02:40:00Z, in EuRoC's epoch range).
BASE_STAMP_NS = 1_500_000_000_000_000_000
INFO_NAME = "chimera_synth.json"
IMPAIRMENTS_NAME = "impairments.yaml"
EXPOSURE_NAME = "impairments_exposure.csv"
QUALITY_NAME = "semantics/labels_2d_quality.json"
CLEAN_LABELS = "semantic0_clean"  # uncorrupted labels beside semantic0 when labels are impaired
NOISE_SIGMA = 1.5  # grey levels: sensor noise of the synthetic camera


@dataclass(frozen=True)
class GenerationReport:
    """What :func:`generate` wrote and how long it took (render time is wall clock)."""

    path: Path
    frames: int
    imu_samples: int
    gt_points: int
    seconds: float


def generate(
    out_dir: str | Path,
    scene: str = "room",
    duration: float | None = 30.0,
    seed: int = 0,
    *,
    scale: float = 1.0,
    overwrite: bool = False,
    on_frame: Callable[[int, int], None] | None = None,
    impairments: ImpairmentConfig | None = None,
    motion_from: str | Path | None = None,
    imu_from: str | Path | None = None,
) -> GenerationReport:
    """Write a synthetic EuRoC dataset to ``out_dir`` and return a report.

    ``scale`` shrinks the images (0.25 gives 188x120, for fast tests); the calibration files
    describe the scaled cameras. ``on_frame(done, total)`` is called after each stereo frame.
    With ``motion_from`` (17-column EuRoC ground truth) and ``imu_from`` (EuRoC imu0/data.csv)
    the sequence is semi-real: real IMU rows and real motion, rendered cameras (``duration``
    None = the whole overlap). ``impairments`` (default: none) degrade images, labels,
    calibration and simulated IMU; what was applied goes to ``impairments.yaml``.
    """
    started = time.perf_counter()
    if scene not in SCENES:
        raise ConfigError(f"unknown scene {scene!r}; choose one of: {', '.join(SCENES)}")
    semi_real = motion_from is not None or imu_from is not None
    if semi_real and (motion_from is None or imu_from is None):
        raise ConfigError("--motion-from and --imu-from go together (semi-real sequence)")
    if duration is None and not semi_real:
        duration = 30.0
    if duration is not None and not 0.1 <= duration <= 3600.0:
        raise ConfigError(f"duration must be between 0.1 and 3600 s, got {duration}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    if not 0.05 <= scale <= 1.0:
        raise ConfigError(f"image scale must be in [0.05, 1], got {scale}")
    cfg = impairments if impairments is not None else ImpairmentConfig()
    out = Path(out_dir)
    _check_target(out, overwrite)
    cam0, cam1 = _rig(scale)
    frame_every = round(EUROC_IMU.rate_hz / cam0.rate_hz)  # cameras: every 10th IMU tick

    stage = out.parent / f".{out.name}.partial-{os.getpid()}"
    if stage.exists():
        shutil.rmtree(stage)
    mav = stage / "mav0"
    try:
        streams = ["cam0/data", "cam1/data", "depth0/data", "semantic0/data"]
        if not cfg.labels_clean:
            streams.append(f"{CLEAN_LABELS}/data")
        for sub in (*streams, "imu0", "state_groundtruth_estimate0"):
            (mav / sub).mkdir(parents=True)
        (stage / "semantics").mkdir()
        if semi_real:
            assert motion_from is not None and imu_from is not None
            world, pose_at, frame_ns, info = _semi_real(
                stage, scene, seed, duration, Path(motion_from), Path(imu_from), frame_every
            )
        else:
            assert duration is not None
            world, pose_at, frame_ns, info = _simulated(
                stage, scene, seed, duration, cfg, frame_every
            )
        written = written_rig(cam0, cam1, cfg.calibration)
        _write_static(stage, *written, semi_real=semi_real, clean_labels=not cfg.labels_clean)
        points, point_labels = world.gt_points()
        ew.write_npz(stage / "semantics/gt_labeled_points.npz", points=points, labels=point_labels)

        world = flatten_textures(world, cfg.textureless_fraction, seed)
        frame_t = (frame_ns - frame_ns[0]) / 1e9
        gains = exposure_gains(cfg.exposure, frame_t, seed)
        quality = _render_frames(
            world, pose_at, (cam0, cam1), frame_ns, gains, cfg, mav, seed, on_frame
        )
        for name in ("cam0", "cam1", "depth0", "semantic0"):
            ew.write_image_csv(mav / name / "data.csv", frame_ns.tolist())
        if quality is not None:
            ew.write_image_csv(mav / CLEAN_LABELS / "data.csv", frame_ns.tolist())
            names = {i: name for i, name, _ in LABELS}
            atomic_write_json(stage / QUALITY_NAME, quality.report(names))
        _write_impairments(stage, cfg, (cam0, cam1), written, frame_ns, gains, semi_real)
        first_ns = int(info.pop("_first_ns"))
        atomic_write_json(
            stage / INFO_NAME,
            {
                "generator": "chimera synth",
                "chimera_version": __version__,
                "mode": "semi-real" if semi_real else "synthetic",
                "scene": scene,
                "seed": seed,
                **info,
                "image_scale": float(scale),
                "resolution": [cam0.width, cam0.height],
                "camera_rate_hz": cam0.rate_hz,
                "imu_rate_hz": EUROC_IMU.rate_hz,
                "frames": len(frame_ns),
                "gt_points": len(points),
                "gt_point_spacing_m": 0.02,
                "image_noise_sigma": cfg.read_noise_sigma,
                "impaired": not (cfg.images_clean and cfg.labels_clean),
                "gravity": [0.0, 0.0, -9.81],
                "scene_size_m": world.size.tolist(),
                "scene_boxes": world.n_boxes,
                "first_stamp_ns": first_ns,
            },
        )
        if out.exists():
            shutil.rmtree(out)
        os.replace(stage, out)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
    return GenerationReport(
        out, len(frame_ns), int(info["imu_samples"]), len(points), time.perf_counter() - started
    )


def _simulated(
    stage: Path, scene: str, seed: int, duration: float, cfg: ImpairmentConfig, frame_every: int
) -> tuple[Scene, Callable[[np.ndarray], np.ndarray], np.ndarray, dict]:
    """Seeded scene, patrol trajectory, simulated IMU and exact ground truth."""
    world = make_scene(scene, seed)
    traj = make_trajectory(world, duration, seed)
    imu_rate = EUROC_IMU.rate_hz
    n_imu = int(np.floor(duration * imu_rate + 1e-9)) + 1
    imu_ticks = np.arange(n_imu, dtype=np.int64)
    imu_t = imu_ticks / imu_rate
    imu_ns = BASE_STAMP_NS + imu_ticks * round(1e9 / imu_rate)
    mav = stage / "mav0"
    model = simulated_imu_model(EUROC_IMU, cfg.imu_noise_scale)
    imu = simulate_imu(traj, imu_t, model, seed=seed)
    ew.write_imu_csv(mav / "imu0/data.csv", imu_ns, imu.gyro, imu.acc)
    st = traj.state(imu_t)
    ew.write_ground_truth_csv(
        mav / "state_groundtruth_estimate0/data.csv",
        imu_ns,
        st.position,
        matrix_to_quat_wxyz(st.rotation),
        st.velocity,
        imu.gyro_bias,
        imu.acc_bias,
    )

    def pose_at(stamps_ns: np.ndarray) -> np.ndarray:
        return traj.pose((np.asarray(stamps_ns) - BASE_STAMP_NS) / 1e9)

    info = {
        "duration_s": float(duration),
        "imu_samples": n_imu,
        "rest_s": traj.rest,
        "lap_length_m": traj.lap_length,
        "lap_time_s": traj.first_revisit_delay(),
        "_first_ns": int(imu_ns[0]),
    }
    return world, pose_at, imu_ns[::frame_every], info


def _semi_real(
    stage: Path,
    scene: str,
    seed: int,
    duration: float | None,
    motion_from: Path,
    imu_from: Path,
    frame_every: int,
) -> tuple[Scene, Callable[[np.ndarray], np.ndarray], np.ndarray, dict]:
    """Real IMU rows (verbatim) and real motion, shifted into a scene built around the path."""
    motion = RecordedMotion(motion_from)
    imu = read_recorded_imu(imu_from)
    span, frame_ns = covered_imu_span(imu, motion, duration, frame_every)
    first, last = int(imu.stamps_ns[span][0]), int(imu.stamps_ns[span][-1])
    inside = (motion.stamps_ns >= first) & (motion.stamps_ns <= last)
    stamps = np.union1d(motion.stamps_ns[inside], frame_ns)
    T = motion.poses_at(stamps)
    cams = [T[:, :3, 3]] + [T[:, :3, :3] @ c.T_BS[:3, 3] + T[:, :3, 3] for c in _rig(1.0)]
    world, offset = scene_around_path(scene, seed, np.concatenate(cams))
    clearance = float(world.distance_to_obstacles(np.concatenate(cams) + offset).min())
    if clearance < world.clearance:
        raise DataError(
            f"the recorded path passes {clearance:.2f} m from the scene's walls "
            f"(needs {world.clearance} m)",
            motion_from,
        )
    motion = motion.shifted(offset)
    mav = stage / "mav0"
    atomic_write_text(mav / "imu0/data.csv", "\n".join(imu.header + imu.lines[span]) + "\n")
    gt_lines = motion.ground_truth_lines(first, last)
    atomic_write_text(
        mav / "state_groundtruth_estimate0/data.csv",
        "\n".join(motion.rows.header + gt_lines) + "\n",
    )
    lo, hi = int(motion.stamps_ns[0]), int(motion.stamps_ns[-1])

    def pose_at(stamps_ns: np.ndarray) -> np.ndarray:
        return motion.poses_at(np.clip(np.asarray(stamps_ns, dtype=np.int64), lo, hi))

    info = {
        "duration_s": (last - first) / 1e9,
        "imu_samples": span.stop - span.start,
        "motion_from": str(motion_from),
        "imu_from": str(imu_from),
        "ground_truth_rows": len(gt_lines),
        "world_offset_m": offset.tolist(),
        "path_clearance_m": clearance,
        "_first_ns": first,
    }
    return world, pose_at, frame_ns, info


def _rig(scale: float) -> tuple[CameraModel, CameraModel]:
    if scale == 1.0:
        return EUROC_CAM0, EUROC_CAM1
    return EUROC_CAM0.scaled(scale), EUROC_CAM1.scaled(scale)


def _check_target(out: Path, overwrite: bool) -> None:
    """Refuse to clobber anything that is not an earlier synthetic dataset."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder")
    if not any(out.iterdir()):
        return
    if not overwrite:
        raise ConfigError(
            f"{out}: folder is not empty (pass --overwrite to replace a dataset "
            "written by chimera synth)"
        )
    if not (out / INFO_NAME).is_file():
        raise ConfigError(
            f"{out}: not written by chimera synth (no {INFO_NAME}); refusing to delete it"
        )


def _write_static(
    stage: Path, cam0: CameraModel, cam1: CameraModel, *, semi_real: bool, clean_labels: bool
) -> None:
    mav = stage / "mav0"
    kind = "semi-real (real EuRoC IMU and motion)" if semi_real else "synthetic"
    atomic_write_text(mav / "body.yaml", ew.body_yaml(f"chimera {kind} EuRoC-like rig"))
    atomic_write_text(mav / "cam0/sensor.yaml", ew.camera_yaml(cam0, comment="synthetic cam0"))
    atomic_write_text(mav / "cam1/sensor.yaml", ew.camera_yaml(cam1, comment="synthetic cam1"))
    atomic_write_text(
        mav / "depth0/sensor.yaml",
        ew.camera_yaml(
            cam0,
            "depth",
            "cam0-aligned depth: uint16 millimetres along the optical axis, 0 = no hit",
        ),
    )
    labels_yaml = ew.camera_yaml(
        cam0, "semantic", "cam0-aligned semantic label ids, see ../../semantics/labels.csv"
    )
    atomic_write_text(mav / "semantic0/sensor.yaml", labels_yaml)
    if clean_labels:
        atomic_write_text(mav / CLEAN_LABELS / "sensor.yaml", labels_yaml)
    if semi_real:
        imu_text = ew.imu_yaml(EUROC_IMU, "real ADIS16448 samples; EuRoC's imu0 noise densities")
        gt_text = ew.ground_truth_yaml().replace(
            "exact ground truth of the synthetic trajectory",
            "recorded EuRoC ground truth, positions shifted into the scene",
        )
    else:
        imu_text, gt_text = ew.imu_yaml(EUROC_IMU), ew.ground_truth_yaml()
    atomic_write_text(mav / "imu0/sensor.yaml", imu_text)
    atomic_write_text(mav / "state_groundtruth_estimate0/sensor.yaml", gt_text)
    ew.write_labels_csv(stage / "semantics/labels.csv", LABELS)


def _write_impairments(
    stage: Path,
    cfg: ImpairmentConfig,
    truth: tuple[CameraModel, CameraModel],
    written: tuple[CameraModel, CameraModel],
    frame_ns: np.ndarray,
    gains: np.ndarray,
    semi_real: bool,
) -> None:
    """impairments.yaml (knobs, true vs written rig) and the per-frame exposure gains."""

    def rig(cams: tuple[CameraModel, CameraModel]) -> dict:
        return {
            c.name: {
                "intrinsics": [float(v) for v in c.intrinsics],
                "T_BS": np.asarray(c.T_BS, dtype=float).tolist(),
            }
            for c in cams
        }

    doc = {
        "knobs": cfg.model_dump(mode="json"),
        "imu_noise_scale_applied": not semi_real,
        "calibration_truth": rig(truth),
        "calibration_written": rig(written),
        "clean_labels": None if cfg.labels_clean else f"mav0/{CLEAN_LABELS}",
        "exposure_gains": EXPOSURE_NAME,
    }
    atomic_write_text(stage / IMPAIRMENTS_NAME, yaml.safe_dump(doc, sort_keys=False))
    rows = "".join(
        f"{int(ns)},{float(g0)!r},{float(g1)!r}\n"
        for ns, (g0, g1) in zip(frame_ns, gains, strict=True)
    )
    atomic_write_text(stage / EXPOSURE_NAME, "#timestamp [ns],gain_cam0,gain_cam1\n" + rows)


def _render_frames(
    world: Scene,
    pose_at: Callable[[np.ndarray], np.ndarray],
    cams: tuple[CameraModel, CameraModel],
    stamps_ns: np.ndarray,
    gains: np.ndarray,
    cfg: ImpairmentConfig,
    mav: Path,
    seed: int,
    on_frame: Callable[[int, int], None] | None,
) -> LabelQuality | None:
    """Render stereo + depth + labels per frame; PNG encoding overlaps on worker threads."""
    poses = pose_at(stamps_ns)
    half = round(cfg.exposure_time_s * 0.5e9)
    blur = cfg.exposure_time_s > 0
    starts = pose_at(stamps_ns - half) if blur else poses
    ends = pose_at(stamps_ns + half) if blur else poses
    vignette = [vignetting_map(c, cfg.vignetting) for c in cams]
    corrupt, quality = None, None
    if not cfg.labels_clean:
        ids = np.array([i for i, _, _ in LABELS[1:]], dtype=np.uint8)
        corrupt = LabelCorruptor(cfg.labels, cams[0].width, ids, seed)
        quality = LabelQuality(len(LABELS))
    pending: deque[Future] = deque()
    with ThreadPoolExecutor(max_workers=2) as pool:
        for j, ns in enumerate(stamps_ns):
            images, depth, labels = [], None, None
            for c, cam in enumerate(cams):
                frame_seed = _frame_seed(seed, j, c)
                T = poses[j] @ cam.T_BS
                if cfg.images_clean:
                    img, d, lab = render(world, cam, T, cfg.read_noise_sigma, frame_seed)
                else:
                    img, d, lab = _render_impaired(
                        world,
                        cam,
                        (starts[j] @ cam.T_BS, T, ends[j] @ cam.T_BS),
                        gains[j, c] * vignette[c],
                        cfg,
                        frame_seed,
                    )
                images.append(img)
                if c == 0:
                    depth, labels = d, lab
            assert depth is not None and labels is not None
            noisy = labels
            if corrupt is not None and quality is not None:
                noisy = corrupt(labels)
                quality.add(labels, noisy)
            pending.append(
                pool.submit(
                    _write_frame, mav, f"{int(ns)}.png", images[0], images[1], depth, noisy, labels
                )
            )
            while len(pending) > 6:
                pending.popleft().result()
            if on_frame is not None:
                on_frame(j + 1, len(stamps_ns))
        while pending:
            pending.popleft().result()
    return quality


def _render_impaired(
    world: Scene,
    cam: CameraModel,
    poses: tuple[np.ndarray, np.ndarray, np.ndarray],
    scale: np.ndarray,
    cfg: ImpairmentConfig,
    frame_seed: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render, blur along the motion during the exposure, then gain, vignetting and noise."""
    import cv2

    start, mid, end = poses
    table = ray_table(cam)
    radiance, depth, labels = render_raw(world, table, mid)
    if cfg.exposure_time_s > 0:
        stride = 4 if cam.width >= 300 else 1
        flow = exposure_flow(depth, table.rays, cam, mid, end, stride)
        flow -= exposure_flow(depth, table.rays, cam, mid, start, stride)
        radiance = motion_blur(radiance, flow)
    radiance = cv2.GaussianBlur(radiance, (0, 0), 0.55)
    gray = np.empty(radiance.shape, dtype=np.uint8)
    sensor_expose(
        radiance,
        np.ascontiguousarray(scale, dtype=np.float32),
        float(cfg.read_noise_sigma),
        float(cfg.shot_noise_gain),
        np.uint64(frame_seed % 2**64),
        gray,
    )
    return gray, depth, labels


def _write_frame(mav: Path, name: str, left, right, depth, labels, clean_labels) -> None:
    ew.write_png(mav / "cam0/data" / name, left)
    ew.write_png(mav / "cam1/data" / name, right)
    ew.write_png(mav / "depth0/data" / name, ew.depth_to_png16(depth), "depth")
    ew.write_png(mav / "semantic0/data" / name, labels, "labels")
    if clean_labels is not labels:
        ew.write_png(mav / CLEAN_LABELS / "data" / name, clean_labels, "labels")


def _frame_seed(seed: int, frame: int, cam: int) -> int:
    return (seed * 1_000_003 + frame) * 2 + cam
