"""Rectified stereo rig built from a dataset's two-camera calibration.

The frontend works entirely in the rectified left image: tracking, stereo matching along rows and
RANSAC all use rectified pixels, so one pinhole model (fx = fy, shared cx, cy) and the baseline
describe every measurement the backend receives. Raw (distorted) pixels are only produced for
consumers that draw on the original image.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from chimera.errors import DataError

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)

#: Rectification tables: OpenCV's fixed-point pair (1/32 px steps). Float32 tables rectify in
#: ~35 % less CPU in OpenCV 5 (1.4-1.8 vs 2.1-3.0 ms a 752x480 frame, one thread,
#: ``benchmarks/vio_speed.py --reader``) and exactly, but the images differ by up to 4 grey
#: levels and the keyframe ATE came out worse on all four fresh half-size sequences tried
#: (sequential, seeds 86300-86303: +14 to +25 %) and both held-out full-size ones (+4, +10 %),
#: better on 4 of 5 other tuning ones (seeds 9301, 9302, 9310, 9311, 9313): not taken.
RECTIFY_MAP_TYPE = cv2.CV_16SC2


class CameraCalibrationLike(Protocol):
    """What :meth:`StereoRig.from_calibration` reads (the reader's ``CameraCalibration``)."""

    @property
    def T_BS(self) -> np.ndarray: ...
    @property
    def distortion(self) -> np.ndarray | tuple[float, ...]: ...
    @property
    def resolution(self) -> tuple[int, int]: ...
    @property
    def K(self) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class StereoRig:
    """Rectified stereo rig (``cv2.stereoRectify``, CALIB_ZERO_DISPARITY, alpha = 0)."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float  # metres, positive: the right camera sits at +x of the rectified left camera
    width: int
    height: int
    T_B_Lrect: np.ndarray  # (4, 4) body <- rectified-left camera (= T_B_cam0 with R1^T)
    K_left: np.ndarray  # (3, 3) raw left intrinsics
    dist_left: np.ndarray  # (4,) raw left radtan distortion
    K_right: np.ndarray
    dist_right: np.ndarray
    R1: np.ndarray  # (3, 3) rectified-left <- raw-left rotation
    R2: np.ndarray  # (3, 3) rectified-right <- raw-right rotation
    P1: np.ndarray  # (3, 4) rectified-left projection
    P2: np.ndarray  # (3, 4) rectified-right projection
    # cv2.remap tables raw -> rectified (RECTIFY_MAP_TYPE)
    maps_left: tuple[np.ndarray, np.ndarray]
    maps_right: tuple[np.ndarray, np.ndarray]

    @classmethod
    def pinhole(cls, K: np.ndarray, width: int, height: int, baseline: float) -> StereoRig:
        """An already-rectified, undistorted rig whose left camera is the body (a virtual stereo
        rig for an RGB-D camera, or an ideal rig in tests)."""
        K = np.asarray(K, dtype=float)
        P1 = np.hstack([K, np.zeros((3, 1))])
        P2 = P1.copy()
        P2[0, 3] = -K[0, 0] * baseline
        zero = np.zeros(4)
        identity = cv2.initUndistortRectifyMap(
            K, zero, np.eye(3), K, (width, height), RECTIFY_MAP_TYPE
        )
        return cls(
            fx=float(K[0, 0]),
            fy=float(K[1, 1]),
            cx=float(K[0, 2]),
            cy=float(K[1, 2]),
            baseline=baseline,
            width=width,
            height=height,
            T_B_Lrect=np.eye(4),
            K_left=K,
            dist_left=zero,
            K_right=K,
            dist_right=zero,
            R1=np.eye(3),
            R2=np.eye(3),
            P1=P1,
            P2=P2,
            maps_left=identity,
            maps_right=identity,
        )

    @classmethod
    def from_calibration(
        cls, cam0: CameraCalibrationLike, cam1: CameraCalibrationLike
    ) -> StereoRig:
        """Rectify the pair; cam0 is the left camera, both ``T_BS`` map camera to body."""
        if tuple(cam0.resolution) != tuple(cam1.resolution):
            raise DataError(
                f"stereo cameras differ in resolution: {tuple(cam0.resolution)} vs "
                f"{tuple(cam1.resolution)}"
            )
        width, height = (int(x) for x in cam0.resolution)
        T_B_C0 = np.asarray(cam0.T_BS, dtype=float)
        T_B_C1 = np.asarray(cam1.T_BS, dtype=float)
        # OpenCV wants the transform taking left-camera points into the right camera.
        T_C1_C0 = np.linalg.solve(T_B_C1, T_B_C0)
        if np.linalg.norm(T_C1_C0[:3, 3]) < 1e-6:
            raise DataError("stereo calibration has a zero baseline (cam0 and cam1 coincide)")
        K0 = np.asarray(cam0.K, dtype=float)
        K1 = np.asarray(cam1.K, dtype=float)
        d0 = np.asarray(cam0.distortion, dtype=float)
        d1 = np.asarray(cam1.distortion, dtype=float)
        R1, R2, P1, P2, _Q, _roi1, _roi2 = cv2.stereoRectify(
            K0,
            d0,
            K1,
            d1,
            (width, height),
            T_C1_C0[:3, :3],
            T_C1_C0[:3, 3].reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY,
            alpha=0.0,
        )
        baseline = -float(P2[0, 3]) / float(P2[0, 0])
        if baseline <= 0:
            raise DataError(
                "stereo calibration puts cam1 to the left of cam0; expected cam0 = left camera"
            )
        T_Lraw_Lrect = np.eye(4)
        T_Lraw_Lrect[:3, :3] = R1.T
        size = (width, height)
        maps_left = cv2.initUndistortRectifyMap(K0, d0, R1, P1, size, RECTIFY_MAP_TYPE)
        maps_right = cv2.initUndistortRectifyMap(K1, d1, R2, P2, size, RECTIFY_MAP_TYPE)
        return cls(
            fx=float(P1[0, 0]),
            fy=float(P1[1, 1]),
            cx=float(P1[0, 2]),
            cy=float(P1[1, 2]),
            baseline=baseline,
            width=width,
            height=height,
            T_B_Lrect=T_B_C0 @ T_Lraw_Lrect,
            K_left=K0,
            dist_left=d0,
            K_right=K1,
            dist_right=d1,
            R1=R1,
            R2=R2,
            P1=P1,
            P2=P2,
            maps_left=maps_left,
            maps_right=maps_right,
        )

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of the rectified left (and right) camera."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def R_B_Lrect(self) -> np.ndarray:
        return self.T_B_Lrect[:3, :3]

    def rectify_left(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(image, *self.maps_left, interpolation=cv2.INTER_LINEAR)

    def rectify_right(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(image, *self.maps_right, interpolation=cv2.INTER_LINEAR)

    def rectify_points_left(self, pts_raw: np.ndarray) -> np.ndarray:
        """Raw distorted left pixels (N, 2) -> rectified left pixels (N, 2)."""
        pts = np.asarray(pts_raw, dtype=np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        # The default 5 fixed-point iterations leave ~0.25 px error in EuRoC's corners.
        out = cv2.undistortPoints(
            pts, self.K_left, self.dist_left, R=self.R1, P=self.P1, criteria=_UNDISTORT_CRITERIA
        )
        return out.reshape(-1, 2)

    def unrectify_points_left(self, pts_rect: np.ndarray) -> np.ndarray:
        """Rectified left pixels (N, 2) -> raw distorted left pixels (N, 2)."""
        pts = np.asarray(pts_rect, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        rays_rect = np.column_stack(
            [(pts[:, 0] - self.cx) / self.fx, (pts[:, 1] - self.cy) / self.fy, np.ones(len(pts))]
        )
        rays_raw = rays_rect @ self.R1  # rows of R1^T @ ray
        out, _ = cv2.projectPoints(
            rays_raw.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K_left, self.dist_left
        )
        return out.reshape(-1, 2)

    def bearings(self, pts_rect: np.ndarray) -> np.ndarray:
        """Rectified pixels (N, 2) -> rays (N, 3) with z = 1 in the rectified-left frame."""
        pts = np.asarray(pts_rect, dtype=np.float64).reshape(-1, 2)
        return np.column_stack(
            [(pts[:, 0] - self.cx) / self.fx, (pts[:, 1] - self.cy) / self.fy, np.ones(len(pts))]
        )

    def backproject(self, uL: np.ndarray, uR: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Stereo pixels -> (N, 3) points in the rectified-left frame (NaN where uR is NaN)."""
        uL, uR, v = (np.asarray(a, dtype=np.float64) for a in (uL, uR, v))
        with np.errstate(divide="ignore", invalid="ignore"):
            z = self.fx * self.baseline / (uL - uR)
        return np.column_stack([(uL - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z])

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) rectified-left points -> (N, 3) stereo pixels (uL, uR, v)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        uL = self.fx * p[:, 0] / p[:, 2] + self.cx
        uR = self.fx * (p[:, 0] - self.baseline) / p[:, 2] + self.cx
        v = self.fy * p[:, 1] / p[:, 2] + self.cy
        return np.column_stack([uL, uR, v])

    def backproject_jacobian(self, stereo: np.ndarray) -> np.ndarray:
        """(N, 3, 3) derivative of :meth:`backproject` with respect to (uL, uR, v)."""
        s = np.asarray(stereo, dtype=np.float64).reshape(-1, 3)
        uL, uR, v = s[:, 0], s[:, 1], s[:, 2]
        d = uL - uR
        b, fx, fy = self.baseline, self.fx, self.fy
        X = b * (uL - self.cx) / d
        Y = b * fx * (v - self.cy) / (fy * d)
        Z = b * fx / d
        J = np.zeros((len(s), 3, 3))
        J[:, 0, 0] = b / d - X / d
        J[:, 0, 1] = X / d
        J[:, 1, 0] = -Y / d
        J[:, 1, 1] = Y / d
        J[:, 1, 2] = b * fx / (fy * d)
        J[:, 2, 0] = -Z / d
        J[:, 2, 1] = Z / d
        return J

    @property
    def fx_baseline(self) -> float:
        """fx * baseline: the disparity in pixels of a point at 1 m depth."""
        return self.fx * self.baseline
