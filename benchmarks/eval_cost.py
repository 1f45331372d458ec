"""Map metrics on a thinned ground truth against the full one (how ``eval.gt_resolution`` was
chosen): figures and time per resolution, in one run.

Usage::

    .venv/bin/python benchmarks/eval_cost.py [--scene warehouse] [--seed 1601]
        [--resolutions 0 0.02 0.03 0.04 0.05] [--work-dir /tmp/chimera_bench_eval]

The ground truth is a fresh synthetic scene's ``gt_labeled_points.npz`` (a 3 s quarter-size
sequence is enough: the points cover the whole scene). The "mesh" is 5.6 % of those points with
1.2 cm Gaussian noise, the 30 % of the scene with the largest x missing, 10 % of its labels
wrong: the full figures are known to be about 1.2-1.5 cm accuracy, 55 % completeness.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from tables import print_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scene", default="warehouse")
    ap.add_argument("--seed", type=int, default=1601)
    ap.add_argument("--resolutions", nargs="+", type=float, default=[0, 0.02, 0.03, 0.04, 0.05])
    ap.add_argument("--work-dir", type=Path, default=Path("/tmp/chimera_bench_eval"))
    args = ap.parse_args()

    from chimera.datasets import generate
    from chimera.eval.map_metrics import evaluate_map
    from chimera.io.gt_points import read_gt_points

    path = args.work_dir / f"{args.scene}_s{args.seed}"
    if not (path / "mav0").is_dir():
        generate(path, args.scene, 3.0, args.seed, scale=0.25, overwrite=True)
    pts, lab = read_gt_points(path / "semantics/gt_labeled_points.npz")
    rng = np.random.default_rng(7)
    sel = (rng.random(len(pts)) < 0.08) & (pts[:, 0] < np.percentile(pts[:, 0], 70))
    V = pts[sel] + rng.normal(0, 0.012, (int(sel.sum()), 3))
    VL = lab[sel].astype(np.int64)
    wrong = rng.random(len(VL)) < 0.1
    VL[wrong] = rng.integers(1, int(lab.max()) + 1, int(wrong.sum()))
    rows = []
    for r in args.resolutions:
        t0 = time.perf_counter()
        m = evaluate_map(V, VL, pts, lab.astype(np.int64), 0.05, gt_resolution=r)
        rows.append({
            "resolution m": f"{r:g}", "GT scored": str(m.gt_points_scored),
            "seconds": f"{time.perf_counter() - t0:.1f}",
            "accuracy RMSE m": f"{m.accuracy_rmse:.5f}", "completeness": f"{m.completeness:.5f}",
            "compl. mean m": f"{m.completeness_mean:.5f}",
            "sem. accuracy": f"{m.semantic_accuracy:.5f}", "mIoU": f"{m.miou:.5f}",
        })  # fmt: skip
    print_table(f"{len(pts)} GT points, {len(V)} mesh vertices ({path})", rows)


if __name__ == "__main__":
    main()
