"""VIO benchmark: full stereo VIO next to IMU-only dead reckoning and stereo-only VO, same run.

Usage::

    .venv/bin/python benchmarks/vio.py [--scenes room warehouse] [--seeds 0 1] [--duration 40]
        [--work-dir /tmp/chimera_bench_vio] [--euroc PATH ...] [--modes structureless projection]
        [--init auto|ground-truth] [--start-s 0]

Sequences are synthesized with ``chimera.datasets.generate`` (cached in ``--work-dir``: a 40 s
sequence takes minutes to render); any EuRoC path can be added with ``--euroc``. For each one:

* VIO in each backend ``--modes`` (structureless smart factors = Kimera; projection = explicit
  landmarks), auto-initialized (``--start-s`` > 1.5 starts the synthetic runs while moving, to
  exercise the visual-inertial alignment);
* IMU-only: dead reckoning of the raw IMU from the structureless run's initial state and bias;
* stereo-only VO: the frontend's keyframe-to-keyframe stereo RANSAC motions chained from the
  same initial pose.

All are scored on the keyframe stamps of the structureless run (ATE after SE(3) alignment, RPE
over 1 s), VIO also at every frame. Timing: wall and CPU real-time factors (sequence duration /
time; CPU time is the load-independent figure on a shared machine), frontend ms per frame,
backend ms per keyframe, and resident memory growth over the second half of the run.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import gtsam
import numpy as np

from chimera.core.trajectory import Trajectory
from chimera.eval import ate, rpe
from chimera.io.euroc import EurocDataset
from chimera.vio import NavEstimate, StereoVio, VioConfig
from tables import print_table

REPO = Path(__file__).resolve().parents[1]
DEFAULT_EUROC = REPO.parent / "shared" / "data" / "euroc_v101_micro"


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@dataclass
class Run:
    kf_stamps: list[int] = field(default_factory=list)
    kf_poses: list[np.ndarray] = field(default_factory=list)
    frame_stamps: list[int] = field(default_factory=list)
    frame_poses: list[np.ndarray] = field(default_factory=list)
    vo_steps: list[tuple[int, np.ndarray | None]] = field(default_factory=list)
    init: NavEstimate | None = None
    wall_s: float = 0.0
    cpu_s: float = 0.0
    duration_s: float = 0.0
    frontend_ms: float = float("nan")
    backend_ms: float = float("nan")
    rss_growth_mb: float = float("nan")
    failures: int = 0
    init_method: str | None = None


def run_vio(ds: EurocDataset, cfg: VioConfig, start: int) -> Run:
    pipe = StereoVio.from_dataset(ds, cfg)
    out = Run()
    n = len(ds) - start
    rss_half = None
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(start, len(ds)):
        s = pipe.process(ds.frame(k))
        if k - start == n // 2:
            rss_half = rss_mb()
        if not s.initialized:
            continue
        if out.init is None:
            out.init = NavEstimate(s.stamp_ns, s.pose.copy(), s.velocity.copy(), s.bias.copy())
        out.frame_stamps.append(s.stamp_ns)
        out.frame_poses.append(s.pose)
        if s.is_keyframe:
            out.kf_stamps.append(s.stamp_ns)
            out.kf_poses.append(s.pose)
            out.vo_steps.append((s.stamp_ns, pipe.vo_body_motion(s.frontend)))
    out.wall_s = time.perf_counter() - wall0
    out.cpu_s = time.process_time() - cpu0
    out.duration_s = (ds.stereo_stamps_ns[-1] - ds.stereo_stamps_ns[start]) * 1e-9
    out.frontend_ms = float(np.mean(pipe.frontend_ms)) if pipe.frontend_ms else float("nan")
    out.backend_ms = float(np.mean(pipe.backend_ms)) if pipe.backend_ms else float("nan")
    out.rss_growth_mb = rss_mb() - rss_half if rss_half is not None else float("nan")
    out.failures = pipe.backend.stats.failures
    out.init_method = pipe.report.init_method
    return out


def imu_dead_reckoning(ds: EurocDataset, cfg: VioConfig, init: NavEstimate, stamps: list[int]):
    """Integrate the raw IMU from the VIO's initial state and bias, sampled at ``stamps``."""
    from chimera.vio.imu import ImuBuffer, ImuNoise

    buf = ImuBuffer()
    buf.append(ds.imu_stamps_ns, ds.imu_acc, ds.imu_gyro)
    pim = gtsam.PreintegratedImuMeasurements(
        ImuNoise.from_calibration(ds.imu, cfg.imu).preintegration_params(), init.imu_bias()
    )
    poses, t_prev = [], init.stamp_ns
    for t in stamps:
        buf.integrate(pim, t_prev, t)
        t_prev = t
        poses.append(pim.predict(init.nav_state(), init.imu_bias()).pose().matrix())
    return np.array(poses)


def stereo_vo(
    init: NavEstimate, steps: list[tuple[int, np.ndarray | None]]
) -> tuple[np.ndarray, int]:
    """Chain keyframe-to-keyframe stereo motions (identity where stereo RANSAC failed)."""
    T, poses, misses = init.pose.copy(), [], 0
    for i, (_, step) in enumerate(steps):
        if i > 0:
            if step is None:
                misses += 1
            else:
                T = T @ step
        poses.append(T.copy())
    return np.array(poses), misses


def score(gt: Trajectory, stamps: list[int], poses: np.ndarray) -> tuple[float, float]:
    est = Trajectory.from_poses(np.asarray(stamps) * 1e-9, np.asarray(poses))
    a = ate(gt, est).stats["rmse"]
    try:
        r = rpe(gt, est, delta=1.0, delta_unit="s").stats["rmse"]
    except Exception:  # too short for a 1 s pair
        r = float("nan")
    return a, r


def dataset_paths(args: argparse.Namespace) -> list[tuple[str, Path, int]]:
    from chimera.datasets import generate

    out = []
    for scene in args.scenes:
        for seed in args.seeds:
            path = args.work_dir / f"{scene}_s{seed}_{args.duration:g}s"
            if not (path / "mav0").is_dir():
                print(f"synthesizing {path} ...", flush=True)
                generate(path, scene, args.duration, seed, overwrite=True)
            out.append((f"{scene} s{seed}", path, round(args.start_s * 20)))
    for p in args.euroc:
        out.append((Path(p).name, Path(p), 0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["room", "warehouse"])
    ap.add_argument("--seeds", nargs="*", type=int, default=[0, 1])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--work-dir", type=Path, default=Path("/tmp/chimera_bench_vio"))
    ap.add_argument(
        "--euroc", nargs="*", default=[str(DEFAULT_EUROC)] if DEFAULT_EUROC.is_dir() else []
    )
    ap.add_argument("--modes", nargs="*", default=["structureless", "projection"])
    ap.add_argument("--init", default="auto", choices=["auto", "ground-truth"])
    ap.add_argument("--start-s", type=float, default=0.0, help="synthetic runs start here")
    args = ap.parse_args()

    acc_rows, time_rows = [], []
    for name, path, start in dataset_paths(args):
        ds = EurocDataset.open(path)
        if ds.ground_truth is None:
            print(f"{name}: no ground truth, skipped")
            continue
        gt = ds.ground_truth.trajectory()
        runs = {}
        for mode in args.modes:
            cfg = VioConfig()
            cfg.backend.mode = mode
            cfg.init.method = args.init
            runs[mode] = run_vio(ds, cfg, start)
        ref = runs[args.modes[0]]
        if ref.init is None:
            print(f"{name}: VIO never initialized")
            continue
        row: dict[str, str] = {"sequence": name, "init": str(ref.init_method)}
        for mode, r in runs.items():
            if not r.kf_stamps:
                row[f"{mode} ATE"] = row[f"{mode} RPE"] = "n/a"
                continue
            a, rp = score(gt, r.kf_stamps, np.array(r.kf_poses))
            af, _ = score(gt, r.frame_stamps, np.array(r.frame_poses))
            row[f"{mode[:6]} ATE kf/fr"] = f"{a:.4f}/{af:.4f}"
            row[f"{mode[:6]} RPE"] = f"{rp:.4f}"
            time_rows.append(
                {
                    "sequence": name,
                    "mode": mode,
                    "dur s": f"{r.duration_s:.1f}",
                    "wall s": f"{r.wall_s:.1f}",
                    "RTF wall": f"{r.duration_s / r.wall_s:.2f}",
                    "RTF cpu": f"{r.duration_s / r.cpu_s:.2f}",
                    "frontend ms": f"{r.frontend_ms:.1f}",
                    "backend ms/KF": f"{r.backend_ms:.1f}",
                    "KFs": str(len(r.kf_stamps)),
                    "fail": str(r.failures),
                    "RSS +MB 2nd half": f"{r.rss_growth_mb:.1f}",
                }
            )
        imu = imu_dead_reckoning(ds, VioConfig(), ref.init, ref.kf_stamps)
        a, rp = score(gt, ref.kf_stamps, imu)
        row["IMU-only ATE"], row["IMU-only RPE"] = f"{a:.4f}", f"{rp:.4f}"
        vo, misses = stereo_vo(ref.init, ref.vo_steps)
        a, rp = score(gt, ref.kf_stamps, vo)
        row["VO ATE"], row["VO RPE"] = f"{a:.4f}", f"{rp:.4f}"
        row["VO gaps"] = str(misses)
        acc_rows.append(row)
        print_table(f"{name} [m]", acc_rows[-1:])

    print_table(
        "accuracy [m]: ATE after SE(3) alignment (keyframes/frames), RPE over 1 s", acc_rows
    )
    print_table(
        "timing (shared 2-core machine: wall times are noisy, CPU RTF is the stable figure)",
        time_rows,
    )


if __name__ == "__main__":
    main()
