"""``chimera map`` end to end on a tiny EuRoC box room seen through a distorted cam0."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from chimera.cli import app
from chimera.core.geometry import matrix_to_quat_wxyz
from chimera.core.trajectory import Trajectory
from chimera.io.ply import read_ply
from chimera.io.tum import write_tum
from semantics_scenes import box_distance, look_at, render_box_inside
from tiny_euroc import CAM0_T_BS, D0, HEIGHT, K0, WIDTH, write_tiny_euroc

LO, HI = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.4])
N_FRAMES = 12
FACE_LABEL = np.array([1, 1, 1, 1, 2, 3])  # walls, floor, ceiling


def _raw_pixel_rays() -> np.ndarray:
    """z = 1 rays of raw pixels: invert radial-tangential distortion by fixed-point iteration."""
    fx, fy, cx, cy = K0
    k1, k2, p1, p2 = D0
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    xd, yd = (u - cx) / fx, (v - cy) / fy
    x, y = xd.copy(), yd.copy()
    for _ in range(100):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return np.dstack([x, y, np.ones_like(x)])


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray, np.ndarray]:
    """Tiny dataset; returns its root, the frame stamps [ns] and the body poses."""
    t = write_tiny_euroc(tmp_path_factory.mktemp("room") / "ds", n_frames=N_FRAMES)
    mav0 = t.root / "mav0"
    rays = _raw_pixel_rays()
    center = np.array([0.3, -0.2, 1.2])
    poses = []
    for k, stamp in enumerate(t.frame_stamps):
        a = 2 * np.pi * k / N_FRAMES
        T_wc = look_at(center, center + np.array([np.cos(a), np.sin(a), -0.25]))
        depth, face = render_box_inside(T_wc, LO, HI, rays)
        cv2.imwrite(
            str(mav0 / "depth0" / "data" / f"{stamp}.png"), np.rint(depth * 1000).astype(np.uint16)
        )
        cv2.imwrite(
            str(mav0 / "semantic0" / "data" / f"{stamp}.png"), FACE_LABEL[face].astype(np.uint8)
        )
        poses.append(T_wc @ np.linalg.inv(CAM0_T_BS))
    poses = np.array(poses)
    rows = [
        f"{s},"
        + ",".join(
            repr(float(x)) for x in np.r_[T[:3, 3], matrix_to_quat_wxyz(T[:3, :3]), np.zeros(9)]
        )
        for s, T in zip(t.frame_stamps, poses, strict=True)
    ]
    gt = mav0 / "state_groundtruth_estimate0" / "data.csv"
    gt.write_text(
        "#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,bw_x,bw_y,bw_z,ba_x,ba_y,ba_z\n"
        + "\n".join(rows)
        + "\n"
    )
    return t.root, t.frame_stamps, poses


def _check_outputs(out: Path) -> dict:
    sem = read_ply(out / "semantic_mesh.ply")
    grey = read_ply(out / "mesh.ply")
    assert len(sem.vertices) > 300 and len(sem.faces) > 300
    np.testing.assert_array_equal(sem.vertices, grey.vertices)
    # geometry: vertices on the room's walls (10 cm voxels, a 32x24 camera)
    d = box_distance(sem.vertices, LO, HI)
    assert np.sqrt(np.mean(d**2)) < 0.02
    # semantics: the label of the nearest face, away from the room's edges
    v = sem.vertices
    dist = np.stack(
        [
            v[:, 0] - LO[0],
            HI[0] - v[:, 0],
            v[:, 1] - LO[1],
            HI[1] - v[:, 1],
            v[:, 2] - LO[2],
            HI[2] - v[:, 2],
        ],
        1,
    )
    order = np.sort(dist, axis=1)
    clear = order[:, 1] - order[:, 0] > 0.2
    truth = FACE_LABEL[np.argmin(dist, axis=1)]
    labels = sem.vertex_properties["label"]
    assert np.mean(labels[clear] == truth[clear]) > 0.97
    prob = sem.vertex_properties["label_prob"]
    assert np.all((prob > 0) & (prob <= 1))
    lut = {1: (200, 200, 200), 2: (120, 80, 40), 3: (255, 0, 0)}
    np.testing.assert_array_equal(sem.colors, np.array([lut[int(x)] for x in labels]))
    assert (out / "labels.csv").read_text().startswith("id,name,red,green,blue\n0,void")
    stats = json.loads((out / "map_stats.json").read_text())
    assert stats["frames"] == N_FRAMES
    assert stats["blocks"] > 0 and stats["memory_mb"] > 0 and stats["mb_per_m2"] > 0
    area = 2 * (
        (HI - LO)[0] * (HI - LO)[1] + (HI - LO)[0] * (HI - LO)[2] + (HI - LO)[1] * (HI - LO)[2]
    )
    assert 0.3 * area < stats["surface_area_m2"] < 1.05 * area
    return stats


def test_map_with_ground_truth_poses(room, tmp_path: Path) -> None:
    root, _, _ = room
    out = tmp_path / "map"
    r = CliRunner().invoke(
        app,
        ["map", str(root), "--ground-truth-poses", "--voxel-size", "0.1", "--output-dir", str(out)],
    )
    assert r.exit_code == 0, r.output
    _check_outputs(out)


def test_map_with_tum_trajectory_matches_ground_truth_run(room, tmp_path: Path) -> None:
    root, stamps, poses = room
    # TUM stamps are float seconds: the frames at both ends must still find their poses
    traj_path = tmp_path / "traj.tum"
    write_tum(traj_path, Trajectory.from_poses(stamps * 1e-9, poses))
    out = tmp_path / "map"
    r = CliRunner().invoke(
        app,
        [
            "map",
            str(root),
            "--trajectory",
            str(traj_path),
            "--voxel-size",
            "0.1",
            "--output-dir",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    _check_outputs(out)


def test_map_rejects_ambiguous_pose_source(room, tmp_path: Path) -> None:
    root, _, _ = room
    r = CliRunner().invoke(app, ["map", str(root), "--output-dir", str(tmp_path)])
    assert r.exit_code != 0
    assert "--ground-truth-poses" in str(r.exception) or "--ground-truth-poses" in r.output


def test_map_without_depth0_names_the_problem(tmp_path: Path) -> None:
    t = write_tiny_euroc(tmp_path / "ds", depth=False)
    r = CliRunner().invoke(
        app, ["map", str(t.root), "--ground-truth-poses", "--output-dir", str(tmp_path / "o")]
    )
    assert r.exit_code != 0
    assert "no depth0" in str(r.exception)


def test_map_rejects_a_bad_voxel_size(room, tmp_path: Path) -> None:
    root, _, _ = room
    r = CliRunner().invoke(
        app,
        [
            "map",
            str(root),
            "--ground-truth-poses",
            "--voxel-size",
            "-1",
            "--output-dir",
            str(tmp_path),
        ],
    )
    assert r.exit_code != 0
    assert "voxel_size" in str(r.exception)


def test_map_from_dense_stereo_runs_end_to_end(room, tmp_path: Path) -> None:
    """The tiny pair is random noise: only the plumbing (rectify, SGBM, write) is checked."""
    root, _, _ = room
    out = tmp_path / "map"
    args = ["map", str(root), "--ground-truth-poses", "--depth", "stereo", "--output-dir", str(out)]
    r = CliRunner().invoke(app, [*args, "--voxel-size", "0.1"])
    assert r.exit_code == 0, r.output
    stats = json.loads((out / "map_stats.json").read_text())
    assert stats["frames"] == N_FRAMES
    assert (out / "semantic_mesh.ply").is_file() and (out / "mesh.ply").is_file()
