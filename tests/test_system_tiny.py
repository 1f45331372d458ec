"""The full system on a tiny sequence, in the fast suite: ``chimera run --sequential``'s runner
(every stage on) against the ground truth, and ``chimera vio`` / ``chimera map`` writing the
same status.json / timing.json schema on the same data."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from chimera.cli import main
from chimera.datasets import generate, make_scene
from chimera.eval import ate
from chimera.io.euroc import EurocDataset
from chimera.io.ply import read_ply
from chimera.io.tum import read_tum
from chimera.system import ChimeraConfig, run_system

SEED = 11  # 3 s of a room at quarter resolution: 1.5 s still, then ~7 keyframes of motion


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("tiny") / "room"
    generate(path, scene="room", duration=3.0, seed=SEED, scale=0.25)
    return path


@pytest.fixture(scope="module")
def run_dir(room: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = ChimeraConfig()
    cfg.system.sequential = True
    out = tmp_path_factory.mktemp("run")
    run_system(EurocDataset.open(room), cfg, out)  # the report's evaluation: test_system_e2e
    return out


def _cli(*args: str) -> None:
    with pytest.raises(SystemExit) as e:
        main([*args, "--no-progress"])
    assert e.value.code in (0, None)


def test_full_system_tracks_and_maps_the_tiny_room(room: Path, run_dir: Path) -> None:
    for name in ("trajectory.tum", "trajectory_frames.tum", "trajectory_imu.tum",
                 "trajectory_pgo.tum", "pose_graph.g2o", "mesh_local.ply", "mesh_stats.json",
                 "mesh.ply", "semantic_mesh.ply", "labels.csv", "map_stats.json", "config.yaml",
                 "timing.json", "status.json"):  # fmt: skip
        assert (run_dir / name).is_file(), name
    ds = EurocDataset.open(room)
    gt = ds.ground_truth.trajectory()
    vio = read_tum(run_dir / "trajectory.tum")
    status = json.loads((run_dir / "status.json").read_text())
    assert status["finished"] and len(vio) == status["keyframes"] >= 5
    assert status["frames_processed"] == len(ds)
    assert ate(gt, vio, align="se3").stats["rmse"] < 0.03
    assert ate(gt, read_tum(run_dir / "trajectory_pgo.tum"), align="se3").stats["rmse"] < 0.03
    # the map, carried into the ground-truth frame by the first keyframe's pose (the VIO's
    # world is its start), lies on the scene's surfaces
    k = int(np.argmin(np.abs(gt.stamps - vio.stamps[0])))
    A = gt.poses[k] @ np.linalg.inv(vio.poses[0])
    mesh = read_ply(run_dir / "mesh.ply")
    assert len(mesh.faces) > 500
    dist = make_scene("room", SEED).distance_to_obstacles(mesh.vertices @ A[:3, :3].T + A[:3, 3])
    assert np.median(dist) < 0.05 and np.mean(dist < 0.15) > 0.8
    # objects.json: each instance's box holds at least its own vertices of its class
    sem = read_ply(run_dir / "semantic_mesh.ply")
    labels = sem.vertex_properties["label"]
    objects = json.loads((run_dir / "objects.json").read_text())["objects"]
    assert objects
    for o in objects:
        lo, hi = np.array(o["bbox_min"]), np.array(o["bbox_max"])
        inside = np.all((sem.vertices >= lo) & (sem.vertices <= hi), axis=1)
        assert np.all(lo <= o["centroid"]) and np.all(o["centroid"] <= hi)
        assert np.sum(inside & (labels == o["label"])) >= o["vertex_count"] >= 10


def _shape(value: Any) -> Any:
    """The layout of a JSON value: a dict's keys (recursively) and a leaf's kind."""
    if isinstance(value, dict):
        return {k: _shape(v) for k, v in value.items()}
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int | float) or value is None:
        return "number"  # a rate or a factor is None when undefined
    return type(value).__name__


def _common(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    return sorted(set(a) & set(b))


def test_vio_map_and_run_write_one_schema(room: Path, run_dir: Path, tmp_path: Path) -> None:
    _cli("vio", str(room), "--output-dir", str(tmp_path / "vio"), "--mesh", "--sequential")
    _cli("map", str(room), "--ground-truth-poses", "--output-dir", str(tmp_path / "map"),
         "--stride", "4")  # fmt: skip
    docs = {
        name: {f: json.loads((d / f"{f}.json").read_text()) for f in ("status", "timing")}
        for name, d in (("run", run_dir), ("vio", tmp_path / "vio"), ("map", tmp_path / "map"))
    }
    run, vio, map_ = docs["run"], docs["vio"], docs["map"]
    # the VIO alone is the run's VIO: same trajectories, byte for byte
    for name in ("trajectory.tum", "trajectory_frames.tum", "trajectory_imu.tum", "mesh_local.ply"):
        assert (tmp_path / "vio" / name).read_bytes() == (run_dir / name).read_bytes(), name
    assert vio["status"]["stages"] == ["vio", "mesher"]
    assert map_["status"]["stages"] == ["pose_source", "mapping"]
    assert run["status"]["stages"] == ["vio", "mesher", "loop_closure", "mapping"]
    assert "loop_closure" not in vio["status"] and "mapping" not in vio["status"]
    assert "vio" not in map_["status"] and map_["status"]["mapping"]["integrated_keyframes"] > 0
    for f in ("status", "timing"):
        for other in (vio, map_):
            keys = _common(run[f], other[f])
            assert {"finished", "frames_processed", "keyframes"} <= set(keys) or f == "timing"
            for k in keys:
                if k in ("stages", "dataset", "mode"):
                    continue
                a, b = _shape(run[f][k]), _shape(other[f][k])
                if isinstance(a, dict):  # sections: a stage that is off is absent
                    common = _common(a, b)
                    assert {c: a[c] for c in common} == {c: b[c] for c in common}, (f, k)
                else:
                    assert a == b, (f, k)
    # the VIO-only keys of ``chimera vio`` before the runners were one are still there
    for k in ("initialization", "incidents", "backend", "tracked_features_per_frame"):
        assert k in vio["status"] and k in run["status"]
    assert vio["timing"]["backend_per_keyframe"]["count"] > 0
