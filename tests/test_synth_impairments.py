"""Impairments of synthetic datasets: each knob measured against its model or ground truth."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from chimera.core.geometry import make_pose, rotation_angle
from chimera.datasets import (
    EUROC_CAM0,
    EUROC_CAM1,
    EUROC_IMU,
    ImpairmentConfig,
    generate,
    load_impairments,
    make_scene,
    make_trajectory,
    scene_from_boxes,
    simulate_imu,
)
from chimera.datasets.impairments import (
    CalibrationImpairment,
    ExposureImpairment,
    exposure_flow,
    flatten_textures,
    motion_blur,
    sensor_expose,
    vignetting_map,
)
from chimera.datasets.renderer import ray_table, render_raw
from chimera.errors import ConfigError
from chimera.io.euroc import EurocDataset

SCALE = 0.2


def _digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    return generate(tmp_path_factory.mktemp("clean") / "room", "room", 1.0, 6, scale=SCALE).path


def test_none_preset_leaves_the_dataset_unchanged(clean, tmp_path):
    again = generate(
        tmp_path / "none", "room", 1.0, 6, scale=SCALE, impairments=load_impairments("none")
    ).path
    assert _digests(again) == _digests(clean)
    assert not (clean / "mav0/semantic0_clean").exists()
    assert not (clean / "semantics/labels_2d_quality.json").exists()
    with pytest.raises(ConfigError, match="unknown impairment preset"):
        load_impairments("foggy")


def test_exposure_gains_differ_between_cameras_as_written(clean, tmp_path):
    cfg = ImpairmentConfig(
        exposure=ExposureImpairment(
            drift_sigma=0.2, jump_rate_hz=2.0, jump_sigma=0.3, right_offset=-0.3
        )
    )
    out = generate(tmp_path / "ae", "room", 1.0, 6, scale=SCALE, impairments=cfg).path
    gains = np.loadtxt(out / "impairments_exposure.csv", delimiter=",", comments="#")[:, 1:]
    a, b = EurocDataset.open(out), EurocDataset.open(clean)
    measured = []
    for j in range(0, len(a), 4):
        fa, fb = a.frame(j), b.frame(j)
        ratios = []
        for k, (img, ref) in enumerate(((fa.left, fb.left), (fa.right, fb.right))):
            ok = (ref > 20) & (ref * gains[j, k] < 240)
            ratios.append(img[ok].astype(float).sum() / ref[ok].astype(float).sum())
        np.testing.assert_allclose(ratios, gains[j], rtol=0.02)
        measured.append(ratios[1] / ratios[0])
    # The cameras differ: cam1/cam0 brightness ratio follows the two independent AE processes.
    np.testing.assert_allclose(measured, gains[::4, 1] / gains[::4, 0], rtol=0.03)
    assert np.mean(measured) < 0.85 and np.ptp(gains[:, 0]) > 0.05


def test_vignetting_falloff():
    cam = EUROC_CAM0.scaled(0.5)
    v = vignetting_map(cam, 0.35)
    _, _, cx, cy = cam.intrinsics
    corners = [v[0, 0], v[0, -1], v[-1, 0], v[-1, -1]]
    assert min(corners) == pytest.approx(0.65, abs=1e-6) and max(corners) < 0.72
    assert v[round(cy), round(cx)] == pytest.approx(1.0, abs=1e-3)
    # Quadratic in the radius: half way to the farthest corner loses a quarter of 0.35.
    r_corner = max(
        math.hypot(x - cx, y - cy) for x in (0, cam.width - 1) for y in (0, cam.height - 1)
    )
    col = round(cx + r_corner / 2)
    assert v[round(cy), col] == pytest.approx(1 - 0.35 * ((col - cx) / r_corner) ** 2, abs=1e-5)


@pytest.mark.parametrize("level", [30.0, 120.0, 200.0])
def test_shot_and_read_noise_follow_the_model(level):
    radiance = np.full((400, 500), level, dtype=np.float32)
    gray = np.empty(radiance.shape, dtype=np.uint8)
    sensor_expose(radiance, np.ones_like(radiance), 2.0, 0.12, np.uint64(7), gray)
    expected = math.sqrt(2.0**2 + 0.12 * level + 1 / 12)  # + quantization
    assert gray.std() == pytest.approx(expected, rel=0.03)
    assert gray.mean() == pytest.approx(level, abs=0.05)


def _wall_scene():
    # An empty 12 x 12 x 6 m room: the camera looks at the x = 12 wall.
    return scene_from_boxes((12.0, 12.0, 6.0), [], seed=1)


def test_motion_blur_width_follows_body_speed():
    cam = EUROC_CAM0.scaled(0.5)
    table = ray_table(cam)
    # Camera 2 m from the x = 12 wall, looking along +x, moving sideways (its own x axis).
    R_wc = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T_mid = make_pose(R_wc, np.array([10.0, 6.0, 3.0]))
    _, depth, _ = render_raw(_wall_scene(), table, T_mid)
    fx = cam.intrinsics[0]
    h, w = depth.shape
    exposure = 0.02
    widths = []
    for speed in (2.0, 5.0):
        T_end, T_start = T_mid.copy(), T_mid.copy()
        T_end[:3, 3] += R_wc[:, 0] * speed * exposure / 2
        T_start[:3, 3] -= R_wc[:, 0] * speed * exposure / 2
        flow = exposure_flow(depth, table.rays, cam, T_mid, T_end)
        flow -= exposure_flow(depth, table.rays, cam, T_mid, T_start)
        centre = flow[h // 2 - 5 : h // 2 + 5, w // 2 - 5 : w // 2 + 5]
        expected = fx * speed * exposure / 2.0  # f v T / Z pixels, against the motion
        np.testing.assert_allclose(centre[..., 0], -expected, rtol=0.01)
        np.testing.assert_allclose(centre[..., 1], 0.0, atol=0.02)
        # Blurring a vertical step edge with that flow gives a ramp of the same width.
        step = np.zeros((h, w), dtype=np.float32)
        step[:, w // 2 :] = 100.0
        row = motion_blur(step, flow)[h // 2]
        ramp = np.count_nonzero((row > 0.5) & (row < 99.5))
        assert abs(ramp - expected) <= 1.5
        widths.append(ramp)
    assert widths[1] / widths[0] == pytest.approx(2.5, rel=0.2)


def test_textureless_faces_are_flat():
    scene = make_scene("room", 4)
    traj = make_trajectory(scene, 10.0, 4)
    table = ray_table(EUROC_CAM0.scaled(0.5))
    T = traj.pose(6.0) @ EUROC_CAM0.T_BS
    flat = flatten_textures(scene, 1.0, 4)
    assert np.all(flat.face_surface[6:, 1] == 0) and np.all(flat.face_surface[:6, 1] > 1)
    some = flatten_textures(scene, 0.3, 4)
    assert np.mean(some.face_surface[6:, 1] == 0) == pytest.approx(0.3, abs=0.05)

    def textured_fraction(s) -> float:
        radiance, _, labels = render_raw(s, table, T)
        inner = cv2.erode((labels >= 4).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        gx = np.abs(np.diff(radiance, axis=1))[:, :-1][inner[:, 1:-1]]
        return float(np.mean(gx > 1.0))

    assert textured_fraction(scene) > 0.5 and textured_fraction(flat) < 0.05


def test_calibration_error_in_the_written_yaml(clean, tmp_path):
    cal = CalibrationImpairment(
        focal_rel=0.01,
        principal_point_px=(2.0, -1.5),
        baseline_rel=0.02,
        extrinsic_rotation_deg=0.3,
    )
    out = generate(
        tmp_path / "cal", "room", 1.0, 6, scale=SCALE, impairments=ImpairmentConfig(calibration=cal)
    ).path
    ds = EurocDataset.open(out)
    true0, true1 = EUROC_CAM0.scaled(SCALE), EUROC_CAM1.scaled(SCALE)
    for written, true in ((ds.cam0, true0), (ds.cam1, true1)):
        fx, fy, cx, cy = written.intrinsics
        assert fx / true.intrinsics[0] == pytest.approx(1.01, abs=1e-12)
        assert fy / true.intrinsics[1] == pytest.approx(1.01, abs=1e-12)
        assert (cx - true.intrinsics[2], cy - true.intrinsics[3]) == pytest.approx((2.0, -1.5))
    baseline = np.linalg.norm(ds.cam1.T_BS[:3, 3] - ds.cam0.T_BS[:3, 3])
    true_baseline = np.linalg.norm(EUROC_CAM1.T_BS[:3, 3] - EUROC_CAM0.T_BS[:3, 3])
    assert baseline / true_baseline == pytest.approx(1.02, abs=1e-9)
    dR = EUROC_CAM1.T_BS[:3, :3].T @ ds.cam1.T_BS[:3, :3]
    assert math.degrees(float(rotation_angle(dR))) == pytest.approx(0.3, abs=1e-6)
    np.testing.assert_array_equal(ds.cam0.T_BS, EUROC_CAM0.T_BS)
    # Rendering used the true rig: images are those of the clean dataset.
    same = _digests(out).items() & _digests(clean).items()
    assert {k for k, _ in same if k.startswith("mav0/cam1/data/")} == {
        k for k in _digests(clean) if k.startswith("mav0/cam1/data/")
    }


def test_imu_noise_mismatch(tmp_path):
    cfg = ImpairmentConfig(imu_noise_scale=3.0)
    out = generate(tmp_path / "imu", "room", 4.0, 8, scale=0.1, impairments=cfg).path
    ds = EurocDataset.open(out)
    assert ds.imu.gyro_noise_density == EUROC_IMU.gyro_noise_density  # written: nominal
    raw = np.loadtxt(out / "mav0/imu0/data.csv", delimiter=",", comments="#")
    traj = make_trajectory(make_scene("room", 8), 4.0, 8)
    exact = simulate_imu(traj, np.arange(len(raw)) / 200.0, noise=False)
    for cols, ideal, density in (
        (slice(1, 4), exact.gyro, EUROC_IMU.gyro_noise_density),
        (slice(4, 7), exact.acc, EUROC_IMU.acc_noise_density),
    ):
        white = np.diff(raw[:, cols] - ideal, axis=0).std() / math.sqrt(2)
        assert white / (density * math.sqrt(200.0)) == pytest.approx(3.0, rel=0.05)


def test_difficult_preset_2d_miou(tmp_path):
    out = generate(
        tmp_path / "hard", "room", 10.0, 17, scale=0.2, impairments=load_impairments("difficult")
    ).path
    quality = json.loads((out / "semantics/labels_2d_quality.json").read_text())
    assert 0.65 <= quality["miou_2d"] <= 0.83
    # Independent recomputation from the written PNGs.
    counts = np.zeros((11, 11), dtype=np.int64)
    noisy = sorted((out / "mav0/semantic0/data").glob("*.png"))
    for p in noisy:
        a = cv2.imread(str(out / "mav0/semantic0_clean/data" / p.name), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        counts += np.bincount(a.ravel() * 11 + b.ravel(), minlength=121).reshape(11, 11)
    present = counts.sum(axis=1)[1:] > 0
    tp = np.diag(counts)[1:]
    iou = tp / (counts.sum(axis=0)[1:] + counts.sum(axis=1)[1:] - tp).clip(min=1)
    assert quality["miou_2d"] == pytest.approx(iou[present].mean(), abs=1e-12)
    # The clean copy is the renderer's labels from the ground-truth pose.
    ds = EurocDataset.open(out)
    traj = make_trajectory(make_scene("room", 17), 10.0, 17)
    T = traj.pose(ds.frame(120).t - ds.frame(0).t) @ EUROC_CAM0.T_BS
    _, _, labels = render_raw(make_scene("room", 17), ray_table(EUROC_CAM0.scaled(0.2)), T)
    clean = cv2.imread(str(out / "mav0/semantic0_clean/data" / noisy[120].name), -1)
    assert np.array_equal(clean, labels) and not np.array_equal(ds.frame(120).semantic, labels)
    assert (out / "impairments.yaml").read_text().count("vignetting: 0.35") == 1


def test_impaired_dataset_is_reproducible_from_the_cli(tmp_path):
    from chimera.cli import main

    knobs = tmp_path / "knobs.yaml"
    knobs.write_text(
        "vignetting: 0.3\nexposure_time_s: 0.01\nshot_noise_gain: 0.2\n"
        "exposure:\n  jump_rate_hz: 3.0\n  jump_sigma: 0.4\n"
        "labels:\n  blob_rate: 2.0\n  region_confusion_prob: 0.5\n"
    )
    digests = []
    for name in ("a", "b"):
        args = ["synth", str(tmp_path / name), "--duration", "0.5", "--seed", "9"]
        with pytest.raises(SystemExit) as e:
            main([*args, "--scale", "0.2", "--impair-config", str(knobs)])
        assert e.value.code == 0
        digests.append(_digests(tmp_path / name))
    assert digests[0] == digests[1]
    written = load_impairments(path=tmp_path / "a/impairments.yaml")  # reusable as --impair-config
    assert written.vignetting == 0.3 and written.labels.blob_rate == 2.0
    assert written.exposure.jump_sigma == 0.4 and written.read_noise_sigma == 1.5
