"""Robust registration benchmark: chimera.gnc.register next to Open3D's correspondence RANSAC.

1. TEASER's synthetic benchmark cases (reference R, t, s; up to 90 % outliers, with scale), with
   the errors of TEASER++'s own stored estimate for comparison;
2. the Stanford bunny (scaled to unit size) with generated correspondences: 1000 per trial,
   Gaussian noise sigma = 1 mm, 50-99 % outliers uniform in the bounding box, several seeds.

Targets: rotation error < 1 deg and translation error < 1 cm at up to 95 % outliers; time per 1000
correspondences beside Open3D's RANSAC (``pip install open3d-cpu``; the column is skipped when it
is not importable). Times are wall-clock on a shared machine: noisy.

    .venv/bin/python benchmarks/registration.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from chimera.core.geometry import rotation_angle
from chimera.gnc import register
from chimera.io.ply import read_ply

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "registration"


def errors(R_est, t_est, R, t) -> tuple[float, float]:
    return float(np.degrees(rotation_angle(R_est.T @ R))), float(np.linalg.norm(t_est - t))


def open3d_ransac(src, dst, threshold):
    """Open3D's RANSAC on index correspondences; None when Open3D is not installed."""
    try:
        import open3d as o3d
    except ImportError:
        return None
    reg = o3d.pipelines.registration
    ps, pd = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
    ps.points = o3d.utility.Vector3dVector(src)
    pd.points = o3d.utility.Vector3dVector(dst)
    corr = o3d.utility.Vector2iVector(np.column_stack([np.arange(len(src))] * 2))
    tic = time.perf_counter()
    res = reg.registration_ransac_based_on_correspondence(
        ps,
        pd,
        corr,
        threshold,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    T = np.asarray(res.transformation)
    return T[:3, :3], T[:3, 3], time.perf_counter() - tic


def teaser_cases() -> None:
    root = DATA / "teaser_benchmark_synthetic"
    if not root.exists():
        print("(TEASER benchmark cases not available)")
        return
    print("TEASER synthetic benchmark (with scale)")
    print(
        f"  {'case':<12} {'N':>4} {'outl':>5} | {'rot err':>9} {'t err':>9} {'s err':>9} "
        f"{'time':>8} | TEASER++ stored: {'rot':>8} {'t':>9}"
    )
    for d in sorted(root.iterdir()):
        src, dst = read_ply(d / "src.ply").vertices, read_ply(d / "dst.ply").vertices
        R = np.loadtxt(d / "R_ref.csv", delimiter=",")
        t = np.loadtxt(d / "t_ref.csv", delimiter=",")
        s = float(np.loadtxt(d / "s_ref.csv"))
        params = (d / "parameters.txt").read_text()
        bound = float(params.split("Noise Bound:")[1].split()[0])
        outl = float(params.split("Outlier Ratio:")[1].split()[0])
        tic = time.perf_counter()
        res = register(src, dst, bound, estimate_scale=True)
        el = time.perf_counter() - tic
        er, et = errors(res.rotation, res.translation, R, t)
        tr, tt = errors(
            np.loadtxt(d / "R_est.csv", delimiter=","),
            np.loadtxt(d / "t_est.csv", delimiter=","),
            R,
            t,
        )
        print(
            f"  {d.name:<12} {len(src):>4} {outl:>5.2f} | {er:8.4f}° {et * 100:7.3f}cm "
            f"{abs(res.scale - s):9.2e} {el * 1e3:6.1f}ms | {'':>16} {tr:7.4f}° {tt * 100:7.3f}cm"
        )


def bunny(seeds: int) -> None:
    path = DATA / "bunny" / "bun_zipper_res3.ply"
    if not path.exists():
        print("(bunny not available)")
        return
    pts = read_ply(path).vertices
    pts = (pts - pts.mean(axis=0)) / np.ptp(pts, axis=0).max()
    sigma, n = 0.001, 1000
    bound = sigma * np.sqrt(11.34) * 1.5  # 99 % chi(3) radius, with margin
    print(f"\nbunny, {n} correspondences, sigma {sigma * 1e3:.0f} mm, bound {bound * 1e3:.1f} mm")
    print(
        f"  {'outliers':>8} | {'chimera: max rot':>16} {'max t':>9} {'ok':>5} {'ms/1000':>8} | "
        f"{'Open3D RANSAC: max rot':>22} {'max t':>9} {'ok':>5} {'ms/1000':>8}"
    )
    for rate in (0.5, 0.8, 0.9, 0.95, 0.99):
        ours, theirs = [], []
        for seed in range(seeds):
            rng = np.random.default_rng(1000 * seed + int(rate * 100))
            src = pts[rng.choice(len(pts), n, replace=len(pts) < n)]
            R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
            t = rng.uniform(-1, 1, 3)
            dst = src @ R.T + t + rng.normal(0, sigma, (n, 3))
            out = rng.random(n) < rate
            dst[out] = rng.uniform(dst.min(axis=0), dst.max(axis=0), (out.sum(), 3))
            tic = time.perf_counter()
            res = register(src, dst, bound)
            ours.append((*errors(res.rotation, res.translation, R, t), time.perf_counter() - tic))
            # RANSAC at 99 % outliers runs its 100k iterations for ~2 min per trial and fails
            o3 = open3d_ransac(src, dst, bound) if rate <= 0.95 else None
            if o3 is not None:
                theirs.append((*errors(o3[0], o3[1], R, t), o3[2]))

        def cells(rows):
            a = np.array(rows)
            ok = int(np.sum((a[:, 0] < 1.0) & (a[:, 1] < 0.01)))
            return (
                f"{a[:, 0].max():15.3f}° {a[:, 1].max() * 100:7.3f}cm {ok:>2}/{len(a):<2} "
                f"{np.median(a[:, 2]) * 1e3 * 1000 / n:8.1f}"
            )

        right = cells(theirs) if theirs else "(skipped or open3d not installed)"
        print(f"  {rate:>8.2f} | {cells(ours)} | {right:>22}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    teaser_cases()
    bunny(args.seeds)


if __name__ == "__main__":
    main()
