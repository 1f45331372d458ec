"""Generate a complete synthetic EuRoC-format visual-inertial dataset from a seed.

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

from chimera import __version__
from chimera.core.geometry import matrix_to_quat_wxyz
from chimera.datasets import euroc_writer as ew
from chimera.datasets.camera_model import EUROC_CAM0, EUROC_CAM1, EUROC_IMU, CameraModel
from chimera.datasets.imu import simulate_imu
from chimera.datasets.renderer import render
from chimera.datasets.scene import LABELS, SCENES, make_scene
from chimera.datasets.trajectory import make_trajectory
from chimera.errors import ConfigError
from chimera.io.atomic import atomic_write_json, atomic_write_text

#: First timestamp of every synthetic dataset (2017-07-14T02:40:00Z, in EuRoC's epoch range).
BASE_STAMP_NS = 1_500_000_000_000_000_000
INFO_NAME = "chimera_synth.json"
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
    duration: float = 30.0,
    seed: int = 0,
    *,
    scale: float = 1.0,
    overwrite: bool = False,
    on_frame: Callable[[int, int], None] | None = None,
) -> GenerationReport:
    """Write a synthetic EuRoC dataset to ``out_dir`` and return a report.

    ``scale`` shrinks the images (0.25 gives 188x120, for fast tests); the calibration files
    describe the scaled cameras. ``on_frame(done, total)`` is called after each stereo frame.
    """
    started = time.perf_counter()
    if scene not in SCENES:
        raise ConfigError(f"unknown scene {scene!r}; choose one of: {', '.join(SCENES)}")
    if not 0.1 <= duration <= 3600.0:
        raise ConfigError(f"duration must be between 0.1 and 3600 s, got {duration}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    if not 0.05 <= scale <= 1.0:
        raise ConfigError(f"image scale must be in [0.05, 1], got {scale}")
    out = Path(out_dir)
    _check_target(out, overwrite)

    world = make_scene(scene, seed)
    traj = make_trajectory(world, duration, seed)
    cam0, cam1 = _rig(scale)
    imu_rate = EUROC_IMU.rate_hz
    n_imu = int(np.floor(duration * imu_rate + 1e-9)) + 1
    imu_ticks = np.arange(n_imu, dtype=np.int64)
    imu_t = imu_ticks / imu_rate
    imu_ns = BASE_STAMP_NS + imu_ticks * round(1e9 / imu_rate)
    frame_every = round(imu_rate / cam0.rate_hz)  # cameras are triggered with every 10th IMU tick
    frame_ticks = imu_ticks[::frame_every]
    frame_ns = imu_ns[::frame_every]

    stage = out.parent / f".{out.name}.partial-{os.getpid()}"
    if stage.exists():
        shutil.rmtree(stage)
    mav = stage / "mav0"
    try:
        for sub in (
            "cam0/data",
            "cam1/data",
            "depth0/data",
            "semantic0/data",
            "imu0",
            "state_groundtruth_estimate0",
        ):
            (mav / sub).mkdir(parents=True)
        (stage / "semantics").mkdir()
        _write_static(stage, cam0, cam1)

        imu = simulate_imu(traj, imu_t, EUROC_IMU, seed=seed)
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
        points, point_labels = world.gt_points()
        ew.write_npz(stage / "semantics/gt_labeled_points.npz", points=points, labels=point_labels)

        _render_frames(
            world, traj, cam0, cam1, frame_ticks / imu_rate, frame_ns, mav, seed, on_frame
        )
        for name in ("cam0", "cam1", "depth0", "semantic0"):
            ew.write_image_csv(mav / name / "data.csv", frame_ns)
        atomic_write_json(
            stage / INFO_NAME,
            {
                "generator": "chimera synth",
                "chimera_version": __version__,
                "scene": scene,
                "seed": seed,
                "duration_s": float(duration),
                "image_scale": float(scale),
                "resolution": [cam0.width, cam0.height],
                "camera_rate_hz": cam0.rate_hz,
                "imu_rate_hz": imu_rate,
                "frames": len(frame_ns),
                "imu_samples": n_imu,
                "gt_points": len(points),
                "gt_point_spacing_m": 0.02,
                "image_noise_sigma": NOISE_SIGMA,
                "gravity": [0.0, 0.0, -9.81],
                "scene_size_m": world.size.tolist(),
                "scene_boxes": world.n_boxes,
                "rest_s": traj.rest,
                "lap_length_m": traj.lap_length,
                "lap_time_s": traj.first_revisit_delay(),
                "first_stamp_ns": int(imu_ns[0]),
            },
        )
        if out.exists():
            shutil.rmtree(out)
        os.replace(stage, out)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
    return GenerationReport(out, len(frame_ns), n_imu, len(points), time.perf_counter() - started)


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


def _write_static(stage: Path, cam0: CameraModel, cam1: CameraModel) -> None:
    mav = stage / "mav0"
    atomic_write_text(mav / "body.yaml", ew.body_yaml("chimera synthetic EuRoC-like rig"))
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
    atomic_write_text(
        mav / "semantic0/sensor.yaml",
        ew.camera_yaml(
            cam0, "semantic", "cam0-aligned semantic label ids, see ../../semantics/labels.csv"
        ),
    )
    atomic_write_text(mav / "imu0/sensor.yaml", ew.imu_yaml(EUROC_IMU))
    atomic_write_text(mav / "state_groundtruth_estimate0/sensor.yaml", ew.ground_truth_yaml())
    ew.write_labels_csv(stage / "semantics/labels.csv", LABELS)


def _render_frames(
    world,
    traj,
    cam0,
    cam1,
    times,
    stamps_ns,
    mav: Path,
    seed: int,
    on_frame: Callable[[int, int], None] | None,
) -> None:
    """Render stereo + depth + labels per frame; PNG encoding overlaps on worker threads."""
    poses = traj.state(times).poses
    pending: deque[Future] = deque()
    with ThreadPoolExecutor(max_workers=2) as pool:
        for j, (T_wb, ns) in enumerate(zip(poses, stamps_ns, strict=True)):
            name = f"{int(ns)}.png"
            left, depth, labels = render(
                world, cam0, T_wb @ cam0.T_BS, NOISE_SIGMA, _frame_seed(seed, j, 0)
            )
            right, _, _ = render(
                world, cam1, T_wb @ cam1.T_BS, NOISE_SIGMA, _frame_seed(seed, j, 1)
            )
            pending.append(pool.submit(_write_frame, mav, name, left, right, depth, labels))
            while len(pending) > 6:
                pending.popleft().result()
            if on_frame is not None:
                on_frame(j + 1, len(poses))
        while pending:
            pending.popleft().result()


def _write_frame(mav: Path, name: str, left, right, depth, labels) -> None:
    ew.write_png(mav / "cam0/data" / name, left)
    ew.write_png(mav / "cam1/data" / name, right)
    ew.write_png(mav / "depth0/data" / name, ew.depth_to_png16(depth), "depth")
    ew.write_png(mav / "semantic0/data" / name, labels, "labels")


def _frame_seed(seed: int, frame: int, cam: int) -> int:
    return (seed * 1_000_003 + frame) * 2 + cam
