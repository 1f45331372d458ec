"""``run_system`` (``chimera run``) end to end on a short synthetic sequence rendered here (slow:
generating the dataset alone takes ~30-60 s on this machine, so it is made once per session)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from chimera.io.euroc import EurocDataset
from chimera.io.g2o import read_g2o
from chimera.io.ply import read_ply
from chimera.io.tum import read_tum
from chimera.system import ChimeraConfig, run_system

pytestmark = pytest.mark.slow

OUTPUTS = (
    "trajectory.tum", "trajectory_pgo.tum", "trajectory_frames.tum", "trajectory_imu.tum",
    "mesh_local.ply", "mesh.ply", "semantic_mesh.ply", "pose_graph.g2o", "config.yaml",
    "timing.json", "status.json", "metrics.json", "report.md", "report.html", "timing.png",
)  # fmt: skip


@pytest.fixture(scope="session")
def room(synthetic_room: Callable[..., Path]) -> Path:
    """4 s of a synthetic room at half resolution (1.5 s still start, then motion)."""
    return synthetic_room(duration=4.0, seed=5, scale=0.5)


@pytest.fixture(scope="session")
def sequential_run(room: Path, tmp_path_factory: pytest.TempPathFactory):
    cfg = ChimeraConfig()
    cfg.system.sequential = True
    out = tmp_path_factory.mktemp("seq")
    return run_system(EurocDataset.open(room), cfg, out, evaluate=True)


def test_sequential_run_writes_every_output(sequential_run) -> None:
    d = sequential_run.run_dir
    for name in OUTPUTS:
        assert (d / name).is_file() and (d / name).stat().st_size > 0, name
    status = json.loads((d / "status.json").read_text())
    assert status["finished"] and not status["interrupted"]
    n_kf = status["keyframes"]
    assert n_kf >= 8  # ~2.5 s of motion at >= 0.2 s per keyframe
    vio, pgo = read_tum(d / "trajectory.tum"), read_tum(d / "trajectory_pgo.tum")
    assert len(vio) == len(pgo) == n_kf
    np.testing.assert_allclose(pgo.stamps, vio.stamps)
    frames = read_tum(d / "trajectory_frames.tum")
    imu = read_tum(d / "trajectory_imu.tum")
    assert len(imu) > 8 * len(frames) > 8 * n_kf  # 200 Hz vs 20 Hz vs keyframes
    g = read_g2o(d / "pose_graph.g2o")
    assert g.num_poses == n_kf and g.num_edges >= n_kf - 1
    local = read_ply(d / "mesh_local.ply")
    assert len(local.vertices) > 20 and len(local.faces) > 10
    sem = read_ply(d / "semantic_mesh.ply")
    assert len(sem.faces) > 1000 and "label" in sem.vertex_properties
    assert len(read_ply(d / "mesh.ply").vertices) == len(sem.vertices)


def test_sequential_run_metrics_and_rates_are_plausible(sequential_run) -> None:
    d = sequential_run.run_dir
    m = json.loads((d / "metrics.json").read_text())
    assert m["vio"]["ate"]["rmse"] < 0.05 and m["pgo"]["ate"]["rmse"] < 0.05
    assert m["pgo"]["ate"]["rmse"] <= m["vio"]["ate"]["rmse"] + 1e-6
    assert m["vio"]["rpe"]["pairs"] >= 1
    # dense stereo, half size (2026-12-17 filters keep more surface): 64-69 % within 5 cm
    assert m["map"]["accuracy_rmse"] < 0.08 and m["map"]["precision"] > 0.55
    assert m["map"]["miou"] > 0.6 and m["map"]["semantic_accuracy"] > 0.8
    assert m["performance"]["peak_rss_mb"] > 50 and "rss_growth_after_warmup_mb" in m["performance"]
    t = json.loads((d / "timing.json").read_text())
    rates = t["output_rates_hz"]
    assert 150 < rates["imu_state"] <= 201 and 19 < rates["frame_state"] <= 21
    assert rates["local_mesh"] == pytest.approx(rates["keyframe_state"])
    assert 0.3 < rates["global_mesh"] <= 2.0  # about every 2 s of data, and at the end
    assert t["memory"]["peak_rss_mb"] > 50 and t["real_time_factor"] > 0
    for stage in ("vio_per_frame", "mesher_per_keyframe", "loop_closure_per_keyframe",
                  "mapping_per_keyframe", "global_mesh_per_extraction"):  # fmt: skip
        assert t["stages"][stage]["count"] > 0, stage
    report = (d / "report.md").read_text()
    assert "ate_vio.png" in report and "ate_pgo.png" in report and "timing.png" in report
    assert "miou" in report and (d / "ate_pgo.png").is_file()
    assert (d / "report.html").read_text().count("data:image/png;base64,") == 5


def test_sequential_runs_are_deterministic(room: Path, sequential_run, tmp_path: Path) -> None:
    cfg = ChimeraConfig()
    cfg.system.sequential = True
    run_system(EurocDataset.open(room), cfg, tmp_path, evaluate=True)
    for name in ("trajectory.tum", "trajectory_imu.tum", "trajectory_pgo.tum", "pose_graph.g2o",
                 "mesh_local.ply", "semantic_mesh.ply"):  # fmt: skip
        assert (tmp_path / name).read_bytes() == (sequential_run.run_dir / name).read_bytes(), name


def test_threaded_run_tracks_as_well_as_the_sequential_one(
    room: Path, sequential_run, tmp_path: Path
) -> None:
    """The frontend runs ahead of the backend in its own thread, predicting from the newest
    estimate published, so keyframes may differ by one or two; accuracy may not."""
    res = run_system(EurocDataset.open(room), ChimeraConfig(), tmp_path, evaluate=True)
    assert res.timing["mode"] == "threaded"
    seq = read_tum(sequential_run.run_dir / "trajectory.tum")
    thr = read_tum(tmp_path / "trajectory.tum")
    assert abs(len(thr) - len(seq)) <= 2
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["frames_processed"] == len(EurocDataset.open(room))
    m_seq = json.loads((sequential_run.run_dir / "metrics.json").read_text())
    m_thr = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("vio", "pgo"):
        ate_seq, ate_thr = m_seq[key]["ate"]["rmse"], m_thr[key]["ate"]["rmse"]
        assert ate_thr < max(1.5 * ate_seq, ate_seq + 0.005), (key, ate_seq, ate_thr)
    assert m_thr["map"]["miou"] > 0.6


@pytest.mark.parametrize("sequential", [True, False], ids=["sequential", "threaded"])
def test_interrupt_keeps_the_outputs_so_far(room: Path, tmp_path: Path, sequential: bool) -> None:
    ds = EurocDataset.open(room)
    frame = ds.frame

    def interrupting(k: int):
        if k == 60:
            raise KeyboardInterrupt
        return frame(k)

    ds.frame = interrupting  # type: ignore[method-assign]
    cfg = ChimeraConfig()
    cfg.system.sequential = sequential
    with pytest.raises(KeyboardInterrupt):
        run_system(ds, cfg, tmp_path, evaluate=True)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["interrupted"] and not status["finished"]
    done = status["frames_processed"]
    assert done == 60 if sequential else 40 < done <= 60  # threads stop at once, queues unread
    assert len(read_tum(tmp_path / "trajectory.tum")) == status["keyframes"] > 0
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert timing["output_counts"]["frame_state"] == done
    assert read_ply(tmp_path / "mesh_local.ply").vertices.shape[1] == 3
