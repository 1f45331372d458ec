"""Synthetic scenes, camera optics and the ray caster, checked against independent geometry."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from chimera.core.geometry import make_pose
from chimera.datasets import (
    EUROC_CAM0,
    EUROC_CAM1,
    LABEL_ID,
    LABELS,
    make_scene,
    make_trajectory,
    render,
    scene_from_boxes,
)

SMALL = EUROC_CAM0.scaled(0.25)
# cam0 looking along +x with its image x axis along -y and image y axis down (-z).
R_LOOK_X = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def test_projection_matches_opencv():
    rng = np.random.default_rng(0)
    pts = np.column_stack(
        [rng.uniform(-2, 2, 200), rng.uniform(-1.5, 1.5, 200), rng.uniform(1.5, 5, 200)]
    )
    for cam in (EUROC_CAM0, EUROC_CAM1):
        ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, np.array(cam.distortion))
        np.testing.assert_allclose(cam.project(pts), ref[:, 0], atol=1e-9)


def test_pixel_rays_reproject_to_their_pixels():
    rays = EUROC_CAM0.pixel_rays()
    uv = EUROC_CAM0.project(np.dstack([rays, np.ones(rays.shape[:2])]))
    grid = np.dstack(np.meshgrid(np.arange(752.0), np.arange(480.0)))
    assert np.abs(uv - grid).max() < 1e-6


def test_depth_of_fronto_parallel_wall_is_constant():
    """Depth is along the optical axis: a wall facing the camera has the same depth everywhere."""
    scene = scene_from_boxes((6.0, 20.0, 20.0), [])
    T = make_pose(R_LOOK_X, np.array([2.25, 10.0, 10.0]))
    gray, depth, labels = render(scene, SMALL, T)
    np.testing.assert_allclose(depth, 3.75, rtol=1e-6)
    assert np.all(labels == LABEL_ID["wall"])
    assert gray.std() > 25  # textured, high contrast


def test_rendered_depth_reprojects_onto_known_box():
    """A box in front of the camera: rendered depth and labels agree with the box geometry."""
    box = ((4.0, 1.5, 0.5), (4.6, 2.5, 1.5))
    scene = scene_from_boxes((10.0, 4.0, 3.0), [(*box, LABEL_ID["crate"])])
    T = make_pose(R_LOOK_X, np.array([1.0, 2.0, 1.0]))
    _, depth, labels = render(scene, SMALL, T)
    # The box face x = 4 is 3 m ahead: every pixel that sees it has depth exactly 3.
    on_box = labels == LABEL_ID["crate"]
    assert on_box.sum() > 200
    np.testing.assert_allclose(depth[on_box], 3.0, rtol=1e-6)
    # Project the face's corners: the labelled region is the quad between them.
    corners = np.array([[4.0, y, z] for y in box[0][1:2] + box[1][1:2] for z in (0.5, 1.5)])
    cam = (corners - T[:3, 3]) @ T[:3, :3]
    uv = SMALL.project(cam)
    u0, u1 = uv[:, 0].min(), uv[:, 0].max()
    v0, v1 = uv[:, 1].min(), uv[:, 1].max()
    vs, us = np.nonzero(on_box)
    assert u0 - 1.5 <= us.min() and us.max() <= u1 + 1.5
    assert v0 - 1.5 <= vs.min() and vs.max() <= v1 + 1.5
    centre = np.round(SMALL.project((np.array([4.0, 2.0, 1.0]) - T[:3, 3]) @ T[:3, :3]))
    assert on_box[int(centre[1]), int(centre[0])]


@pytest.mark.parametrize("name", ["room", "warehouse"])
def test_rendered_points_lie_on_scene_surfaces(name):
    scene = make_scene(name, 0)
    traj = make_trajectory(scene, 20.0, 0)
    rays = SMALL.pixel_rays()
    for t in (0.0, 7.0, 14.0):
        T = traj.pose(t) @ SMALL.T_BS
        gray, depth, labels = render(scene, SMALL, T)
        assert np.all(depth > 0) and np.all(labels > 0)
        cam = np.dstack([rays, np.ones(depth.shape)]) * depth[..., None]
        world = cam[::2, ::2].reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
        assert scene.distance_to_obstacles(world).max() < 1e-4
        assert gray.std() > 30


def test_gt_points_cover_surfaces_on_a_2cm_grid():
    scene = make_scene("room", 0)
    points, labels = scene.gt_points()
    assert points.dtype == np.float32 and labels.dtype == np.uint8
    assert set(np.unique(labels)) <= {i for i, _, _ in LABELS[1:]}
    sample = points[:: max(1, len(points) // 3000)].astype(float)
    assert scene.distance_to_obstacles(sample).max() < 1e-5  # on a surface, not in free space
    # Neighbours 2 cm apart: the ~2 cm surface grid.
    spacing, _ = cKDTree(points).query(sample.astype(np.float32), k=2)
    assert 0.015 < np.median(spacing[:, 1]) < 0.025
    # Floor under a cabinet is not a surface anyone can see: it is dropped.
    cab = np.flatnonzero(scene.box_label == LABEL_ID["cabinet"])[0]
    lo, hi = scene.box_min[cab], scene.box_max[cab]
    floor = points[labels == LABEL_ID["floor"]]
    inside = np.all((floor[:, :2] > lo[:2] + 0.02) & (floor[:, :2] < hi[:2] - 0.02), axis=1)
    assert not inside.any()
    assert 250 < len(points) * 0.02**2 < 800  # m^2: plausible for a furnished 10x8x4 m room


def test_gt_point_count_matches_exposed_area():
    """Shell 4x3x2.5 m, a crate on the floor and a floating box: exact exposed areas."""
    crate = ((1.0, 1.0, 0.0), (1.6, 1.4, 0.5), LABEL_ID["crate"])
    floating = ((2.5, 1.0, 1.0), (2.9, 1.2, 1.3), LABEL_ID["box"])
    scene = scene_from_boxes((4.0, 3.0, 2.5), [crate, floating])
    points, labels = scene.gt_points(spacing=0.02)
    count = {name: int((labels == LABEL_ID[name]).sum()) for name in ("floor", "crate", "box")}
    per_m2 = 1 / 0.02**2
    assert count["floor"] == round((4.0 * 3.0 - 0.6 * 0.4) * per_m2)
    assert count["crate"] == round((0.6 * 0.4 + 2 * 0.5 * (0.6 + 0.4)) * per_m2)
    assert count["box"] == round(2 * (0.4 * 0.2 + 0.4 * 0.3 + 0.2 * 0.3) * per_m2)
    on_box = points[labels == LABEL_ID["box"]]
    lo, hi = np.array(floating[0], np.float32), np.array(floating[1], np.float32)
    assert np.all((on_box >= lo) & (on_box <= hi))
    on_face = np.isclose(on_box, lo, atol=1e-6) | np.isclose(on_box, hi, atol=1e-6)
    assert np.all(on_face.sum(axis=1) == 1)  # exactly one coordinate on a face plane


def test_scenes_are_seeded():
    a, b = make_scene("warehouse", 1), make_scene("warehouse", 1)
    assert np.array_equal(a.box_min, b.box_min) and np.array_equal(a.face_seed, b.face_seed)
    c = make_scene("warehouse", 2)
    assert a.n_boxes != c.n_boxes or not np.array_equal(a.box_min, c.box_min)


def test_textures_do_not_repeat():
    """Two patches of the same wall, 1.5 m apart, look different (normalized correlation)."""
    scene = scene_from_boxes((6.0, 20.0, 20.0), [])
    g1, _, _ = render(scene, SMALL, make_pose(R_LOOK_X, np.array([4.0, 8.0, 10.0])))
    g2, _, _ = render(scene, SMALL, make_pose(R_LOOK_X, np.array([4.0, 9.5, 10.0])))
    a = g1[40:80, 70:120].astype(float)
    b = g2[40:80, 70:120].astype(float)
    ncc = ((a - a.mean()) * (b - b.mean())).mean() / (a.std() * b.std())
    assert abs(ncc) < 0.3
    corners = cv2.goodFeaturesToTrack(
        render(scene, EUROC_CAM0, make_pose(R_LOOK_X, np.array([3.0, 8.0, 10.0])))[0], 500, 0.01, 8
    )
    assert len(corners) >= 300


def test_noise_is_seeded():
    scene = make_scene("room", 0)
    T = make_trajectory(scene, 5.0, 0).pose(0.0) @ SMALL.T_BS
    a = render(scene, SMALL, T, noise_sigma=1.5, noise_seed=7)[0]
    assert np.array_equal(a, render(scene, SMALL, T, noise_sigma=1.5, noise_seed=7)[0])
    b = render(scene, SMALL, T, noise_sigma=1.5, noise_seed=8)[0]
    diff = a.astype(int) - b.astype(int)
    assert 1.5 < diff.std() < 2.6  # two independent sigma-1.5 noises: sqrt(2) * 1.5


def _predicted_pixels(cam_from, cam_to, T_w_from, T_w_to, uv, depth):
    """Where pixels ``uv`` (with depth in the 'from' camera) appear in the 'to' camera."""
    xn = cam_from.undistort((uv - cam_from.intrinsics[2:]) / cam_from.intrinsics[:2])
    p = np.column_stack([xn * depth[:, None], depth])
    world = p @ T_w_from[:3, :3].T + T_w_from[:3, 3]
    return cam_to.project((world - T_w_to[:3, 3]) @ T_w_to[:3, :3])


@pytest.mark.parametrize("pair", ["temporal", "stereo"])
def test_klt_tracks_agree_with_ground_truth_geometry(pair):
    """Optical flow measured on the images matches the flow predicted from depth and poses:
    images, poses, intrinsics, distortion and both extrinsics are mutually consistent."""
    scene = make_scene("room", 1)
    traj = make_trajectory(scene, 20.0, 1)
    t = 9.0
    T0 = traj.pose(t) @ EUROC_CAM0.T_BS
    left, depth, _ = render(scene, EUROC_CAM0, T0, noise_sigma=1.5, noise_seed=1)
    if pair == "temporal":
        cam_to, T1 = EUROC_CAM0, traj.pose(t + 0.05) @ EUROC_CAM0.T_BS
    else:
        cam_to, T1 = EUROC_CAM1, traj.pose(t) @ EUROC_CAM1.T_BS
    other = render(scene, cam_to, T1, noise_sigma=1.5, noise_seed=2)[0]
    corners = cv2.goodFeaturesToTrack(left, 400, 0.01, 10).reshape(-1, 2)
    tracked, status, _ = cv2.calcOpticalFlowPyrLK(
        left, other, corners.astype(np.float32), None, winSize=(21, 21), maxLevel=3
    )
    ok = status.ravel() == 1
    ij = np.rint(corners).astype(int)
    z = depth[ij[:, 1], ij[:, 0]].astype(float)
    predicted = _predicted_pixels(EUROC_CAM0, cam_to, T0, T1, corners, z)
    err = np.linalg.norm(tracked.reshape(-1, 2) - predicted, axis=1)[ok]
    assert ok.mean() > 0.9
    assert np.median(err) < 0.2 and np.mean(err < 1.0) > 0.9


def test_texture_prefiltering_approximates_supersampling():
    """A quarter-size render is closer to the box-filtered full-size render than point sampling
    the full-size render is: the footprint prefilter removes aliasing instead of adding it."""
    from chimera.datasets.renderer import ray_table, render_raw

    scene = make_scene("warehouse", 0)
    T = make_trajectory(scene, 10.0, 0).pose(5.0) @ EUROC_CAM0.T_BS
    big = render_raw(scene, ray_table(EUROC_CAM0), T)[0]
    small = render_raw(scene, ray_table(SMALL), T)[0]
    reference = cv2.resize(big, (SMALL.width, SMALL.height), interpolation=cv2.INTER_AREA)
    prefiltered = np.abs(small - reference).mean()
    point_sampled = np.abs(big[1::4, 1::4] - reference).mean()
    assert prefiltered < 0.7 * point_sampled
    assert abs(small.mean() - reference.mean()) < 1.0  # fading keeps the mean brightness


def test_revisited_places_look_alike_and_other_places_do_not():
    """Loop closures exist: after one lap, ORB matches the first view; a view 7 s later doesn't."""
    scene = make_scene("room", 0)
    traj = make_trajectory(scene, 40.0, 0)
    t = np.arange(0.0, 40.0, 0.05)
    pos = traj.state(t).position
    t1 = 6.0
    later = np.flatnonzero(t > t1 + 15.0)
    t2 = t[later[np.argmin(np.linalg.norm(pos[later] - traj.state(t1).position, axis=1))]]
    orb = cv2.ORB_create(1000)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def descriptors(tt: float) -> np.ndarray:
        gray = render(scene, EUROC_CAM0, traj.pose(tt) @ EUROC_CAM0.T_BS, 1.5, round(tt * 20))[0]
        return orb.detectAndCompute(gray, None)[1]

    def good(a: np.ndarray, b: np.ndarray) -> int:
        return sum(m.distance < 0.8 * n.distance for m, n in matcher.knnMatch(a, b, k=2))

    first = descriptors(t1)
    assert good(first, descriptors(t2)) > 300
    assert good(first, descriptors(t1 + 7.0)) < 60
