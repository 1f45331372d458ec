"""Dense-stereo benchmark: cost per frame and map quality of the SGBM depth, old vs new filters.

Usage::

    .venv/bin/python benchmarks/stereo.py --euroc DATASET [--stride 6] [--no-accuracy]

On a ``chimera synth`` sequence (ideally ``--impair difficult``), with ground-truth poses:

* **cost**: CPU ms per full-size frame of ``StereoDepth`` on one OpenCV thread (process CPU time
  of a single-threaded call, so a loaded machine inflates it less than wall time), for the
  previous defaults (full-size SGBM, SGBM's own sub-pixel disparity, span edge filter) and the
  current ones (half-size SGBM on 752 px images, full-size sub-pixel refinement, depth-error
  bound, slope-invariant edge filter, planar gap filling), with 3-way SGBM and full-size
  matching as variants, interleaved frame by frame so the methods see the same load;
* **accuracy**: each variant's depth fused with the dataset's ``semantic0`` labels (corrupted in
  a ``difficult`` dataset) at ground-truth poses, scored against the ground-truth points: mesh
  RMSE, precision (vertices within the threshold), completeness, and the share of the surface
  ``depth0`` sees within ``max_ray_length`` in the same frames that the mesh covers (what
  stereo could have covered; as ``benchmarks/mapping.py``), mIoU and label ECE;
  ``depth0`` (the renderer's exact depth) as the reference row.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from mapping import seen_mask  # benchmarks/mapping.py: the same "surface depth0 saw"

PREVIOUS = {  # the defaults before sub-pixel refinement (main at 9a5f1b1)
    "stereo_scale": 1.0,
    "stereo_edge_mode": "fill",
    "stereo_edge_jump_px": 0.5,
    "stereo_min_texture": 1.0,
    "stereo_hole_margin_px": 1,
    "stereo_refine_iterations": 0,
    "stereo_max_depth_sigma_m": 0.0,
    "stereo_fill_gap_px": 0,
    "mesh_min_component_vertices": 0,  # the raw mesh, the posterior as label_prob
    "mesh_min_label_island_vertices": 0,
    "mesh_label_island_keep_ratio": 0.0,
    "label_confidence_base": 0.0,
}
VARIANTS: dict[str, dict[str, object]] = {
    "previous defaults": PREVIOUS,
    "previous, 3-way": {**PREVIOUS, "stereo_mode": "3way"},
    "defaults": {},
    "defaults, full size": {"stereo_scale": 1.0},
    "defaults, 3-way": {"stereo_mode": "3way"},
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--euroc", type=Path, required=True, help="chimera synth dataset")
    p.add_argument("--stride", type=int, default=6, help="map every n-th frame")
    p.add_argument("--cost-frames", type=int, default=10)
    p.add_argument("--no-accuracy", action="store_true", help="cost table only")
    args = p.parse_args()

    import cv2
    from scipy.spatial import cKDTree

    from chimera.eval.map_metrics import evaluate_map
    from chimera.io.euroc import EurocDataset, ns_to_seconds
    from chimera.semantics import (
        MappingConfig,
        RawDepth,
        StereoDepth,
        TsdfIntegrator,
        extract_mesh,
        interpolate_poses,
    )
    from chimera.semantics.objects import clean_mesh

    ds = EurocDataset.open(args.euroc)
    configs = {name: MappingConfig(**kv) for name, kv in VARIANTS.items()}  # type: ignore[arg-type]
    stereo = {name: StereoDepth(ds.cam0, ds.cam1, c) for name, c in configs.items()}

    cv2.setNumThreads(1)
    step = max(1, len(ds) // args.cost_frames)
    cost: dict[str, list[float]] = {name: [] for name in stereo}
    for k in range(0, len(ds), step)[: args.cost_frames]:
        f = ds.frame(k)
        for name, st in stereo.items():
            c0 = time.process_time()
            st(f.left, f.right, f.semantic)
            cost[name].append((time.process_time() - c0) * 1e3)
    cv2.setNumThreads(-1)
    w, h = ds.cam0.resolution
    print(f"{args.euroc.name}: StereoDepth CPU ms per {w}x{h} frame, one OpenCV thread")
    print(f"{'variant':20s} {'median':>8s} {'p95':>8s}")
    for name, ms in cost.items():
        print(f"{name:20s} {np.median(ms):8.1f} {np.percentile(ms, 95):8.1f}")
    if args.no_accuracy:
        return

    gt_points, gt_labels = ds.gt_points()
    stamps = ns_to_seconds(ds.stereo_stamps_ns)
    poses, ok = interpolate_poses(ds.ground_truth.trajectory(), stamps)
    idx = [k for k in range(0, len(ds), args.stride) if ok[k]]
    frames = [ds.frame(k) for k in idx]
    T_wc = [poses[k] @ ds.cam0.T_BS for k in idx]
    base = MappingConfig()
    raw = RawDepth(ds.cam0)
    depth0 = [raw(f.depth, f.semantic, f.left) for f in frames]
    posed = [{"depth": d.depth, "rays": d.rays, "T": T} for d, T in zip(depth0, T_wc, strict=True)]
    seen = seen_mask(gt_points, posed, base)
    names = dict(zip(ds.labels.ids.tolist(), ds.labels.names, strict=True))

    def score(depth_frames, cfg):
        integ = TsdfIntegrator(cfg, ds.labels.ids)
        for d, T in zip(depth_frames, T_wc, strict=True):
            integ.integrate(d.depth, T, rays=d.rays, labels=d.labels, intensity=d.intensity)
        m = extract_mesh(integ.grid, integ.class_ids, cfg.mesh_min_weight)
        # as chimera map's final mesh: fragments dropped, islands relabelled, calibrated prob
        m = clean_mesh(
            m, cfg.mesh_min_component_vertices, cfg.mesh_min_label_island_vertices,
            cfg.label_confidence_base, cfg.mesh_label_island_keep_ratio,
        )  # fmt: skip
        r = evaluate_map(
            m.vertices, m.labels, gt_points, gt_labels, class_names=names,
            vertex_label_prob=m.label_prob,
        )  # fmt: skip
        d = cKDTree(m.vertices).query(gt_points[seen], workers=-1)[0]
        return r, float(np.mean(d <= r.threshold))

    rows = [("depth0 (ground truth)", score(depth0, base))]
    for name, st in stereo.items():
        rows.append((name, score([st(f.left, f.right, f.semantic) for f in frames], configs[name])))
    print(
        f"\n{len(idx)} frames (every {args.stride}th), ground-truth poses; depth0 sees "
        f"{seen.mean() * 100:.1f} % of the ground-truth points within {base.max_ray_length:g} m "
        "(of seen: the share of those with a mesh vertex within the threshold, as "
        "benchmarks/mapping.py; precision: mesh vertices within it)"
    )
    head = f"{'depth':22s} {'RMSE cm':>8s} {'prec %':>7s} {'compl %':>8s} {'of seen %':>9s}"
    print(f"{head} {'mIoU':>6s} {'ECE':>6s}")
    for name, (m, of_seen) in rows:
        print(
            f"{name:22s} {m.accuracy_rmse * 100:8.2f} {m.precision * 100:7.1f} "
            f"{m.completeness * 100:8.1f} {of_seen * 100:9.1f} {m.miou or 0.0:6.3f} "
            f"{m.label_ece or 0.0:6.3f}"
        )


if __name__ == "__main__":
    main()
