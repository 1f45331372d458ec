"""The EuRoC VI-Sensor rig (cam0, cam1, IMU) as hard-coded defaults, and radial-tangential optics.

The synthetic world renders through the real EuRoC calibration so that every downstream stage
has to undistort and rectify exactly as it would on real data. Values are copied from the
``sensor.yaml`` files of the public EuRoC MAV sequences (V1_01_easy).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with radial-tangential (k1, k2, p1, p2) distortion and its extrinsics.

    ``T_BS`` maps points from this sensor's frame into the body (IMU) frame, as in EuRoC.
    """

    width: int
    height: int
    intrinsics: tuple[float, float, float, float]  # fx, fy, cx, cy
    distortion: tuple[float, float, float, float]  # k1, k2, p1, p2
    T_BS: np.ndarray
    rate_hz: float = 20.0
    name: str = "cam"

    @property
    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self.intrinsics
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height), as in ``chimera.io.euroc.CameraCalibration``."""
        return (self.width, self.height)

    def scaled(self, factor: float) -> CameraModel:
        """Same optics on an image ``factor`` times the size (fast unit tests on tiny images)."""
        fx, fy, cx, cy = self.intrinsics
        # Pixel centres sit at integer coordinates, so the principal point scales about -0.5.
        return replace(
            self,
            width=round(self.width * factor),
            height=round(self.height * factor),
            intrinsics=(
                fx * factor,
                fy * factor,
                (cx + 0.5) * factor - 0.5,
                (cy + 0.5) * factor - 0.5,
            ),
        )

    def distort(self, xn: np.ndarray) -> np.ndarray:
        """(..., 2) undistorted normalized coordinates → distorted normalized coordinates."""
        k1, k2, p1, p2 = self.distortion
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort(self, xd: np.ndarray, iterations: int = 60) -> np.ndarray:
        """Invert :meth:`distort` by fixed-point iteration (converges over all EuRoC pixels)."""
        xd = np.asarray(xd, dtype=float)
        k1, k2, p1, p2 = self.distortion
        x, y = xd[..., 0].copy(), xd[..., 1].copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1.0 + k1 * r2 + k2 * r2 * r2
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x = (xd[..., 0] - dx) / radial
            y = (xd[..., 1] - dy) / radial
        return np.stack([x, y], axis=-1)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """(..., 3) points in the camera frame → (..., 2) raw (distorted) pixel coordinates."""
        p = np.asarray(points_cam, dtype=float)
        xd = self.distort(p[..., :2] / p[..., 2:3])
        fx, fy, cx, cy = self.intrinsics
        return np.stack([fx * xd[..., 0] + cx, fy * xd[..., 1] + cy], axis=-1)

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 2) undistorted normalized coordinates of every raw pixel centre.

        The ray through pixel (u, v) is ``(x, y, 1)``: its parameter at a hit is the depth
        along the optical axis, which is what depth images store.
        """
        fx, fy, cx, cy = self.intrinsics
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        xd = np.stack([(u - cx) / fx, (v - cy) / fy], axis=-1)
        xn = self.undistort(xd)
        residual = np.abs(self.distort(xn) - xd).max() * max(fx, fy)
        if residual > 1e-6:
            raise ValueError(f"{self.name}: distortion does not invert (residual {residual} px)")
        return xn


@dataclass(frozen=True)
class ImuModel:
    """Continuous-time IMU noise model (EuRoC ``imu0/sensor.yaml`` units)."""

    rate_hz: float = 200.0
    gyro_noise_density: float = 1.6968e-04  # rad / s / sqrt(Hz)
    gyro_random_walk: float = 1.9393e-05  # rad / s^2 / sqrt(Hz)
    acc_noise_density: float = 2.0e-3  # m / s^2 / sqrt(Hz)
    acc_random_walk: float = 3.0e-3  # m / s^3 / sqrt(Hz)
    T_BS: np.ndarray = field(default_factory=lambda: np.eye(4))


def _pose(rows: list[float]) -> np.ndarray:
    T = np.array(rows, dtype=float).reshape(4, 4)
    T.setflags(write=False)
    return T


EUROC_CAM0 = CameraModel(
    width=752,
    height=480,
    intrinsics=(458.654, 457.296, 367.215, 248.375),
    distortion=(-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05),
    T_BS=_pose(
        [
            0.0148655429818,
            -0.999880929698,
            0.00414029679422,
            -0.0216401454975,
            0.999557249008,
            0.0149672133247,
            0.025715529948,
            -0.064676986768,
            -0.0257744366974,
            0.00375618835797,
            0.999660727178,
            0.00981073058949,
            0.0,
            0.0,
            0.0,
            1.0,
        ]
    ),
    name="cam0",
)

EUROC_CAM1 = CameraModel(
    width=752,
    height=480,
    intrinsics=(457.587, 456.134, 379.999, 255.238),
    distortion=(-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05),
    T_BS=_pose(
        [
            0.0125552670891,
            -0.999755099723,
            0.0182237714554,
            -0.0198435579556,
            0.999598781151,
            0.0130119051815,
            0.0251588363115,
            0.0453689425024,
            -0.0253898008918,
            0.0179005838253,
            0.999517347078,
            0.00786212447038,
            0.0,
            0.0,
            0.0,
            1.0,
        ]
    ),
    name="cam1",
)

EUROC_IMU = ImuModel(T_BS=_pose(np.eye(4).ravel().tolist()))
