"""A minimal, independent EuRoC ASL writer for reader tests (small images, known values).

Deliberately separate from ``chimera.datasets``: the reader is tested against files written
here from plain numpy, in the exact text layout of the real EuRoC release.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT = 32, 24
T0_NS = 1_403_715_273_262_142_976
FRAME_DT_NS = 50_000_000  # 20 Hz
IMU_DT_NS = 5_000_000  # 200 Hz

CAM_YAML = """%YAML:1.0
# General sensor definitions.
sensor_type: camera
comment: tiny test camera

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [{T}]

# Camera specific definitions.
rate_hz: 20
resolution: [{w}, {h}]
camera_model: pinhole
intrinsics: [{K}] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [{D}]
"""

IMU_YAML = """%YAML:1.0
sensor_type: imu
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
rate_hz: 200

gyroscope_noise_density: 1.6968e-04     # [ rad / s / sqrt(Hz) ]
gyroscope_random_walk: 1.9393e-05       # [ rad / s^2 / sqrt(Hz) ]
accelerometer_noise_density: 2.0000e-3  # [ m / s^2 / sqrt(Hz) ]
accelerometer_random_walk: 3.0000e-3    # [ m / s^3 / sqrt(Hz) ]
"""

CAM0_T_BS = np.array(
    [
        [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
        [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
        [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
CAM1_T_BS = CAM0_T_BS @ np.array(
    [[1.0, 0, 0, 0.11], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
)
K0 = np.array([30.5, 30.25, 15.5, 11.75])
D0 = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])


@dataclass
class TinyEuroc:
    """What was written, for the tests to compare against."""

    root: Path
    frame_stamps: np.ndarray
    imu_stamps: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    gt: np.ndarray  # (G, 17) or (G, 8) with the stamp as float column 0 (ignored)
    gt_stamps: np.ndarray
    left: list[np.ndarray]
    right: list[np.ndarray]
    depth_mm: list[np.ndarray]
    labels: list[np.ndarray]


def _csv(path: Path, header: str, rows: list[str], newline: str = "\n") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(newline.join([header, *rows]) + newline, newline="")


def _fmt(values: np.ndarray) -> str:
    return ",".join(repr(float(v)) for v in values)


def write_tiny_euroc(
    root: Path,
    n_frames: int = 6,
    gt_columns: int = 17,
    depth: bool = True,
    semantic: bool = True,
    newline: str = "\n",
    seed: int = 0,
) -> TinyEuroc:
    """Write ``n_frames`` stereo frames, IMU from 2 samples before the first frame to the last."""
    rng = np.random.default_rng(seed)
    mav0 = root / "mav0"
    frames = T0_NS + FRAME_DT_NS * np.arange(n_frames, dtype=np.int64)
    imu = np.arange(frames[0] - 2 * IMU_DT_NS, frames[-1] + 1, IMU_DT_NS, dtype=np.int64)
    gyro = rng.normal(0.0, 0.1, (len(imu), 3))
    acc = rng.normal(0.0, 0.1, (len(imu), 3)) + np.array([0.0, 0.0, 9.81])
    _csv(
        mav0 / "imu0" / "data.csv",
        "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
        "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]",
        [f"{s},{_fmt(np.r_[g, a])}" for s, g, a in zip(imu, gyro, acc, strict=True)],
        newline,
    )
    (mav0 / "imu0" / "sensor.yaml").write_text(IMU_YAML)

    gt_stamps = imu[2:]
    q = rng.normal(size=(len(gt_stamps), 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    gt = np.column_stack(
        [rng.normal(size=(len(gt_stamps), 3)), q, rng.normal(size=(len(gt_stamps), 9))]
    )[:, : gt_columns - 1]
    _csv(
        mav0 / "state_groundtruth_estimate0" / "data.csv",
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
        "q_RS_z []",
        [f"{s},{_fmt(row)}" for s, row in zip(gt_stamps, gt, strict=True)],
        newline,
    )

    images: dict[str, list[np.ndarray]] = {}
    for name, T, K in (("cam0", CAM0_T_BS, K0), ("cam1", CAM1_T_BS, K0 + 0.5)):
        folder = mav0 / name
        (folder / "data").mkdir(parents=True, exist_ok=True)
        imgs = [rng.integers(0, 256, (HEIGHT, WIDTH), dtype=np.uint8) for _ in frames]
        for s, img in zip(frames, imgs, strict=True):
            cv2.imwrite(str(folder / "data" / f"{s}.png"), img)
        _csv(
            folder / "data.csv",
            "#timestamp [ns],filename",
            [f"{s},{s}.png" for s in frames],
            newline,
        )
        (folder / "sensor.yaml").write_text(
            CAM_YAML.format(T=_fmt(T.ravel()).replace(",", ", "), w=WIDTH, h=HEIGHT,
                            K=_fmt(K).replace(",", ", "), D=_fmt(D0).replace(",", ", "))
        )  # fmt: skip
        images[name] = imgs

    depth_mm: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    for name, enabled, make in (
        ("depth0", depth, lambda: rng.integers(0, 20000, (HEIGHT, WIDTH), dtype=np.uint16)),
        ("semantic0", semantic, lambda: rng.integers(0, 4, (HEIGHT, WIDTH), dtype=np.uint8)),
    ):
        if not enabled:
            continue
        folder = mav0 / name
        (folder / "data").mkdir(parents=True, exist_ok=True)
        out = depth_mm if name == "depth0" else labels
        for s in frames:
            img = make()
            cv2.imwrite(str(folder / "data" / f"{s}.png"), img)
            out.append(img)
        _csv(
            folder / "data.csv",
            "#timestamp [ns],filename",
            [f"{s},{s}.png" for s in frames],
            newline,
        )
    if semantic:
        sem = root / "semantics"
        sem.mkdir(parents=True, exist_ok=True)
        (sem / "labels.csv").write_text(
            "id,name,red,green,blue\n0,void,0,0,0\n1,wall,200,200,200\n2,floor,120,80,40\n"
            "3,chair,255,0,0\n"
        )
        pts = rng.uniform(-1, 1, (50, 3)).astype(np.float32)
        np.savez(
            sem / "gt_labeled_points.npz",
            points=pts,
            labels=rng.integers(0, 4, 50).astype(np.uint8),
        )
    return TinyEuroc(
        root,
        frames,
        imu,
        gyro,
        acc,
        gt,
        gt_stamps,
        images["cam0"],
        images["cam1"],
        depth_mm,
        labels,
    )
