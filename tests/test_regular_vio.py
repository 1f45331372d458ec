"""Regular VIO: the point-on-plane factor, the landmark error it must reduce on a planar room,
the CLI's counters and plane-snapped mesh, and the default staying bit-identical."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest

from chimera.errors import ConfigError

ORACLE = Path("/work/oracle")


def surface_distance(scene, points: np.ndarray) -> np.ndarray:
    """Exact distance of (N, 3) points to the scene's surfaces: the room's shell and every
    box's faces, from outside or from inside a solid (``Scene.distance_to_obstacles`` is signed
    at the shell and 0 inside boxes)."""
    p = np.asarray(points, dtype=float)
    d = np.abs(np.minimum(p - scene.bounds_min, scene.bounds_max - p).min(axis=1))
    for i in range(0, len(p), 2048):
        q = p[i : i + 2048, None]
        lo, hi = scene.box_min[None], scene.box_max[None]
        gap = np.maximum(np.maximum(lo - q, q - hi), 0.0)
        outside = np.sqrt((gap * gap).sum(axis=2))
        inside = np.minimum(q - lo, hi - q).min(axis=2)
        box = np.where(outside > 0, outside, np.abs(inside))
        d[i : i + 2048] = np.minimum(d[i : i + 2048], box.min(axis=1))
    return d


def test_point_plane_factor_matches_numerical_jacobians() -> None:
    from chimera.vio.regular_factors import plane_prior_factor, point_plane_factor

    noise = gtsam.noiseModel.Isotropic.Sigma(1, 0.02)
    n = np.array([0.3, -0.2, 0.93])
    plane = gtsam.OrientedPlane3(gtsam.Unit3(n / np.linalg.norm(n)), 1.7)
    p = np.array([0.4, 1.1, 2.5])
    v = gtsam.Values()
    v.insert(0, plane)
    v.insert(1, p)
    f = point_plane_factor(noise, 0, 1)
    unit = n / np.linalg.norm(n)
    assert f.unwhitenedError(v)[0] == pytest.approx(unit @ p - 1.7, abs=1e-12)
    lin = f.linearize(v)
    A, _ = lin.jacobian()
    eps = 1e-6
    num = np.zeros((1, 6))
    for j in range(3):
        dv = np.zeros(3)
        dv[j] = eps
        vp = gtsam.Values()
        vp.insert(0, plane.retract(dv))
        vp.insert(1, p)
        num[0, j] = (f.unwhitenedError(vp)[0] - f.unwhitenedError(v)[0]) / eps
        vq = gtsam.Values()
        vq.insert(0, plane)
        vq.insert(1, p + dv)
        num[0, 3 + j] = (f.unwhitenedError(vq)[0] - f.unwhitenedError(v)[0]) / eps
    np.testing.assert_allclose(A * 0.02, num, atol=1e-5)  # A is whitened by 1/sigma
    prior = plane_prior_factor(gtsam.noiseModel.Isotropic.Sigma(3, 1.0), 0, plane)
    assert np.abs(prior.unwhitenedError(v)).max() < 1e-12
    moved = gtsam.Values()
    moved.insert(0, plane.retract(np.array([0.01, -0.02, 0.05])))
    np.testing.assert_allclose(prior.unwhitenedError(moved), [0.01, -0.02, 0.05], atol=2e-4)


def _stereo(T_wc: np.ndarray, p: np.ndarray, f: float, c: float, b: float) -> np.ndarray:
    x, y, z = T_wc[:3, :3].T @ (p - T_wc[:3, 3])
    return np.array([f * x / z + c, f * (x - b) / z + c, f * y / z + c])


def test_landmark_sigma_along_the_normal_matches_monte_carlo_triangulation() -> None:
    """The membership gate's sigma against an independent estimate: the spread along the
    normal of Gauss-Newton triangulations from noisy stereo pixels (1 px), three views."""
    from types import SimpleNamespace

    from gtsam.symbol_shorthand import X

    from chimera.core.geometry import so3_exp
    from chimera.vio.backend import BackendStats
    from chimera.vio.config import BackendConfig
    from chimera.vio.regular_factors import RegularFactors
    from chimera.vio.vision_factors import Track

    f, c, b = 300.0, 200.0, 0.11
    T_B_C = np.eye(4)
    T_B_C[:3, :3] = so3_exp(np.array([0.1, -0.2, 0.05]))
    T_B_C[:3, 3] = [0.05, -0.02, 0.01]
    cam = SimpleNamespace(fx=f, fy=f, cx=c, cy=c, baseline=b, T_B_Lrect=T_B_C)
    strategy = RegularFactors(cam, BackendConfig(regularities=True), BackendStats())
    p = np.array([0.3, -0.2, 4.0])
    n = np.array([0.2, 0.1, -1.0]) / np.linalg.norm([0.2, 0.1, -1.0])
    est, cams, tr = gtsam.Values(), [], Track()
    for k, cx in enumerate([-0.3, 0.0, 0.25]):
        T_wc = np.eye(4)
        T_wc[:3, :3] = so3_exp(np.array([0.0, 0.04 * k, 0.0]))
        T_wc[:3, 3] = [cx, 0.05 * k, 0.0]
        cams.append(T_wc)
        est.insert(X(k), gtsam.Pose3(T_wc @ np.linalg.inv(T_B_C)))
        tr.add(k, _stereo(T_wc, p, f, c, b))
    stereo = [True, False, True]  # the middle view is left-only
    sigma = strategy._normal_sigma(p, n, tr, stereo, est)
    rng = np.random.default_rng(3)
    along = []
    for _ in range(300):
        meas = [_stereo(T, p, f, c, b) + rng.normal(0, 1.0, 3) for T in cams]
        q = p.copy()
        for _ in range(5):  # Gauss-Newton, numerical Jacobians
            r, J = [], []
            for T, m, ok in zip(cams, meas, stereo, strict=True):
                rows = [0, 1, 2] if ok else [0, 2]
                e0 = (_stereo(T, q, f, c, b) - m)[rows]
                steps = [q + 1e-6 * e for e in np.eye(3)]
                Jq = np.stack([(_stereo(T, x, f, c, b) - m)[rows] - e0 for x in steps], axis=1)
                Jq /= 1e-6
                r.append(e0)
                J.append(Jq)
            q = q - np.linalg.lstsq(np.vstack(J), np.concatenate(r), rcond=None)[0]
        along.append(n @ (q - p))
    mc = float(np.std(along))
    assert 0.02 < sigma < 0.5  # a 4 m point seen over 0.55 m: centimetres to decimetres
    assert sigma == pytest.approx(mc, rel=0.15)
    # a nearer point is known better along the normal
    near = p * 0.4
    tr_near = Track()
    for k, T in enumerate(cams):
        tr_near.add(k, _stereo(T, near, f, c, b))
    assert strategy._normal_sigma(near, n, tr_near, stereo, est) < 0.3 * sigma


def test_regularities_need_the_structureless_mode() -> None:
    from chimera.vio.config import BackendConfig

    assert BackendConfig().regularities is False
    with pytest.raises(ValueError, match="structureless"):
        BackendConfig(mode="projection", regularities=True)


def test_a_bad_regularities_config_is_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("backend:\n  mode: projection\n  regularities: true\n")
    from chimera.config import load_section
    from chimera.vio.config import VioConfig

    with pytest.raises(ConfigError, match="structureless"):
        load_section(VioConfig, cfg)


@pytest.fixture(scope="module")
def planar_room(tmp_path_factory) -> Path:
    from chimera.datasets import generate

    path = tmp_path_factory.mktemp("regular") / "room"
    generate(path, scene="room", duration=6.0, seed=21, scale=0.5)
    return path


def _landmark_errors(root: Path, regularities: bool) -> tuple[np.ndarray, dict, float]:
    """Every keyframe's live landmarks vs the true surfaces (ground-truth start: the VIO world
    is the scene's frame), the backend counters, and the keyframe position RMSE."""
    from chimera.datasets import make_scene
    from chimera.io.euroc import EurocDataset
    from chimera.vio.config import VioConfig
    from chimera.vio.stereo_vio import StereoVio

    meta = json.loads((root / "chimera_synth.json").read_text())
    scene = make_scene(meta["scene"], meta["seed"])
    ds = EurocDataset.open(root)
    cfg = VioConfig()
    cfg.init.method = "ground-truth"
    cfg.backend.regularities = regularities
    vio = StereoVio.from_dataset(ds, cfg)
    gt = ds.ground_truth
    assert gt is not None
    errors, pos_err = [], []
    for i in range(len(ds)):
        s = vio.process(ds.frame(i))
        if s.initialized and s.is_keyframe:
            lm = vio.backend.landmarks(3)
            if lm:
                errors.append(surface_distance(scene, np.array(list(lm.values()))))
            j = int(np.argmin(np.abs(gt.stamps_ns - s.stamp_ns)))
            pos_err.append(np.linalg.norm(s.pose[:3, 3] - gt.positions[j]))
    rmse = float(np.sqrt(np.mean(np.square(pos_err))))
    return np.concatenate(errors), vio.backend.stats.as_dict(), rmse


@pytest.mark.slow
def test_regularities_reduce_the_landmark_error_in_a_planar_room(planar_room: Path) -> None:
    off, stats_off, rmse_off = _landmark_errors(planar_room, False)
    on, stats_on, rmse_on = _landmark_errors(planar_room, True)
    assert "regularity" not in stats_off
    reg = stats_on["regularity"]
    assert reg["planes_detected"] >= 2 and reg["landmarks_constrained"] >= 50
    assert stats_on["failures"] == 0
    # measured (seed 21, 2026-12-17 session 5): median 2.57 -> 1.50 cm, mean 4.19 -> 2.93 cm;
    # keyframe RMSE 0.876 -> 0.830 cm (156 landmarks constrained, 6 released)
    assert np.median(on) < 0.7 * np.median(off)
    assert np.mean(on) < 0.8 * np.mean(off)
    assert rmse_on < rmse_off + 0.0005  # the trajectory is no worse (within half a millimetre)


@pytest.mark.slow
def test_cli_reports_planes_and_writes_the_snapped_mesh(planar_room: Path, tmp_path: Path) -> None:
    from chimera.io.ply import read_ply
    from chimera.mesher.config import PlaneConfig
    from chimera.mesher.mesher import Mesh3D
    from chimera.mesher.planes import detect_planes

    out = tmp_path / "vio"
    r = subprocess.run(
        [sys.executable, "-m", "chimera", "vio", str(planar_room), "--output-dir", str(out),
         "--regularities", "--no-progress", "--sequential"],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    reg = json.loads((out / "status.json").read_text())["backend"]["regularity"]
    assert set(reg) >= {"planes_detected", "planes_active", "planes_merged"}
    assert reg["planes_active"] >= 1 and reg["landmarks_constrained"] > 0
    mesh = read_ply(out / "mesh_local.ply")  # --regularities implies the mesher
    assert mesh.faces is not None
    m = Mesh3D(np.arange(len(mesh.vertices)), np.asarray(mesh.vertices, float), mesh.faces)
    # snapped vertices lie on their plane to round-off: a 0.1 mm tolerance still finds one
    tight = PlaneConfig(inlier_distance_m=1e-4, min_inliers=10, min_inlier_ratio=0.3)
    assert detect_planes(m, tight)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
@pytest.mark.skipif(not (ORACLE / "ds").exists(), reason="no oracle dataset on this machine")
def test_regularities_off_ignores_every_regularity_setting(tmp_path: Path) -> None:
    """With regularities off, the plane code must not touch the estimate: a run whose regularity
    settings are all changed gives the same bytes. (The oracle's own hashes predate the
    2026-12-17 frontend and backend defaults, so they no longer apply.)"""
    cfg = tmp_path / "planes.yaml"
    cfg.write_text(
        "vio:\n  backend:\n    regularity:\n      min_plane_landmarks: 4\n"
        "      min_landmark_observations: 2\n      planes:\n        min_inliers: 4\n"
        "        inlier_distance_m: 0.5\n"
    )
    outs = []
    for extra in ([], ["--config", str(cfg)]):
        out = tmp_path / f"vio{len(outs)}"
        r = subprocess.run(
            [sys.executable, "-m", "chimera", "vio", str(ORACLE / "ds"), "--output-dir",
             str(out), "--mesh", "--no-progress", "--sequential", *extra],
            capture_output=True, text=True, timeout=900,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        outs.append(out)
    names = ["trajectory.tum", "trajectory_frames.tum", "trajectory_imu.tum", "mesh_local.ply"]
    assert [_sha(outs[0] / n) for n in names] == [_sha(outs[1] / n) for n in names]
    assert (outs[0] / "trajectory.tum").stat().st_size > 1000


def test_a_landmark_the_estimate_puts_off_its_plane_is_released() -> None:
    """Ten landmarks held to the floor, one of them truly 20 cm above it (a wrong member, its
    position well measured): after the update exactly that one loses its point-on-plane
    factor, which the next update removes; the nine true members keep theirs."""
    from types import SimpleNamespace

    from gtsam.symbol_shorthand import L, P

    from chimera.vio.backend import BackendStats
    from chimera.vio.config import BackendConfig
    from chimera.vio.regular_factors import (
        RegularFactors,
        plane_prior_factor,
        point_plane_factor,
    )
    from chimera.vio.vision_factors import SmootherUpdate, Track

    cam = SimpleNamespace(fx=300.0, fy=300.0, cx=200.0, cy=200.0, baseline=0.1, T_B_Lrect=np.eye(4))
    for sigmas, released in ((1.0, [9]), (0.0, [])):
        cfg = BackendConfig(regularities=True)
        cfg.regularity.max_plane_residual_sigmas = sigmas
        strategy = RegularFactors(cam, cfg, BackendStats())
        smoother = gtsam.IncrementalFixedLagSmoother(15.0, gtsam.ISAM2Params())
        strategy.reset(smoother)
        u = SmootherUpdate()
        floor = gtsam.OrientedPlane3(gtsam.Unit3(np.array([0.0, 0.0, 1.0])), 0.0)
        u.values.insert(P(1), floor)
        u.graph.add(plane_prior_factor(gtsam.noiseModel.Isotropic.Sigma(3, 1e-3), P(1), floor))
        u.stamps[P(1)] = 0.0
        rng = np.random.default_rng(5)
        for i in range(10):
            p = np.r_[rng.uniform(-2, 2, 2), 0.2 if i == 9 else 0.0]
            u.values.insert(L(i), p)
            u.stamps[L(i)] = 0.0
            u.graph.add(gtsam.PriorFactorPoint3(L(i), p, gtsam.noiseModel.Isotropic.Sigma(3, 0.01)))
            strategy.tracks[i] = Track(var=i, plane=1, last_kf=0)
            strategy._plane_factor_pos.append((u.graph.size(), i))
            u.graph.add(point_plane_factor(strategy._plane_noise, P(1), L(i)))
        smoother.update(u.graph, u.values, u.stamps, [])
        strategy.after_update(list(smoother.getISAM2Result().getNewFactorsIndices()), 0)
        slots = dict(strategy._plane_slot)
        assert sorted(slots) == list(range(10))
        strategy._check_plane_residuals(smoother.calculateEstimate())
        assert [i for i in range(10) if strategy.tracks[i].plane is None] == released
        assert strategy.counts["landmarks_released"] == len(released)
        assert strategy._drop_slots == [slots[i] for i in released]
        smoother.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), {}, strategy._drop_slots)
        factors = smoother.getFactors()
        assert [i for i in range(10) if not factors.exists(slots[i])] == released


def test_an_explicit_landmark_keeps_its_left_only_observations() -> None:
    """With ``mono_observations`` a left-only view (no right match) of an explicit landmark
    becomes a projection factor whose residual is the left pinhole reprojection error
    (independent projection); without it the view is dropped, as before."""
    from types import SimpleNamespace

    from gtsam.symbol_shorthand import L, X

    from chimera.core.geometry import so3_exp
    from chimera.vio.backend import BackendStats
    from chimera.vio.config import BackendConfig
    from chimera.vio.regular_factors import RegularFactors
    from chimera.vio.vision_factors import SmootherUpdate, Track

    f, c, b = 300.0, 200.0, 0.11
    T_B_C = np.eye(4)
    T_B_C[:3, :3] = so3_exp(np.array([0.1, -0.2, 0.05]))
    T_B_C[:3, 3] = [0.05, -0.02, 0.01]
    cam = SimpleNamespace(fx=f, fy=f, cx=c, cy=c, baseline=b, T_B_Lrect=T_B_C)
    T_wc = np.eye(4)
    T_wc[:3, :3] = so3_exp(np.array([0.02, 0.05, -0.03]))
    T_wc[:3, 3] = [0.4, -0.1, 0.2]
    p = np.array([0.6, 0.3, 3.5])
    m = _stereo(T_wc, p, f, c, b)
    m[1] = np.nan
    body = T_wc @ np.linalg.inv(T_B_C)
    for mono, added in ((True, 1), (False, 0)):
        cfg = BackendConfig(regularities=True)
        cfg.regularity.mono_observations = mono
        strategy = RegularFactors(cam, cfg, BackendStats())
        est = gtsam.Values()
        est.insert(L(0), p)
        tr = Track(var=0, last_kf=0)
        u = SmootherUpdate()
        strategy._observe_explicit(u, 1, 7, tr, m, T_wc, est)
        assert u.graph.size() == added
        if not added:
            continue
        assert tr.last_kf == 1 and strategy._explicit_obs[7] == 1
        v = gtsam.Values()
        v.insert(X(1), gtsam.Pose3(body))
        moved = p + np.array([0.03, -0.02, 0.1])
        v.insert(L(0), moved)
        expect = (_stereo(T_wc, moved, f, c, b) - m)[[0, 2]]
        err = u.graph.at(0).unwhitenedError(v)
        np.testing.assert_allclose(err, expect, atol=1e-9)
        v.update(L(0), p)
        np.testing.assert_allclose(u.graph.at(0).unwhitenedError(v), 0.0, atol=1e-9)
