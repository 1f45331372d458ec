"""Stereo rectification of the EuRoC rig and the rectified stereo camera model."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.errors import DataError
from chimera.io.sensor_yaml import CameraCalibration, read_camera_yaml
from chimera.vio.camera import StereoRig

# EuRoC V1_01 calibration (cam0 / cam1 sensor.yaml), so the tests run without the shared data.
T_B_C0 = np.array(
    [
        [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
        [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
        [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
T_B_C1 = np.array(
    [
        [0.0125552670891, -0.999755099723, 0.0182237714554, -0.0198435579556],
        [0.999598781151, 0.0130119051815, 0.0251588363115, 0.0453689425024],
        [-0.0253898008918, 0.0179005838253, 0.999517347078, 0.00786212447038],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
CAM0 = CameraCalibration(
    T_B_C0,
    np.array([458.654, 457.296, 367.215, 248.375]),
    np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]),
    (752, 480),
    20.0,
)
CAM1 = CameraCalibration(
    T_B_C1,
    np.array([457.587, 456.134, 379.999, 255.238]),
    np.array([-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]),
    (752, 480),
    20.0,
)


def _check_kimera_numbers(rig: StereoRig) -> None:
    assert rig.fx == pytest.approx(436.244, abs=1e-3)
    assert rig.fy == pytest.approx(436.244, abs=1e-3)
    assert rig.cx == pytest.approx(364.441, abs=1e-3)
    assert rig.cy == pytest.approx(256.952, abs=1e-3)
    assert rig.baseline == pytest.approx(0.110078, abs=1e-5)
    assert (rig.width, rig.height) == (752, 480)


def test_rectification_matches_kimera_on_euroc_numbers() -> None:
    _check_kimera_numbers(StereoRig.from_calibration(CAM0, CAM1))


def test_rectification_from_real_sensor_yaml(euroc_micro) -> None:
    cam0 = read_camera_yaml(euroc_micro / "mav0/cam0/sensor.yaml")
    cam1 = read_camera_yaml(euroc_micro / "mav0/cam1/sensor.yaml")
    _check_kimera_numbers(StereoRig.from_calibration(cam0, cam1))


def test_rectified_frames_are_row_aligned() -> None:
    """A 3D point projects to the same rectified row in both cameras, and the body pose of the
    rectified-left camera is T_B_cam0 composed with R1^T."""
    rig = StereoRig.from_calibration(CAM0, CAM1)
    rng = np.random.default_rng(0)
    p_rect = np.column_stack(
        [rng.uniform(-1, 1, 50), rng.uniform(-0.7, 0.7, 50), rng.uniform(1.5, 6, 50)]
    )
    p_body = p_rect @ rig.T_B_Lrect[:3, :3].T + rig.T_B_Lrect[:3, 3]
    # Through the raw cameras: left raw pixel -> rectify, right via R2/P2.
    p_c1 = (p_body - T_B_C1[:3, 3]) @ T_B_C1[:3, :3]  # T_C1_B applied to rows
    p_r = p_c1 @ rig.R2.T
    uR = rig.P2[0, 0] * p_r[:, 0] / p_r[:, 2] + rig.P2[0, 2]
    vR = rig.P2[1, 1] * p_r[:, 1] / p_r[:, 2] + rig.P2[1, 2]
    stereo = rig.project(p_rect)
    # p_r is in the rectified-right frame: shift by the baseline only.
    assert np.allclose(p_r, p_rect - [rig.baseline, 0, 0], atol=1e-9)
    assert np.allclose(stereo[:, 2], vR, atol=1e-9)
    assert np.allclose(stereo[:, 1], uR, atol=1e-9)
    assert np.allclose(rig.backproject(*stereo.T), p_rect, atol=1e-9)


def test_point_rectification_round_trip_and_image_maps() -> None:
    rig = StereoRig.from_calibration(CAM0, CAM1)
    rng = np.random.default_rng(1)
    raw = np.column_stack([rng.uniform(0, 751, 200), rng.uniform(0, 479, 200)])
    rect = rig.rectify_points_left(raw)
    assert np.abs(rig.unrectify_points_left(rect) - raw).max() < 1e-6
    # The remap tables agree with the point mapping: the rectified image at rect(p) shows raw p.
    mx = np.tile(np.arange(752, dtype=np.float32), (480, 1))  # each pixel holds its raw column
    rect_x = rig.rectify_left(mx)
    inside = (rect[:, 0] > 5) & (rect[:, 0] < 745) & (rect[:, 1] > 5) & (rect[:, 1] < 474)
    ui, vi = np.rint(rect[inside]).T.astype(int)
    # Nearest rectified pixel centre: off by at most half a pixel times the local scale (~1.2).
    assert np.abs(rect_x[vi, ui] - raw[inside, 0]).max() < 1.0
    assert rig.rectify_points_left(np.zeros((0, 2))).shape == (0, 2)


def test_image_rectification_samples_the_raw_pixel_of_each_rectified_pixel() -> None:
    """A rectified pixel's value is the raw image sampled where the point mapping
    (projectPoints, independent of the remap tables) puts it: within 1/64 px a coordinate, the
    fixed-point tables' rounding (float tables would be within 1e-4 px)."""
    rig = StereoRig.from_calibration(CAM0, CAM1)
    h, w = rig.height, rig.width
    mx = np.tile(np.arange(w, dtype=np.float32), (h, 1))  # each pixel holds its raw column
    my = np.tile(np.arange(h, dtype=np.float32)[:, None], (1, w))
    rng = np.random.default_rng(3)
    rect = np.column_stack([rng.integers(20, w - 20, 300), rng.integers(20, h - 20, 300)])
    raw = rig.unrectify_points_left(rect.astype(float))
    inside = (raw[:, 0] > 1) & (raw[:, 0] < w - 2) & (raw[:, 1] > 1) & (raw[:, 1] < h - 2)
    u, v = rect[inside].T
    # bilinear interpolation of a linear ramp is exact: the tables' own error is what is left
    assert np.abs(rig.rectify_left(mx)[v, u] - raw[inside, 0]).max() < 1 / 64 + 1e-3
    assert np.abs(rig.rectify_left(my)[v, u] - raw[inside, 1]).max() < 1 / 64 + 1e-3


def test_backproject_jacobian_matches_finite_differences() -> None:
    rig = StereoRig.from_calibration(CAM0, CAM1)
    s = np.array([[400.0, 380.0, 200.0], [100.0, 95.0, 420.0]])
    J = rig.backproject_jacobian(s)
    eps = 1e-6
    for k in range(3):
        ds = np.zeros(3)
        ds[k] = eps
        num = (rig.backproject(*(s + ds).T) - rig.backproject(*(s - ds).T)) / (2 * eps)
        assert np.allclose(J[:, :, k], num, rtol=1e-5, atol=1e-8)


def test_invalid_disparity_backprojects_to_nan() -> None:
    rig = StereoRig.from_calibration(CAM0, CAM1)
    p = rig.backproject(np.array([300.0]), np.array([np.nan]), np.array([200.0]))
    assert np.isnan(p).all()


def test_bad_calibrations_raise_data_error() -> None:
    small = CameraCalibration(T_B_C1, CAM1.intrinsics, CAM1.distortion, (640, 480), 20.0)
    with pytest.raises(DataError, match="resolution"):
        StereoRig.from_calibration(CAM0, small)
    with pytest.raises(DataError, match="zero baseline"):
        StereoRig.from_calibration(CAM0, CAM0)
    with pytest.raises(DataError, match="left"):
        StereoRig.from_calibration(CAM1, CAM0)
