"""Stereo frontend on rendered sequences with ground truth, and on real EuRoC frames."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from chimera.core.geometry import invert_pose, make_pose, so3_exp
from chimera.errors import DataError
from chimera.vio.camera import StereoRig
from chimera.vio.config import FrontendConfig
from chimera.vio.frontend import FrontendOutput, StereoFrontend, TrackingStatus
from pose_checks import assert_pose_close

SCALE = 0.5  # half-resolution EuRoC rig keeps rendering fast
HALF_RES = FrontendConfig(max_features=200, min_distance_px=10, klt_window=15, klt_max_level=2)


@dataclass
class Sequence:
    rig: StereoRig
    stamps_ns: np.ndarray
    T_W_B: np.ndarray  # (K, 4, 4)
    left: list[np.ndarray]
    right: list[np.ndarray]
    depth: list[np.ndarray]  # raw cam0 depth, metres

    def R_body_prev_cur(self, k: int) -> np.ndarray | None:
        if k == 0:
            return None
        return self.T_W_B[k - 1, :3, :3].T @ self.T_W_B[k, :3, :3]

    def T_W_Lrect(self, k: int) -> np.ndarray:
        return self.T_W_B[k] @ self.rig.T_B_Lrect


def _render_sequence(times: np.ndarray, static: bool = False) -> Sequence:
    renderer = pytest.importorskip("chimera.datasets.renderer")
    from chimera.datasets.camera_model import EUROC_CAM0, EUROC_CAM1
    from chimera.datasets.scene import make_scene
    from chimera.datasets.trajectory import make_trajectory

    cam0, cam1 = EUROC_CAM0.scaled(SCALE), EUROC_CAM1.scaled(SCALE)
    rig = StereoRig.from_calibration(cam0, cam1)
    scene = make_scene("room", 0)
    traj = make_trajectory(scene, 40.0, 0)
    poses = traj.pose(times)
    left, right, depth = [], [], []
    rng = np.random.default_rng(7)
    clean: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    for T in poses:
        if clean is None or not static:  # a static camera sees the same image, new noise
            img_l, d, _ = renderer.render(scene, cam0, T @ cam0.T_BS, 0.0)
            img_r, _, _ = renderer.render(scene, cam1, T @ cam1.T_BS, 0.0)
            clean = (img_l, img_r, d)
        left.append(_noisy(clean[0], rng))
        right.append(_noisy(clean[1], rng))
        depth.append(clean[2])
    stamps = np.rint(np.asarray(times) * 1e9).astype(np.int64)
    return Sequence(rig, stamps, poses, left, right, depth)


def _noisy(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def moving() -> Sequence:
    return _render_sequence(3.5 + 0.05 * np.arange(20))


def _run(
    seq: Sequence, frontend: StereoFrontend, use_imu: bool = True, frames: range | None = None
) -> list[tuple[int, FrontendOutput]]:
    outs = []
    prev = None
    for k in frames if frames is not None else range(len(seq.stamps_ns)):
        R = None
        if use_imu and prev is not None:
            R = seq.T_W_B[prev, :3, :3].T @ seq.T_W_B[k, :3, :3]
        outs.append((k, frontend.process(int(seq.stamps_ns[k]), seq.left[k], seq.right[k], R)))
        prev = k
    return outs


def _keyframes(outs):
    return [(k, o) for k, o in outs if o.is_keyframe]


def _check_depth(seq: Sequence, k: int, out: FrontendOutput) -> np.ndarray:
    """Relative depth error of the emitted stereo points against the rendered depth map,
    for points away from depth discontinuities."""
    rig = seq.rig
    ok = ~np.isnan(out.points_cam[:, 2])
    p_raw = out.points_cam[ok] @ rig.R1  # rectified-left -> raw cam0 frame
    px = out.keypoints_raw[ok]
    depth = seq.depth[k]
    xi = np.clip(np.rint(px).astype(int), 1, [depth.shape[1] - 2, depth.shape[0] - 2])
    nb = np.stack([depth[xi[:, 1] + dy, xi[:, 0] + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    smooth = (nb.min(0) > 0) & (np.ptp(nb, axis=0) < 0.03 * nb.mean(0))
    z_true = cv2.remap(
        depth,
        px[:, 0].astype(np.float32)[None],
        px[:, 1].astype(np.float32)[None],
        cv2.INTER_LINEAR,
    )[0]
    return (np.abs(p_raw[:, 2] - z_true) / z_true)[smooth]


def test_tracks_stereo_and_ransac_on_rendered_motion(moving: Sequence) -> None:
    fe = StereoFrontend(moving.rig, HALF_RES)
    outs = _run(moving, fe)
    kfs = _keyframes(outs)
    stamps = [o.stamp_ns for _, o in kfs]
    assert 4 <= len(kfs) <= 6
    assert np.all(np.diff(stamps) >= 0.2e9 - 1)
    # KLT keeps nearly every track from frame to frame.
    carried = [
        o.n_tracked / max(len(outs[i - 1][1].landmark_ids), 1)
        for i, (_, o) in enumerate(outs)
        if i > 0
    ]
    assert np.median(carried) > 0.9
    for (k0, o0), (k1, o1) in itertools.pairwise(kfs):
        assert o1.mono_status is TrackingStatus.VALID
        assert o1.stereo_status is TrackingStatus.VALID
        assert o1.n_mono_inliers > 0.9 * o1.n_tracked
        # Relative pose against ground truth (rectified-left frames).
        T_true = invert_pose(moving.T_W_Lrect(k0)) @ moving.T_W_Lrect(k1)
        T_est = make_pose(o1.R_lkf_cur, o1.t_lkf_cur)
        assert_pose_close(T_est, T_true, max_deg=1e-3, max_m=0.005)  # of ~0.17 m
        # Landmarks seen by both keyframes land on the same world point.
        common, i0, i1 = np.intersect1d(o0.landmark_ids, o1.landmark_ids, return_indices=True)
        assert len(common) > 0.5 * len(o1.landmark_ids)
        w0 = o0.points_cam[i0] @ moving.T_W_Lrect(k0)[:3, :3].T + moving.T_W_Lrect(k0)[:3, 3]
        w1 = o1.points_cam[i1] @ moving.T_W_Lrect(k1)[:3, :3].T + moving.T_W_Lrect(k1)[:3, 3]
        gap = np.linalg.norm(w0 - w1, axis=1)
        gap = gap[~np.isnan(gap)]
        assert np.median(gap) < 0.05
    for k, o in kfs:
        assert o.n_stereo_inliers > 0.6 * len(o.landmark_ids)
        err = _check_depth(moving, k, o)
        assert len(err) > 50
        assert np.median(err) < 0.015
        assert np.mean(err < 0.1) > 0.95
        assert len(np.unique(o.landmark_ids)) == len(o.landmark_ids)


def test_without_imu_uses_five_point_and_arun(moving: Sequence) -> None:
    fe = StereoFrontend(moving.rig, HALF_RES)
    kfs = _keyframes(_run(moving, fe, use_imu=False))
    for (k0, _), (k1, o1) in itertools.pairwise(kfs):
        assert o1.mono_status is TrackingStatus.VALID
        assert o1.stereo_status is TrackingStatus.VALID
        T_true = invert_pose(moving.T_W_Lrect(k0)) @ moving.T_W_Lrect(k1)
        T_est = make_pose(o1.R_lkf_cur, o1.t_lkf_cur)
        assert_pose_close(T_est, T_true, max_deg=0.15, max_m=0.01)


def test_dropped_frames_keep_tracking_with_rotation_prediction(moving: Sequence) -> None:
    fe = StereoFrontend(moving.rig, HALF_RES)
    outs = _run(moving, fe, frames=range(0, 20, 3))  # 2 of every 3 frames dropped
    tracked = [
        o.n_tracked / len(outs[i - 1][1].landmark_ids) for i, (_, o) in enumerate(outs) if i > 0
    ]
    assert np.median(tracked) > 0.7
    assert all(o.mono_status is TrackingStatus.VALID for _, o in _keyframes(outs)[1:])


def test_missing_right_image_and_blank_frames(moving: Sequence) -> None:
    fe = StereoFrontend(moving.rig, HALF_RES)
    seq = moving
    blank = np.full_like(seq.left[0], 128)
    outs = []
    for k in range(20):
        R = seq.R_body_prev_cur(k)
        if 6 <= k < 12:  # textureless frames (lens covered): no features at all
            left, right = blank, blank
        else:
            left, right = seq.left[k], (None if k == 4 else seq.right[k])
        outs.append(fe.process(int(seq.stamps_ns[k]), left, right, R))
    assert outs[4].is_keyframe and outs[4].stereo_status is TrackingStatus.DISABLED
    assert np.isnan(outs[4].stereo_meas[:, 1]).all() and len(outs[4].landmark_ids) > 50
    assert outs[4].right_rect is None and outs[4].left_rect.shape == seq.left[4].shape
    assert outs[0].right_rect.shape == seq.right[0].shape
    assert all(o.left_rect is None and o.right_rect is None for o in outs if not o.is_keyframe)
    assert outs[6].is_keyframe  # tracks lost: immediate keyframe
    blank_kfs = [o for o in outs[6:12] if o.is_keyframe]
    assert all(o.mono_status is TrackingStatus.FEW_MATCHES for o in blank_kfs)
    assert all(len(o.landmark_ids) == 0 for o in outs[6:12])
    # Texture returns: features are re-detected at the next keyframe and tracked again.
    recovered = [o for o in outs[12:] if o.is_keyframe]
    assert recovered and recovered[0].n_new_features > 100
    assert recovered[-1].n_stereo_inliers > 50
    assert len(outs[-1].landmark_ids) > 100


def test_static_camera_reports_low_disparity_and_waits() -> None:
    seq = _render_sequence(0.5 + 0.05 * np.arange(12), static=True)  # trajectory rests here
    fe = StereoFrontend(seq.rig, HALF_RES)
    kfs = _keyframes(_run(seq, fe))
    assert [k for k, _ in kfs] == [0, 4]
    assert kfs[1][1].mono_status is TrackingStatus.LOW_DISPARITY
    assert np.linalg.norm(kfs[1][1].t_lkf_cur) < 0.01


def test_max_keyframe_interval_and_forced_keyframes(moving: Sequence) -> None:
    fe = StereoFrontend(
        moving.rig,
        HALF_RES.model_copy(
            update={"min_keyframe_interval_s": 10.0, "max_keyframe_interval_s": 0.3}
        ),
    )
    kfs = [k for k, _ in _keyframes(_run(moving, fe, frames=range(8)))]
    assert kfs == [0, 6]
    fe.force_keyframe()
    assert fe.process(int(moving.stamps_ns[8]), moving.left[8], moving.right[8], None).is_keyframe


def test_bad_images_raise_data_error(moving: Sequence) -> None:
    fe = StereoFrontend(moving.rig, HALF_RES)
    with pytest.raises(DataError, match="expected"):
        fe.process(0, np.zeros((10, 10), np.uint8), None, None)
    with pytest.raises(DataError, match="uint8"):
        fe.process(0, moving.left[0].astype(np.float32), None, None)


def test_real_euroc_frames(euroc_micro) -> None:
    from chimera.io.euroc import EurocDataset

    ds = EurocDataset.open(euroc_micro)
    rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
    fe = StereoFrontend(rig)
    # The sequence starts nearly at rest: the mean gyro over 2 s is the bias.
    bias = ds.imu_gyro[:400].mean(axis=0)
    R_BI = ds.imu.T_BS[:3, :3]
    prev_stamp = None
    outs = []
    for k in range(30):
        f = ds.frame(k)
        R = None
        if prev_stamp is not None:
            R = np.eye(3)
            stamps = np.concatenate([[prev_stamp], f.imu_stamps_ns])
            for w, dt in zip(f.imu_gyro, np.diff(stamps) * 1e-9, strict=True):
                R = R @ so3_exp(R_BI @ (w - bias) * dt)
        outs.append(fe.process(f.stamp_ns, f.left, f.right, R))
        prev_stamp = f.stamp_ns
    kfs = [o for o in outs if o.is_keyframe]
    assert len(kfs) >= 3
    assert np.median([o.n_tracked / 300 for o in outs[1:]]) > 0.9
    for o in kfs[1:]:
        assert o.mono_status in (TrackingStatus.VALID, TrackingStatus.LOW_DISPARITY)
        assert o.n_mono_inliers > 0.9 * o.n_tracked
    for o in kfs:
        assert o.n_stereo_inliers > 0.6 * len(o.landmark_ids)
        z = o.points_cam[~np.isnan(o.points_cam[:, 2]), 2]
        assert np.all((z > 0.3) & (z < 15.5))
        assert np.mean((z > 0.5) & (z < 10)) > 0.95
        raw = o.keypoints_raw
        assert np.all((raw >= 0) & (raw < [752, 480]))


def test_wrong_gyro_bias_falls_back_to_vision(moving: Sequence) -> None:
    """A 0.1 rad/s gyro bias (unknown before initialization) turns the IMU rotation into a
    ~1 deg error per keyframe; the 2-point RANSAC would then kill good tracks. The frontend
    notices the low inlier ratio and uses 5-point + Arun instead."""
    fe = StereoFrontend(moving.rig, HALF_RES)
    bias_rot = so3_exp(np.array([0.0, 0.0, 0.1 * 0.05]))  # body z, per 50 ms frame
    outs = []
    for k in range(20):
        R = moving.R_body_prev_cur(k)
        outs.append(
            fe.process(
                int(moving.stamps_ns[k]),
                moving.left[k],
                moving.right[k],
                None if R is None else R @ bias_rot,
            )
        )
    kfs = [(k, o) for k, o in zip(range(20), outs, strict=True) if o.is_keyframe]
    for (k0, _), (k1, o1) in itertools.pairwise(kfs):
        assert o1.mono_status is TrackingStatus.VALID
        assert o1.n_mono_inliers > 0.9 * o1.n_tracked
        T_true = invert_pose(moving.T_W_Lrect(k0)) @ moving.T_W_Lrect(k1)
        T_est = make_pose(o1.R_lkf_cur, o1.t_lkf_cur)
        assert_pose_close(T_est, T_true, max_deg=0.15, max_m=0.01)


def test_old_tracks_expire_gradually(moving: Sequence) -> None:
    """All first-keyframe features reach the age limit together; they are retired a few per
    keyframe so no keyframe loses every multi-view landmark at once."""

    def continuing(cap: int) -> tuple[list[int], list[int]]:
        cfg = HALF_RES.model_copy(
            update={"max_track_age_keyframes": 2, "max_expired_tracks_per_keyframe": cap}
        )
        kfs = _keyframes(_run(moving, StereoFrontend(moving.rig, cfg)))
        first_ids = set(kfs[0][1].landmark_ids.tolist())
        alive = [len(first_ids & set(o.landmark_ids.tolist())) for _, o in kfs]
        return alive, [len(o.landmark_ids) - o.n_new_features for _, o in kfs[1:]]

    alive, cont = continuing(40)
    assert min(cont) > 100  # every keyframe keeps many tracks with earlier observations
    assert alive[-1] < 0.5 * alive[1]  # the old ones do expire, at most ~40 per keyframe
    assert np.all(-np.diff(alive)[1:] <= 40 + 30)  # (+ tracks leaving the view)
    _, cont_all_at_once = continuing(10_000)
    assert cont_all_at_once[1] < 40
