"""Regular VIO benchmark: ATE and landmark error with and without ``vio.backend.regularities``.

Usage::

    .venv/bin/python benchmarks/regular_vio.py [--work DIR] [--duration 10] [--scale 0.5]
        [--cases room:87000 room:87000:difficult semireal:room:87003 ...] [--json out.json]
        [--variant NAME=backend.regularity.KEY=VALUE[,KEY=VALUE] ...]

Each case is ``scene:seed[:impairment]`` (``difficult`` = ``chimera synth --impair difficult``)
or ``semireal:scene:seed`` (the scene rendered along the real V1_02 EuRoC motion with its real
IMU, ``../shared/data/euroc_extras``, the whole 39 s unless ``--semireal-duration``; skipped
when absent). The default cases are session 6's fresh seeds 87000-87004: the settings were
tuned on room seed 21, the oracle room (4242), seed 9133 (session 2), 9161-9163 (session 3),
session 4's rooms 9151 / 9152 ``difficult``, warehouse 9153 and semi-real 9156 / 9157 (fresh
then: 8550-8554) and, session 5, rooms 9101-9105 (9101 / 9103 also ``difficult``), warehouse
9106 (clean and ``difficult``) and semi-real 9107 (20 s), and, session 6, rooms 9301-9304
(9301 / 9302 also ``difficult``), warehouses 9305-9307 (9305 also ``difficult``) and
semi-real 9308 (session 5's fresh seeds were 86000-86004). Every run of a case uses
the same dataset, the default configuration (auto initialization) and one thread (the
sequential, deterministic order). Each ``--variant`` is one more regularities-on run with
those overrides of the VIO config (``backend.regularities=false`` makes it an off run: a
perturbed baseline shows how far a change of nothing can move the ATE).

Columns: keyframe ATE after SE(3) alignment (the baseline is regularities off), the landmark
error (median distance of every keyframe's live landmarks, moved by the same alignment, to the
dataset's ground-truth surface points ``semantics/gt_labeled_points.npz``, which lie on a 2 cm
grid: the distances carry up to ~1.4 cm of grid quantization in both columns), the planes and
constrained landmarks, the backend's mean CPU time per keyframe (this thread's) off and on and
the plane step's (mesh, detection, tracking) share of it (relative only on a shared machine).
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
from chimera.vio.backend import VioBackend
from chimera.vio.config import VioConfig
from chimera.vio.regular_factors import RegularFactors
from chimera.vio.stereo_vio import State, StereoVio

EXTRAS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "euroc_extras"
DEFAULT_CASES = [
    "room:87000",
    "room:87000:difficult",
    "room:87002",
    "room:87002:difficult",
    "warehouse:87001",
    "warehouse:87001:difficult",
    "semireal:room:87003",
    "semireal:room:87004",
]


def dataset(work: Path, case: str, duration: float | None, scale: float) -> Path | None:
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
    backend = vio.backend
    assert isinstance(backend, VioBackend)  # sequential: the backend itself, not a view
    vision = backend._vision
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


def _override(cfg: VioConfig, setting: str) -> None:
    """Apply one ``dotted.key=value`` override to ``cfg`` (the value typed as the current one)."""
    key, _, text = setting.partition("=")
    *path, name = key.split(".")
    obj: Any = cfg
    for part in path:
        obj = getattr(obj, part)
    current = getattr(obj, name)
    if isinstance(current, bool):
        value: Any = text.lower() in ("1", "true", "yes")
    else:
        value = type(current)(text)
    setattr(obj, name, value)


def run(
    root: Path, regularities: bool, tree: cKDTree, overrides: list[str] | None = None
) -> dict[str, Any]:
    ds = EurocDataset.open(root)
    cfg = VioConfig()
    cfg.backend.regularities = regularities
    for setting in overrides or []:
        _override(cfg, setting)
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
        "regularity": dict(reg),
    }


def _variants(specs: list[str]) -> dict[str, list[str]]:
    """``NAME=key=value,key=value`` → {NAME: [key=value, ...]}; "on" (the defaults) first."""
    out: dict[str, list[str]] = {"on": []}
    for spec in specs:
        name, _, rest = spec.partition("=")
        out[name] = [x for x in rest.split(",") if x]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/chimera_regular_bench"))
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument(
        "--semireal-duration",
        type=float,
        default=None,
        help="seconds of the semi-real flights (default: the whole 39 s excerpt)",
    )
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--cases", nargs="*", default=DEFAULT_CASES)
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME=KEY=VALUE[,KEY=VALUE]",
        help="also run regularities on with these vio config overrides, e.g. "
        "sigma2=backend.regularity.point_plane_sigma_m=0.02",
    )
    ap.add_argument("--no-on", action="store_true", help="skip the defaults' 'on' column")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    variants = _variants(a.variant)
    if a.no_on:
        del variants["on"]
    rows: dict[str, Any] = {}
    print(
        "| case | variant | ATE off [cm] | ATE on [cm] | Δ [cm] | landmarks off [cm] "
        "| landmarks on [cm] | planes | constrained | backend CPU ms/KF off → on "
        "| added ms/KF | of which planes |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for case in a.cases:
        t0 = time.perf_counter()
        duration = a.semireal_duration if case.startswith("semireal") else a.duration
        root = dataset(a.work, case, duration, a.scale)
        if root is None:
            print(f"| {case} | skipped: ../shared/data/euroc_extras absent |" + " |" * 10)
            continue
        tree = cKDTree(read_gt_points(root / "semantics" / "gt_labeled_points.npz")[0])
        off = run(root, False, tree)
        rows[case] = {"off": off}
        for name, overrides in variants.items():
            on = run(root, True, tree, overrides)
            rows[case][name] = on
            print(
                f"| {case} | {name} | {off['ate_rmse_m'] * 100:.2f} | {on['ate_rmse_m'] * 100:.2f} "
                f"| {(on['ate_rmse_m'] - off['ate_rmse_m']) * 100:+.2f} "
                f"| {off['landmark_median_m'] * 100:.2f} | {on['landmark_median_m'] * 100:.2f} "
                f"| {on['planes']} | {on['constrained']} "
                f"| {off['backend_cpu_ms']:.1f} → {on['backend_cpu_ms']:.1f} "
                f"| {on['backend_cpu_ms'] - off['backend_cpu_ms']:+.1f} "
                f"| {on['structure_cpu_ms']:.1f} |",
                flush=True,
            )
        rows[case]["seconds"] = time.perf_counter() - t0
        if a.json is not None:  # after every case: a long run keeps what it measured
            a.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
