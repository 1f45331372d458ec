"""``chimera vio --mesh`` on a short synthetic flight: the local mesh lies on the scene."""

import json
import subprocess
import sys

import numpy as np
import pytest


@pytest.mark.slow
def test_local_mesh_vertices_lie_on_scene_surfaces(tmp_path) -> None:
    from chimera.datasets import generate, make_scene
    from chimera.eval import ate
    from chimera.io.euroc import EurocDataset
    from chimera.io.ply import read_ply
    from chimera.io.tum import read_tum

    data = tmp_path / "room"
    generate(data, scene="room", duration=5.0, seed=3, scale=0.5)
    out = tmp_path / "vio"
    r = subprocess.run(
        [sys.executable, "-m", "chimera", "vio", str(data), "--output-dir", str(out), "--mesh",
         "--no-progress"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    mesh = read_ply(out / "mesh_local.ply")
    stats = json.loads((out / "mesh_stats.json").read_text())
    assert stats["faces"] == len(mesh.faces) >= 50
    assert stats["mesher_per_keyframe"]["median_ms"] > 0
    # Bring the VIO world frame onto the ground truth, then measure distances to the surfaces.
    gt = EurocDataset.open(data).ground_truth.trajectory()
    errors = ate(gt, read_tum(out / "trajectory.tum"), align="se3")
    A = errors.alignment
    vertices = mesh.vertices @ A[:3, :3].T + A[:3, 3]
    dist = make_scene("room", 3).distance_to_obstacles(vertices)
    assert np.median(dist) < 0.03
    assert np.mean(dist < 0.10) > 0.9
