"""EuRoC ``sensor.yaml`` calibration files (OpenCV-flavoured YAML: ``%YAML:1.0`` first line)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chimera.config import parse_yaml
from chimera.errors import DataError
from chimera.io.limits import LIMITS
from chimera.io.safe_open import read_text

RADTAN_NAMES = ("radial-tangential", "radtan", "plumb_bob")


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole camera with radial-tangential distortion; ``T_BS`` maps camera to body (IMU)."""

    T_BS: np.ndarray  # (4, 4)
    intrinsics: np.ndarray  # (4,) fx, fy, cx, cy
    distortion: np.ndarray  # (4,) k1, k2, p1, p2
    resolution: tuple[int, int]  # (width, height)
    rate_hz: float

    @property
    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self.intrinsics
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class ImuCalibration:
    """Continuous-time noise densities and bias random walks (Kalibr/EuRoC convention)."""

    T_BS: np.ndarray  # (4, 4)
    rate_hz: float
    gyro_noise_density: float  # rad / s / sqrt(Hz)
    gyro_random_walk: float  # rad / s^2 / sqrt(Hz)
    acc_noise_density: float  # m / s^2 / sqrt(Hz)
    acc_random_walk: float  # m / s^3 / sqrt(Hz)


def load_sensor_yaml(path: str | Path) -> dict[str, Any]:
    """Parse a sensor.yaml into a dict; the OpenCV directive is blanked so line numbers hold."""
    path = Path(path)
    data = parse_yaml(read_text(path), path, DataError)
    if not isinstance(data, dict):
        raise DataError("expected a mapping of calibration keys", path)
    return data


def _line_of(path: Path, key: str) -> int | None:
    """Line of ``key:`` in the file, so errors about a value point at it."""
    for lineno, line in enumerate(read_text(path).splitlines(), start=1):
        if line.lstrip().startswith(f"{key}:"):
            return lineno
    return None


def _require(data: dict[str, Any], key: str, path: Path) -> Any:
    if key not in data:
        raise DataError(f"missing key '{key}'", path)
    return data[key]


def _floats(value: Any, n: int, key: str, path: Path) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise DataError(
            f"'{key}' must be a list of {n} numbers", path, _line_of(path, key)
        ) from None
    if arr.size != n:
        raise DataError(f"'{key}' must have {n} values, got {arr.size}", path, _line_of(path, key))
    if not np.isfinite(arr).all():
        raise DataError(f"'{key}' contains NaN or infinite values", path, _line_of(path, key))
    return arr


def _positive(data: dict[str, Any], key: str, path: Path) -> float:
    value = _require(data, key, path)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise DataError(
            f"'{key}' must be a number, got {value!r}", path, _line_of(path, key)
        ) from None
    if not np.isfinite(x) or x <= 0.0:
        raise DataError(f"'{key}' must be positive, got {value!r}", path, _line_of(path, key))
    return x


def parse_T_BS(data: dict[str, Any], path: Path) -> np.ndarray:
    """``T_BS: {cols: 4, rows: 4, data: [16 floats]}``, checked to be a rigid transform."""
    node = _require(data, "T_BS", path)
    if isinstance(node, dict):
        if (node.get("rows", 4), node.get("cols", 4)) != (4, 4):
            raise DataError("'T_BS' must be 4x4", path, _line_of(path, "T_BS"))
        node = node.get("data")
    T = _floats(node, 16, "T_BS", path).reshape(4, 4)
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0.0:
        raise DataError("'T_BS' rotation is not orthonormal", path, _line_of(path, "T_BS"))
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        raise DataError("'T_BS' last row must be 0 0 0 1", path, _line_of(path, "T_BS"))
    return T


def read_camera_yaml(path: str | Path) -> CameraCalibration:
    """Read a camera sensor.yaml: pinhole intrinsics, radial-tangential distortion, extrinsics."""
    path = Path(path)
    data = load_sensor_yaml(path)
    model = str(data.get("camera_model", "pinhole"))
    if model != "pinhole":
        raise DataError(f"unsupported camera_model '{model}' (need pinhole)", path)
    dist_model = str(data.get("distortion_model", "radial-tangential"))
    if dist_model not in RADTAN_NAMES:
        raise DataError(
            f"unsupported distortion_model '{dist_model}' (need radial-tangential)",
            path,
            _line_of(path, "distortion_model"),
        )
    intrinsics = _floats(_require(data, "intrinsics", path), 4, "intrinsics", path)
    if (intrinsics[:2] <= 0).any():
        raise DataError(
            "focal lengths in 'intrinsics' must be positive", path, _line_of(path, "intrinsics")
        )
    distortion = _floats(
        _require(data, "distortion_coefficients", path), 4, "distortion_coefficients", path
    )
    res = _floats(_require(data, "resolution", path), 2, "resolution", path)
    if (res < 1).any() or (res != np.round(res)).any():
        raise DataError(
            "'resolution' must be two positive integers", path, _line_of(path, "resolution")
        )
    if res[0] * res[1] > LIMITS.max_image_pixels:
        raise DataError(
            f"'resolution' {int(res[0])}x{int(res[1])} is more than the limit of "
            f"{LIMITS.max_image_pixels} pixels",
            path,
            _line_of(path, "resolution"),
        )
    return CameraCalibration(
        T_BS=parse_T_BS(data, path),
        intrinsics=intrinsics,
        distortion=distortion,
        resolution=(int(res[0]), int(res[1])),
        rate_hz=_positive(data, "rate_hz", path),
    )


def read_imu_yaml(path: str | Path) -> ImuCalibration:
    """Read an IMU sensor.yaml: extrinsics, rate, noise densities and bias random walks."""
    path = Path(path)
    data = load_sensor_yaml(path)
    return ImuCalibration(
        T_BS=parse_T_BS(data, path),
        rate_hz=_positive(data, "rate_hz", path),
        gyro_noise_density=_positive(data, "gyroscope_noise_density", path),
        gyro_random_walk=_positive(data, "gyroscope_random_walk", path),
        acc_noise_density=_positive(data, "accelerometer_noise_density", path),
        acc_random_walk=_positive(data, "accelerometer_random_walk", path),
    )
