"""Regular VIO benchmark: ATE and landmark error with and without ``vio.backend.regularities``.

Usage::

    .venv/bin/python benchmarks/regular_vio.py [--work DIR] [--duration 12] [--scale 0.5]
        [--cases room:301 warehouse:401 room:302:difficult semireal:room:303] [--json out.json]

Each case is ``scene:seed[:impairment]`` (``difficult`` = ``chimera synth --impair difficult``)
or ``semireal:scene:seed`` (the real V1_02 EuRoC motion and IMU of ``../shared/data``; skipped
when absent). The seeds are fresh: the regularity settings were tuned on room seed 21 and the
oracle room (seed 4242) only (and, session 2, the explicit landmarks' noise and gate on room and
warehouse seed 9133). Both runs of a case use the same dataset, the default
configuration (auto initialization) and one thread (the sequential, deterministic order).

Columns: keyframe ATE after SE(3) alignment (the baseline is regularities off), the landmark
error (median distance of every keyframe's live landmarks, moved by the same alignment, to the
dataset's ground-truth surface points ``semantics/gt_labeled_points.npz``, which lie on a 2 cm
grid: the distances carry up to ~1.4 cm of grid quantization in both columns), the planes and
constrained landmarks, and the backend's mean time per keyframe off and on (relative only: the
machine is shared).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from chimera.core.trajectory import Trajectory
from chimera.datasets import generate, load_impairments
from chimera.eval import ate
from chimera.io.euroc import EurocDataset
from chimera.io.gt_points import read_gt_points
from chimera.vio.config import VioConfig
from chimera.vio.regular_factors import RegularFactors
from chimera.vio.stereo_vio import State, StereoVio

EXTRAS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "euroc_extras"
DEFAULT_CASES = [
    "room:301",
    "room:302",
    "warehouse:401",
    "warehouse:402",
    "room:303:difficult",
    "warehouse:403:difficult",
    "semireal:room:304",
]


def dataset(work: Path, case: str, duration: float, scale: float) -> Path | None:
    """Generate (once) the dataset of ``case``; None if its inputs are missing."""
    out = work / case.replace(":", "_")
    if (out / "mav0").exists():
        return out
    parts = case.split(":")
    if parts[0] == "semireal":
        gt = EXTRAS / "V1_02_medium_state_groundtruth_estimate0.csv"
        imu = EXTRAS / "V1_02_medium_excerpt_40s" / "mav0" / "imu0" / "data.csv"
        if not (gt.exists() and imu.exists()):
            return None
        generate(out, parts[1], duration, int(parts[2]), scale=scale, motion_from=gt, imu_from=imu)
    else:
        impair = load_impairments(parts[2]) if len(parts) > 2 else None
        generate(out, parts[0], duration, int(parts[1]), scale=scale, impairments=impair)
    return out


def _time_structure(vio: StereoVio) -> list[float]:
    """CPU ms of each keyframe's plane step (mesh, detection, tracking), if regularities are on."""
    vision = vio.backend._vision
    out: list[float] = []
    if not isinstance(vision, RegularFactors):
        return out
    step = vision.observe_structure

    def timed(*args: Any) -> None:
        t0 = time.thread_time()
        step(*args)
        out.append((time.thread_time() - t0) * 1e3)

    vision.observe_structure = timed  # type: ignore[method-assign,assignment]
    return out


def run(root: Path, regularities: bool, tree: cKDTree) -> dict[str, float]:
    ds = EurocDataset.open(root)
    cfg = VioConfig()
    cfg.backend.regularities = regularities
    vio = StereoVio.from_dataset(ds, cfg)
    stamps, poses, clouds = [], [], []
    cpu_ms: list[float] = []  # backend step, this thread's CPU time (other processes excluded)
    structure_ms = _time_structure(vio)
    for i in range(len(ds)):
        job = vio.track(ds.frame(i))
        if isinstance(job, State):
            s = job
        else:
            t0 = time.thread_time()
            s = vio.estimate(job)
            cpu_ms.append((time.thread_time() - t0) * 1e3)
        if s.initialized and s.is_keyframe:
            stamps.append(s.stamp_ns * 1e-9)
            poses.append(s.pose)
            lm = vio.backend.landmarks(3)
            if lm:
                clouds.append(np.array(list(lm.values())))
    gt = ds.ground_truth
    assert gt is not None
    err = ate(gt.trajectory(), Trajectory.from_poses(np.array(stamps), np.array(poses)))
    A = err.alignment
    pts = np.concatenate(clouds) @ A[:3, :3].T + A[:3, 3]
    dist, _ = tree.query(pts)
    reg = vio.backend.stats.as_dict().get("regularity") or {}
    assert isinstance(reg, dict)
    return {
        "ate_rmse_m": float(np.sqrt(np.mean(err.errors**2))),
        "landmark_median_m": float(np.median(dist)),
        "landmark_mean_m": float(np.mean(dist)),
        "backend_cpu_ms": float(np.mean(cpu_ms)),
        "structure_cpu_ms": float(np.mean(structure_ms)) if structure_ms else 0.0,
        "planes": int(reg.get("planes_detected", 0)),
        "constrained": int(reg.get("landmarks_constrained", 0)),
        "failures": int(vio.backend.stats.failures),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/chimera_regular_bench"))
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--cases", nargs="*", default=DEFAULT_CASES)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    rows = {}
    print(
        "| case | ATE off [cm] | ATE on [cm] | landmarks off [cm] | landmarks on [cm] "
        "| planes | constrained | backend CPU ms/KF off → on | added ms/KF | of which planes |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for case in a.cases:
        t0 = time.perf_counter()
        root = dataset(a.work, case, a.duration, a.scale)
        if root is None:
            print(f"| {case} | skipped: ../shared/data/euroc_extras absent | | | | | | | | |")
            continue
        tree = cKDTree(read_gt_points(root / "semantics" / "gt_labeled_points.npz")[0])
        off, on = run(root, False, tree), run(root, True, tree)
        rows[case] = {"off": off, "on": on, "seconds": time.perf_counter() - t0}
        print(
            f"| {case} | {off['ate_rmse_m'] * 100:.2f} | {on['ate_rmse_m'] * 100:.2f} "
            f"| {off['landmark_median_m'] * 100:.2f} | {on['landmark_median_m'] * 100:.2f} "
            f"| {on['planes']} | {on['constrained']} "
            f"| {off['backend_cpu_ms']:.1f} → {on['backend_cpu_ms']:.1f} "
            f"| {on['backend_cpu_ms'] - off['backend_cpu_ms']:+.1f} "
            f"| {on['structure_cpu_ms']:.1f} |",
            flush=True,
        )
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
