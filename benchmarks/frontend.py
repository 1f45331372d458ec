"""Stereo frontend benchmark: matching accuracy against rendered depth and per-frame timing.

Usage::

    .venv/bin/python benchmarks/frontend.py [--euroc DATASET] [--scene room|warehouse]
        [--frames 40] [--seed 0] [--repeats 2]

Three tables, each comparing against a baseline in the same run:

1. Sparse stereo matching on full-resolution pairs rendered by ``chimera.datasets`` (real EuRoC
   intrinsics, distortion and extrinsics) against the rendered depth: Chimera's ZNCC matcher
   vs a Kimera-style matcher (101x11 SQDIFF template, min-max normalised, no sub-pixel, every
   match accepted). Valid fraction, median / p95 disparity error, gross errors (> 1 px).
2. The whole frontend on a rendered sequence: with the IMU rotation (2-point + 1-point RANSAC,
   rotation-predicted KLT) vs without (5-point + Arun), at every frame and with 2 of 3 frames
   dropped: relative-translation error between keyframes vs ground truth, tracks carried.
3. Timing per frame / keyframe / non-keyframe on real EuRoC frames (default: the shared
   V1_01 excerpt) and on the rendered sequence.

Timings on a shared 2-core machine are noisy; the best of ``--repeats`` runs is reported, with
wall time (what ``FrontendOutput.timing_ms`` holds) and process CPU time side by side.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from chimera.core.geometry import integrate_gyro, invert_pose
from chimera.vio.camera import StereoRig
from chimera.vio.config import FrontendConfig
from chimera.vio.frontend import FrontendOutput, StereoFrontend, TrackingStatus
from chimera.vio.stereo_matching import match_stereo
from tables import print_table

REPO = Path(__file__).resolve().parents[1]
DEFAULT_EUROC = REPO.parent / "shared" / "data" / "euroc_v101_micro"


# ---------------------------------------------------------------------------- rendered data
class Rendered:
    """Full-resolution stereo frames along a synthetic trajectory, with depth and poses."""

    def __init__(self, scene_name: str, seed: int, times: np.ndarray) -> None:
        from chimera.datasets.camera_model import EUROC_CAM0, EUROC_CAM1
        from chimera.datasets.renderer import render
        from chimera.datasets.scene import make_scene
        from chimera.datasets.trajectory import make_trajectory

        scene = make_scene(scene_name, seed)
        traj = make_trajectory(scene, max(40.0, float(times[-1]) + 1), seed)
        self.rig = StereoRig.from_calibration(EUROC_CAM0, EUROC_CAM1)
        self.stamps_ns = np.rint(times * 1e9).astype(np.int64)
        self.T_W_B = traj.pose(times)
        self.left, self.right, self.depth = [], [], []
        for k, T in enumerate(self.T_W_B):
            img_l, d, _ = render(scene, EUROC_CAM0, T @ EUROC_CAM0.T_BS, 1.0, 2 * k)
            img_r, _, _ = render(scene, EUROC_CAM1, T @ EUROC_CAM1.T_BS, 1.0, 2 * k + 1)
            self.left.append(img_l)
            self.right.append(img_r)
            self.depth.append(d)

    def R_body(self, prev: int, cur: int) -> np.ndarray:
        return self.T_W_B[prev, :3, :3].T @ self.T_W_B[cur, :3, :3]

    def T_W_Lrect(self, k: int) -> np.ndarray:
        return self.T_W_B[k] @ self.rig.T_B_Lrect

    def true_disparity(self, k: int, pts_rect: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth disparity at rectified-left points, and which lie on smooth depth."""
        from chimera.datasets.depth_truth import rectified_depth

        z_rect, smooth = rectified_depth(self.rig, self.depth[k], pts_rect)
        return self.rig.fx_baseline / z_rect, smooth


# ---------------------------------------------------------------------------- stereo matching
def kimera_match(left: np.ndarray, right: np.ndarray, pts: np.ndarray, fx_b: float) -> np.ndarray:
    """Kimera-VIO's sparse stereo matching (EuRoC defaults) as the baseline: 101x11 template,
    TM_SQDIFF over a 201 px stripe, min-max normalised arg-min, no sub-pixel refinement; its
    tolerance test always passes, so only the 0.5-10 m depth check rejects."""
    h, w = left.shape
    tw, th = 101, 11
    stripe_w = round(fx_b / 0.5) + tw + 4
    uR = np.full(len(pts), np.nan)
    for i, (u, v) in enumerate(pts):
        x, y = round(u), round(v)
        x0, y0 = x - tw // 2, y - th // 2
        sx0 = x + tw // 2 + 2 - stripe_w + 1
        if x0 < 0 or y0 < 0 or x0 + tw > w or y0 + th > h or sx0 < 0:
            continue
        templ = left[y0 : y0 + th, x0 : x0 + tw]
        stripe = right[y0 : y0 + th, sx0 : x + tw // 2 + 3]
        res = cv2.matchTemplate(stripe, templ, cv2.TM_SQDIFF)
        cv2.normalize(res, res, 0, 1, cv2.NORM_MINMAX)
        loc = int(np.argmin(res[0]))
        ur = sx0 + loc + tw // 2
        d = x - ur
        if d > 0 and 0.5 <= fx_b / d <= 10.0:
            uR[i] = ur + (u - x)
    return uR


def bench_stereo(data: Rendered, frames: list[int], repeats: int) -> list[dict[str, str]]:
    rig = data.rig
    methods = {
        "chimera ZNCC": lambda L, R, p: match_stereo(
            L, R, p, min_disparity=rig.fx_baseline / 15, max_disparity=rig.fx_baseline / 0.3
        )[0],
        "kimera SQDIFF": lambda L, R, p: kimera_match(L, R, p, rig.fx_baseline),
    }
    stats = {name: {"err": [], "valid": [], "n": 0, "ms": []} for name in methods}
    for k in frames:
        L, R = rig.rectify_left(data.left[k]), rig.rectify_right(data.right[k])
        pts = cv2.goodFeaturesToTrack(L, 300, 0.001, 20).reshape(-1, 2).astype(float)
        d_true, smooth = data.true_disparity(k, pts)
        for name, fn in methods.items():
            best = np.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                uR = fn(L, R, pts)
                best = min(best, time.perf_counter() - t0)
            s = stats[name]
            s["ms"].append(1e3 * best)
            valid = ~np.isnan(uR)
            s["valid"].append(valid[smooth])
            s["err"].append(np.abs(pts[:, 0] - uR - d_true)[valid & smooth])
            s["n"] += int(smooth.sum())
    rows = []
    for name, s in stats.items():
        err = np.concatenate(s["err"])
        rows.append(
            {
                "matcher": name,
                "points": str(s["n"]),
                "valid %": f"{100 * np.concatenate(s['valid']).mean():.1f}",
                "median err px": f"{np.median(err):.3f}",
                "p95 err px": f"{np.percentile(err, 95):.2f}",
                "gross >1px % of valid": f"{100 * np.mean(err > 1):.2f}",
                "ms / 300 pts": f"{np.median(s['ms']):.1f}",
            }
        )
    return rows


# ---------------------------------------------------------------------------- frontend
def run_frontend(
    rig: StereoRig, frames, config: FrontendConfig | None = None
) -> tuple[list[FrontendOutput], np.ndarray]:
    """frames: iterable of (stamp_ns, left, right, R_body_prev_cur) -> (outputs, CPU ms per
    frame); process CPU time is inflated less than wall time by a loaded machine."""
    fe = StereoFrontend(rig, config)
    outs, cpu = [], []
    for s, left, right, R in frames:
        c0 = time.process_time()
        outs.append(fe.process(s, left, right, R))
        cpu.append(1e3 * (time.process_time() - c0))
    return outs, np.array(cpu)


def timing_row(name: str, run: tuple[list[FrontendOutput], np.ndarray]) -> dict[str, str]:
    outs, cpu_all = run
    t = np.array([o.timing_ms for o in outs[1:]])  # frame 0 includes one-off set-up
    cpu = cpu_all[1:]
    kf = np.array([o.is_keyframe for o in outs[1:]])
    valid_stereo = [o.n_stereo_inliers / max(len(o.landmark_ids), 1) for o in outs if o.is_keyframe]
    return {
        "sequence": name,
        "frames": str(len(outs)),
        "KFs": str(int(kf.sum()) + 1),
        "mean ms": f"{t.mean():.1f}",
        "median ms": f"{np.median(t):.1f}",
        "p95 ms": f"{np.percentile(t, 95):.1f}",
        "KF mean ms": f"{t[kf].mean():.1f}" if kf.any() else "-",
        "KF p95 ms": f"{np.percentile(t[kf], 95):.1f}" if kf.any() else "-",
        "non-KF mean ms": f"{t[~kf].mean():.1f}" if (~kf).any() else "-",
        "CPU ms mean": f"{cpu.mean():.1f}",
        "CPU KF / non-KF": f"{cpu[kf].mean():.1f} / {cpu[~kf].mean():.1f}",
        "stereo valid %": f"{100 * np.mean(valid_stereo):.0f}",
    }


def best_run(rig, frames, repeats: int) -> tuple[list[FrontendOutput], np.ndarray]:
    """The run with the lowest mean frame time (the machine is shared)."""
    runs = [run_frontend(rig, frames) for _ in range(repeats)]
    return min(runs, key=lambda run: np.mean([o.timing_ms for o in run[0][1:]]))


def euroc_frames(root: Path):
    from chimera.io.euroc import EurocDataset

    ds = EurocDataset.open(root)
    bias = ds.imu_gyro[:400].mean(axis=0)  # V1_01 starts at rest
    R_BI = ds.imu.T_BS[:3, :3]
    frames, prev = [], None
    for f in ds:
        R = None if prev is None else integrate_gyro(f.imu_gyro, f.imu_stamps_ns, prev, bias, R_BI)
        frames.append((f.stamp_ns, f.left, f.right, R))
        prev = f.stamp_ns
    return StereoRig.from_calibration(ds.cam0, ds.cam1), frames


def accuracy_row(name: str, data: Rendered, idx: list[int], outs) -> dict[str, str]:
    errs, carried = [], []
    kfs = [(k, o) for k, o in zip(idx, outs, strict=True) if o.is_keyframe]
    for (k0, _), (k1, o1) in itertools.pairwise(kfs):
        if o1.t_lkf_cur is None:
            continue
        T = invert_pose(data.T_W_Lrect(k0)) @ data.T_W_Lrect(k1)
        errs.append(np.linalg.norm(o1.t_lkf_cur - T[:3, 3]) / max(np.linalg.norm(T[:3, 3]), 1e-9))
    for a, b in itertools.pairwise(outs):
        carried.append(b.n_tracked / max(len(a.landmark_ids), 1))
    mono_ok = (
        np.mean(
            [
                o.mono_status in (TrackingStatus.VALID, TrackingStatus.LOW_DISPARITY)
                for _, o in kfs[1:]
            ]
        )
        if len(kfs) > 1
        else float("nan")
    )
    return {
        "run": name,
        "KFs": str(len(kfs)),
        "KF-KF t err % (median)": f"{100 * np.median(errs):.2f}" if errs else "-",
        "t err % (max)": f"{100 * np.max(errs):.2f}" if errs else "-",
        "tracks carried %": f"{100 * np.median(carried):.1f}",
        "mono VALID %": f"{100 * mono_ok:.0f}",
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--euroc", type=Path, default=DEFAULT_EUROC)
    ap.add_argument("--scene", default="room", choices=["room", "warehouse"])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)

    times = 4.0 + 0.05 * np.arange(args.frames)  # moving part of the synthetic trajectory
    t0 = time.perf_counter()
    data = Rendered(args.scene, args.seed, times)
    print(
        f"rendered {args.frames} stereo frames ({args.scene}, seed {args.seed}) in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    print_table(
        "Sparse stereo matching vs rendered depth (smooth-depth GFTT corners, 752x480)",
        bench_stereo(data, list(range(0, args.frames, max(args.frames // 8, 1))), args.repeats),
    )

    rows = []
    for stride in (1, 3):
        idx = list(range(0, args.frames, stride))
        for use_imu in (True, False):
            frames = [
                (
                    int(data.stamps_ns[k]),
                    data.left[k],
                    data.right[k],
                    data.R_body(p, k) if (use_imu and i > 0) else None,
                )
                for i, (p, k) in enumerate(zip([idx[0], *idx[:-1]], idx, strict=True))
            ]
            outs, _ = run_frontend(data.rig, frames)
            name = f"{'IMU rotation' if use_imu else 'no IMU'}, every {stride}. frame"
            rows.append(accuracy_row(name, data, idx, outs))
    print_table(
        f"Frontend on the rendered {args.scene} sequence: KF-to-KF stereo-RANSAC "
        "translation vs ground truth",
        rows,
    )

    timing = []
    if args.euroc.exists():
        rig, frames = euroc_frames(args.euroc)
        timing.append(timing_row(f"EuRoC {args.euroc.name}", best_run(rig, frames, args.repeats)))
    else:
        print(f"\n(EuRoC data not found at {args.euroc}: skipped)")
    frames = [
        (int(data.stamps_ns[k]), data.left[k], data.right[k], data.R_body(k - 1, k) if k else None)
        for k in range(args.frames)
    ]
    timing.append(timing_row(f"rendered {args.scene}", best_run(data.rig, frames, args.repeats)))
    print_table(
        f"Frontend time per frame (752x480, default config; best of {args.repeats} runs)", timing
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
