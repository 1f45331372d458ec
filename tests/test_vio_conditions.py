"""VIO under real conditions: tracking through an exposure jump, auto-initialization on the
near-static start of a semi-real V1_02 sequence (real IMU and motion, rendered cameras), and the
honest default of the map's depth (dense stereo, not the renderer's ground-truth depth)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from chimera.cli import main
from chimera.vio.feature_tracking import KltTracker, detect_features, exposure_ratio

SHIFT = np.array([2.3, -1.4])  # px, the image motion between the two frames


def _textured_pair(gain: float) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random texture and the same texture shifted by SHIFT, exposed ``gain`` times
    brighter (clipped like a sensor)."""
    rng = np.random.default_rng(3)
    base = cv2.GaussianBlur(rng.random((240, 376)).astype(np.float32), (0, 0), 2.0)
    base = (base - base.min()) / np.ptp(base)
    img0 = (40 + 120 * base).astype(np.float32)
    M = np.float32([[1, 0, SHIFT[0]], [0, 1, SHIFT[1]]])
    moved = cv2.warpAffine(img0, M, (376, 240), borderMode=cv2.BORDER_REFLECT)
    return img0.astype(np.uint8), np.clip(moved * gain, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("gain", [1.0, 1.5, 1.8, 0.55])
def test_klt_keeps_its_tracks_through_an_exposure_jump(gain: float) -> None:
    """Plain KLT (intensity differences) lost 42 % of the tracks at x1.4 and 89-94 % at x1.8
    or x0.55; with the exposure ratio taken out first it keeps them all, to 0.05 px."""
    img0, img1 = _textured_pair(gain)
    pts = detect_features(img0, np.zeros((0, 2)), 150)
    assert len(pts) > 100
    assert exposure_ratio(img0, img1, pts, pts) == pytest.approx(gain, rel=0.08)
    p1, ok = KltTracker().track(img0, img1, pts, pts)
    assert ok.mean() >= 0.95, ok.mean()
    err = np.linalg.norm(p1[ok] - (pts[ok] + SHIFT), axis=1)
    assert np.median(err) < 0.05 and np.percentile(err, 95) < 0.2


def _cli(*args: str, progress: bool = False) -> None:
    with pytest.raises(SystemExit) as e:
        main([*args] if progress else [*args, "--no-progress"])
    assert e.value.code in (0, None)


@pytest.fixture(scope="module")
def tiny_room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from chimera.datasets import generate

    path = tmp_path_factory.mktemp("depth") / "room"
    generate(path, scene="room", duration=2.0, seed=11, scale=0.25)
    return path


def test_run_maps_from_dense_stereo_by_default(tiny_room: Path, tmp_path: Path) -> None:
    """`chimera run` without --depth fuses dense stereo and says so; the renderer's depth0 is
    named ground-truth depth when asked for."""
    from chimera.io.euroc import EurocDataset
    from chimera.system import ChimeraConfig, make_depth_source

    out = tmp_path / "runs"
    _cli("run", str(tiny_room), "--output-dir", str(out), "--sequential", "--max-frames", "45")
    status = json.loads((out / "latest" / "status.json").read_text())
    assert status["mapping"]["depth_source"] == "stereo"
    assert "stereo" in status["mapping"]["depth_description"]
    metrics = json.loads((out / "latest" / "metrics.json").read_text())
    assert metrics["map"]["depth_source"] == "stereo"
    assert "dense stereo" in (out / "latest" / "report.md").read_text()
    assert ChimeraConfig().system.depth_source == "stereo"
    ds = EurocDataset.open(tiny_room)
    gt_depth = make_depth_source(ds, "depth0", ChimeraConfig().mapping)
    assert gt_depth.name == "depth0" and "ground-truth depth" in gt_depth.description


def test_depth_option_rejects_other_sources(tiny_room: Path, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["run", str(tiny_room), "--output-dir", str(tmp_path), "--depth", "auto"])
    assert e.value.code == 1
    assert "--depth must be stereo or depth0" in capsys.readouterr().err


SEMI_REAL_SEED = 5  # the test's own seed: no tuning or reported figure used it
SEMI_REAL_SPAN_S = 12.0
SEMI_REAL_ATE_M = 0.03  # measured 0.0196 m (seed 5, half-size images, 12 s: take-off + 8 s)


@pytest.mark.slow
def test_semi_real_v102_initializes_at_the_near_static_start_and_tracks(
    shared_data, tmp_path: Path
) -> None:
    """Real V1_02 IMU rows (noise, biases, rotor vibration) and real motion: auto-init from the
    near-static start, then ATE against the ground truth within a bound measured with margin,
    and a trajectory that really moves (a VIO standing still would score the path's extent)."""
    from chimera.eval import ate
    from chimera.io.euroc import EurocDataset
    from chimera.io.tum import read_tum

    src = shared_data("euroc_extras")
    data = tmp_path / "v102"
    _cli(
        "synth", str(data), "--motion-from",
        str(src / "V1_02_medium_state_groundtruth_estimate0.csv"), "--imu-from",
        str(src / "V1_02_medium_excerpt_40s/mav0/imu0/data.csv"),
        "--duration", str(SEMI_REAL_SPAN_S), "--scale", "0.5", "--seed", str(SEMI_REAL_SEED),
        progress=True,  # synth has no --no-progress
    )  # fmt: skip
    out = tmp_path / "vio"
    _cli("vio", str(data), "--output-dir", str(out), "--sequential")
    status = json.loads((out / "status.json").read_text())
    init = status["initialization"]["method"]
    assert status["finished"] and init in ("static", "visual-inertial-alignment")
    gt = EurocDataset.open(data).ground_truth.trajectory()
    est = read_tum(out / "trajectory.tum")
    assert len(est) >= 30
    res = ate(gt, est, align="se3")
    assert res.stats["rmse"] < SEMI_REAL_ATE_M, res.stats
    # the idling ADIS16448 is noisier than EuRoC's sensor.yaml (measured x4.2 gyro, x5.9 acc)
    gyro_x, acc_x = status["vio"]["imu_noise_inflation"]
    assert gyro_x > 2.0 and acc_x > 2.0
    extent = np.ptp(est.positions, axis=0)
    assert np.linalg.norm(extent) > 1.0  # the flight covers metres
