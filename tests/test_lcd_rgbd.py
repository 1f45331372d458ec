"""Loop closure on RGB-D frames: depth-backed verification, scored on real 7-Scenes frames."""

import numpy as np
import pytest

from chimera.core.geometry import invert_pose
from chimera.errors import DataError
from chimera.lcd.evaluation import pose_error, view_overlap
from chimera.lcd.rgbd import RgbdFolder, RgbdLoopDetector, depth_at
from chimera.vio.camera import StereoRig

SEVEN_SCENES = ("rgbd_tsdf", "7scenes_tsdf_fusion_python_every5th")


def test_depth_at_takes_the_window_median_and_refuses_depth_edges() -> None:
    depth = np.full((40, 40), 2.0)
    depth[:, 20:] = 3.0  # a step edge at column 20
    depth[5, 5] = np.nan  # one hole: the median of the others stands
    pts = np.array([[5.0, 5.0], [30.0, 10.0], [20.0, 10.0], [0.0, 0.0]])
    z = depth_at(depth, pts)
    assert z[0] == 2.0 and z[1] == 3.0
    assert np.isnan(z[2])  # across the edge
    assert z[3] == 2.0  # clamped inside the image
    assert np.isnan(depth_at(np.full((10, 10), np.nan), pts[:1]))[0]


def test_virtual_stereo_points_are_the_depth_backprojection() -> None:
    K = np.array([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]])
    rig = StereoRig.pinhole(K, 640, 480, baseline=0.6)
    u, v, z = np.array([100.0, 500.0]), np.array([50.0, 400.0]), np.array([1.5, 4.0])
    P = rig.backproject(u, u - rig.fx_baseline / z, v)
    np.testing.assert_allclose(P, np.column_stack([(u - 320) * z / 585, (v - 240) * z / 585, z]))
    np.testing.assert_allclose(rig.rectify_left(np.eye(480, 640, dtype=np.uint8)), np.eye(480, 640))


def test_folder_errors_name_the_file(tmp_path) -> None:
    with pytest.raises(DataError, match=r"camera-intrinsics\.txt"):
        RgbdFolder.open(tmp_path)
    (tmp_path / "camera-intrinsics.txt").write_text("585 0 320\n0 585 240\n0 0 1\n")
    with pytest.raises(DataError, match="no frame"):
        RgbdFolder.open(tmp_path)
    (tmp_path / "frame-000000.color.jpg").write_bytes(b"")
    (tmp_path / "frame-000000.pose.txt").write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(DataError, match=r"frame-000000\.pose\.txt: pose is not a rigid"):
        RgbdFolder.open(tmp_path)


@pytest.fixture(scope="module")
def seven_scenes(shared_data):
    return RgbdFolder.open(shared_data(*SEVEN_SCENES))


def test_seven_scenes_reader(seven_scenes) -> None:
    f = seven_scenes
    assert len(f.frames) == 200 and f.frames[-1].number == 995
    assert f.frames[-1].stamp == pytest.approx(995 / 30)
    np.testing.assert_allclose(f.K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    R = f.frames[0].T_world_cam[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    d = f.depth_m(0)
    assert d.shape == (480, 640) and 0.5 < np.nanmedian(d) < 4.0
    assert f.gray(0).shape == (480, 640)


# measured on every 4th frame: 10 loops, 9 correct (the other is 3.4 cm / 5.7 degrees off, a
# real revisit just past the 5 degree bound); all 200 frames: 43 loops, 42 correct
MIN_LOOPS, MIN_PRECISION = 6, 0.8


def test_seven_scenes_loops_are_correct(seven_scenes) -> None:
    """Every 4th frame (1.5 Hz) of the real sequence: the loops found are real revisits, their
    relative poses within centimetres of the ground truth."""
    f = seven_scenes
    idx = range(0, len(f.frames), 4)
    det = RgbdLoopDetector(f.K, 640, 480)
    depth = {i: f.depth_m(i) for i in idx}
    loops = [
        lp
        for i in idx
        if (lp := det.add_rgbd_keyframe(i, f.frames[i].stamp, f.gray(i), depth[i])) is not None
    ]
    correct = 0
    for lp in loops:
        q, m = lp.query_id, lp.match_id
        T_q, T_m = f.frames[q].T_world_cam, f.frames[m].T_world_cam
        dt, dr = pose_error(invert_pose(T_m) @ T_q, lp.T_match_query)
        correct += view_overlap(depth[q], depth[m], f.K, T_q, T_m) >= 0.3 and dt < 0.3 and dr < 5
        assert dt < 0.1 and dr < 8.0
    assert len(loops) >= MIN_LOOPS
    assert correct / len(loops) >= MIN_PRECISION
