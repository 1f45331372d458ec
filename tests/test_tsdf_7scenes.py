"""Real RGB-D data (7-Scenes excerpt, 200 frames): the mesh agrees with the depth and Open3D."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from chimera.semantics import MappingConfig, TsdfIntegrator, extract_mesh
from chimera.semantics.rgbd_folder import RgbdFolder

VOXEL = 0.05


@pytest.fixture(scope="module")
def seven_scenes(shared_data: Callable[..., Path]):
    folder = RgbdFolder(shared_data("rgbd_tsdf", "7scenes_tsdf_fusion_python_every5th"))
    integ = TsdfIntegrator(MappingConfig(voxel_size=VOXEL, max_ray_length=5.0))
    for f in folder:
        integ.integrate(f.depth, f.T_world_cam, K=folder.K, intensity=f.gray)
    return folder, integ, extract_mesh(integ.grid, integ.class_ids)


@pytest.mark.slow
def test_mesh_agrees_with_the_measured_depth(seven_scenes) -> None:
    folder, _, mesh = seven_scenes
    assert len(mesh.vertices) > 5000
    residuals = []
    for i in range(0, len(folder), 40):
        f = folder.frame(i)
        p = (mesh.vertices - f.T_world_cam[:3, 3]) @ f.T_world_cam[:3, :3]
        z = p[:, 2]
        front = z > 0.3
        u = np.rint(folder.K[0, 0] * p[front, 0] / z[front] + folder.K[0, 2]).astype(int)
        v = np.rint(folder.K[1, 1] * p[front, 1] / z[front] + folder.K[1, 2]).astype(int)
        h, w = f.depth.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = f.depth[v[inside], u[inside]]
        r = z[front][inside] - d
        residuals.append(r[(d > 0) & (np.abs(r) < 0.3)])  # visible vertices (not occluded)
    r = np.concatenate(residuals)
    assert r.size > 5000
    assert np.median(np.abs(r)) < 0.5 * VOXEL  # real sensor noise and pose error included


@pytest.mark.slow
def test_mesh_within_a_voxel_of_open3d(seven_scenes) -> None:
    o3d = pytest.importorskip("open3d")
    folder, integ, mesh = seven_scenes
    volume = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=VOXEL,
        sdf_trunc=integ.config.truncation,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
    )
    if not o3d.__version__.startswith("0.19"):
        pytest.skip("ScalableTSDFVolume is metric only in open3d 0.19")
    h, w = folder.frame(0).depth.shape
    K = folder.K
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    color = o3d.geometry.Image(np.zeros((h, w, 3), np.uint8))
    for f in folder:
        depth = o3d.geometry.Image(f.depth)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, depth, depth_scale=1.0, depth_trunc=5.0, convert_rgb_to_intensity=False
        )
        volume.integrate(rgbd, intr, np.linalg.inv(f.T_world_cam))
    ref = volume.extract_triangle_mesh()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(ref))
    d = scene.compute_distance(o3d.core.Tensor(mesh.vertices.astype(np.float32))).numpy()
    assert d.mean() < VOXEL
    assert np.median(d) < 0.2 * VOXEL
