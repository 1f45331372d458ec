"""Mapping benchmark: Chimera's TSDF integrator against Open3D, on the same frames in one run.

Usage::

    .venv/bin/python benchmarks/mapping.py [--rgbd DIR] [--euroc DATASET] [--voxel 0.05]
        [--max-frames N] [--stride K] [--threads 1] [--stereo] [--trajectory TRAJ.tum]

``--raycast`` adds rows for the other integrator (ray casting, Kimera's, unless
``mapping.integration`` picks it already); ``--stages`` adds a table of each Chimera row's
thread-CPU ms a frame in each step of the integrator. ``--rgbd``: a 7-Scenes /
tsdf-fusion folder (default: the shared 7-Scenes excerpt); reports time per frame, memory, MB
per m^2 and the mean distance between the two meshes. ``--euroc``: a
synthetic EuRoC-format sequence with depth0 / semantic0 / gt_labeled_points.npz (from ``chimera
synth``; with ``--impair difficult`` the rows compare clean labels, the corrupted ``semantic0`` and
SGBM on the impaired images); reports time per 752x480 frame and accuracy against the ground-truth
points (RMSE, completeness, semantic accuracy, mIoU, label ECE) for depth0 and (``--stereo``) SGBM
depth with ground-truth poses, and SGBM depth with ``--trajectory`` poses (aligned onto the ground
truth first, as for ATE). Open3D (``open3d-cpu==0.19.0``: ScalableTSDFVolume; 0.20: VoxelBlockGrid)
is optional: its column is skipped when it is not importable. Both run on ``--threads`` cores
(OpenMP / TBB limited before the import); Chimera's integrator is single-threaded. Timings on a
shared machine are noisy: compare within one run.

``--score-mesh MESH.ply --euroc DATASET`` only scores a finished mesh (e.g. ``chimera map``'s
``semantic_mesh.ply``): mIoU, label ECE, RMSE, each class's IoU, and the share of the surface
depth0 saw (ground-truth points that depth0 measured within ``--depth-max`` on every
``--seen-stride``-th frame at ground-truth poses, range agreeing to 5 cm + 1 %) with a mesh
vertex within 5 cm -- the README's "% of the seen surface" -- and the same share of the surface
depth0 measured to 2 cm (which leaves out surface hidden just behind the measured one, see
``seen_mask``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

REPO = Path(__file__).resolve().parents[1]
DEFAULT_RGBD = REPO.parent / "shared" / "data" / "rgbd_tsdf" / "7scenes_tsdf_fusion_python_every5th"


@dataclass
class Run:
    """One method on one sequence."""

    name: str
    integrate_ms: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    mesh_s: float = 0.0
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    labels: np.ndarray | None = None
    label_prob: np.ndarray | None = None
    memory_mb: float | None = None
    area_m2: float | None = None
    stage_ms: dict[str, float] = field(default_factory=dict)  # --stages: CPU ms a frame

    def row(self) -> dict[str, str]:
        ms = np.asarray(self.integrate_ms)
        return {
            "method": self.name,
            "ms/frame mean": f"{ms.mean():.1f}",
            "ms/frame p95": f"{np.percentile(ms, 95):.1f}",
            "CPU ms/frame": f"{np.mean(self.cpu_ms):.1f}" if self.cpu_ms else "-",
            "mesh s": f"{self.mesh_s:.2f}",
            "vertices": f"{len(self.vertices) if self.vertices is not None else 0}",
            "memory MB": f"{self.memory_mb:.1f}" if self.memory_mb is not None else "-",
            "MB/m^2": (
                f"{self.memory_mb / self.area_m2:.3f}" if self.memory_mb and self.area_m2 else "-"
            ),
        }


def import_open3d(threads: int):
    """Open3D, or None when it is not installed (the benchmark then skips its column)."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    try:
        import open3d as o3d
    except ImportError as e:  # also OSError-like import failures of its native libraries
        print(f"open3d not importable ({e}); skipping the Open3D column", file=sys.stderr)
        return None
    if hasattr(o3d.utility, "set_max_threads"):
        o3d.utility.set_max_threads(threads)
    return o3d


class Open3dTsdf:
    """ScalableTSDFVolume on 0.19 (metric and correct there), VoxelBlockGrid on 0.20+."""

    def __init__(self, o3d, voxel: float, trunc: float, depth_max: float, K: np.ndarray, shape):
        self.o3d, self.depth_max = o3d, depth_max
        h, w = shape
        self.legacy = o3d.__version__.startswith("0.19")
        if self.legacy:
            self.name = f"Open3D {o3d.__version__} ScalableTSDFVolume"
            self.volume = o3d.pipelines.integration.ScalableTSDFVolume(
                voxel_length=voxel,
                sdf_trunc=trunc,
                color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
            )
            self.intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
            self._color = o3d.geometry.Image(np.zeros((h, w, 3), np.uint8))
        else:
            self.name = f"Open3D {o3d.__version__} VoxelBlockGrid"
            core = o3d.core
            self.vbg = o3d.t.geometry.VoxelBlockGrid(
                attr_names=("tsdf", "weight"),
                attr_dtypes=(core.float32, core.float32),
                attr_channels=((1), (1)),
                voxel_size=voxel,
                block_resolution=16,
                block_count=50000,
            )
            K_shift = K.copy()
            K_shift[:2, 2] += 0.5  # VoxelBlockGrid truncates pixel coordinates
            self.K = core.Tensor(K_shift, core.float64)
            self.trunc_voxels = trunc / voxel

    def integrate(self, depth_m: np.ndarray, T_world_cam: np.ndarray) -> None:
        o3d = self.o3d
        extrinsic = np.linalg.inv(T_world_cam)
        if self.legacy:
            depth = o3d.geometry.Image(np.ascontiguousarray(depth_m, np.float32))
            rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
                self._color, depth, depth_scale=1.0, depth_trunc=self.depth_max,
                convert_rgb_to_intensity=False,
            )  # fmt: skip
            self.volume.integrate(rgbd, self.intr, extrinsic)
        else:
            core = o3d.core
            depth = o3d.t.geometry.Image(core.Tensor(np.ascontiguousarray(depth_m, np.float32)))
            ext = core.Tensor(extrinsic, core.float64)
            coords = self.vbg.compute_unique_block_coordinates(
                depth, self.K, ext, 1.0, self.depth_max, self.trunc_voxels
            )
            self.vbg.integrate(coords, depth, self.K, ext, 1.0, self.depth_max, self.trunc_voxels)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        if self.legacy:
            m = self.volume.extract_triangle_mesh()
            return np.asarray(m.vertices), np.asarray(m.triangles)
        m = self.vbg.extract_triangle_mesh(weight_threshold=1.0).to_legacy()
        return np.asarray(m.vertices), np.asarray(m.triangles)


def mesh_distances(o3d, points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact point-to-triangle distances (Open3D RaycastingScene; vertex KD-tree without it)."""
    if o3d is None:
        from scipy.spatial import cKDTree

        return cKDTree(vertices).query(points)[0]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32))
    )
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def print_table(title: str, rows: list[dict[str, str]]) -> None:
    print(f"\n### {title}\n")
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |")
    print("|" + "|".join("---" for _ in keys) + "|")
    for r in rows:
        print("| " + " | ".join(r.get(k, "-") for k in keys) + " |")


def print_stages(runs: list[Run]) -> None:
    """``--stages``: each Chimera run's thread-CPU ms a frame per integrator step (the rest of
    ``integrate`` is "other")."""
    timed = [r for r in runs if r.stage_ms]
    if not timed:
        return
    names = [n for names in STAGES.values() for n in names]
    rows = []
    for r in timed:
        row = {"method": r.name, "CPU ms/frame": f"{np.mean(r.cpu_ms):.2f}"}
        row.update({n: f"{r.stage_ms.get(n, 0.0):.2f}" for n in names})
        row["other"] = f"{np.mean(r.cpu_ms) - sum(r.stage_ms.values()):.2f}"
        rows.append(row)
    print_table("CPU ms a frame in each integrator step (--stages)", rows)


def seen_mask(
    points: np.ndarray, frames, cfg, tolerance: float = 0.05, rel_tolerance: float = 0.01
) -> np.ndarray:
    """GT points some frame's depth measured within ``max_ray_length`` (projected onto a pixel
    whose range agrees to ``tolerance`` + ``rel_tolerance`` x range; 5 cm + 1 %): the surface
    the map could have covered. The default also counts surface hidden up to that far behind
    the measured one (a wall behind a shelf, a table top's underside): 7 % of the points seen
    in tuning room 9301 (every 3rd frame), half of them more than 5 cm from the depth0 mesh,
    which is half of what that mesh misses; 2 cm + 0 keeps the measured surface only."""
    from chimera.semantics import projective

    seen = np.zeros(len(points), bool)
    pts = np.ascontiguousarray(points, np.float64)
    lookups: dict[int, object] = {}
    for f in frames:
        rays = np.ascontiguousarray(f["rays"], np.float32)
        lk = lookups.setdefault(id(f["rays"]), projective.pixel_lookup(rays))
        rng, _ = projective.pixel_ranges(
            np.ascontiguousarray(f["depth"], np.float32), rays, lk.ray_norm,
            cfg.min_ray_length, cfg.max_ray_length, False,
        )  # fmt: skip
        R = f["T"][:3, :3]
        Rt = np.ascontiguousarray(R.T)
        tt = -Rt @ f["T"][:3, 3]
        projective.mark_visible(
            pts, seen, rng, lk.table, lk.x0, lk.y0, lk.inv_cell, Rt, tt, tolerance, rel_tolerance
        )
    return seen


#: The integrator's steps (``--stages``), by the module the integrator calls each through.
STAGES = {
    "chimera.semantics.projective": (
        "integrate_blocks", "label_groups", "edge_label_weights", "touched_blocks",
        "pixel_ranges", "range_pyramid", "carve_candidates",
    ),
    "chimera.semantics.integrator": (
        "region_check_weights", "label_bands", "_bundle_points", "_cast_rays",
    ),
}  # fmt: skip


class StageTimes:
    """Thread-CPU seconds spent in each integrator step while the context is open (the
    functions are wrapped for its duration): which step a frame's time goes to."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._saved: list[tuple[object, str, object]] = []

    def _wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            t0 = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] = self.seconds.get(name, 0.0) + time.thread_time() - t0

        return timed

    def __enter__(self) -> StageTimes:
        import importlib

        for module_name, names in STAGES.items():
            module = importlib.import_module(module_name)
            for name in names:
                fn = getattr(module, name)
                self._saved.append((module, name, fn))
                setattr(module, name, self._wrap(name, fn))
        return self

    def __exit__(self, *exc) -> None:
        for module, name, fn in self._saved:
            setattr(module, name, fn)
        self._saved.clear()


def run_chimera(frames, cfg, label_ids, name: str, stages: bool = False) -> tuple[Run, object]:
    from contextlib import nullcontext

    from chimera.semantics import TsdfIntegrator, extract_mesh

    def integrate(integ, f):
        return integ.integrate(
            f["depth"], f["T"], rays=f.get("rays"), K=f.get("K"), labels=f.get("labels"),
            intensity=f.get("gray"),
        )  # fmt: skip

    integrate(TsdfIntegrator(cfg, label_ids), frames[0])  # warm-up: load the numba cache
    integ = TsdfIntegrator(cfg, label_ids)
    run = Run(name)
    with StageTimes() if stages else nullcontext() as timer:
        for f in frames:
            st = integrate(integ, f)
            run.integrate_ms.append(st.seconds * 1e3)
            run.cpu_ms.append(st.cpu_seconds * 1e3)
    if timer is not None:
        run.stage_ms = {k: v * 1e3 / len(frames) for k, v in timer.seconds.items()}
    t0 = time.perf_counter()
    mesh = extract_mesh(integ.grid, integ.class_ids, cfg.mesh_min_weight)
    run.mesh_s = time.perf_counter() - t0
    run.vertices, run.faces, run.labels = mesh.vertices, mesh.faces, mesh.labels
    run.label_prob = mesh.label_prob
    run.memory_mb = integ.grid.memory_bytes() / 1e6
    run.area_m2 = mesh.area()
    return run, integ


def run_open3d(o3d, frames, voxel, trunc, depth_max, K, shape) -> Run:
    Open3dTsdf(o3d, voxel, trunc, depth_max, K, shape).integrate(
        frames[0]["depth_pinhole"], frames[0]["T"]
    )
    tsdf = Open3dTsdf(o3d, voxel, trunc, depth_max, K, shape)
    run = Run(tsdf.name)
    for f in frames:
        t0, c0 = time.perf_counter(), time.process_time()  # process CPU: all of its threads
        tsdf.integrate(f["depth_pinhole"], f["T"])
        run.integrate_ms.append((time.perf_counter() - t0) * 1e3)
        run.cpu_ms.append((time.process_time() - c0) * 1e3)
    t0 = time.perf_counter()
    run.vertices, run.faces = tsdf.mesh()
    run.mesh_s = time.perf_counter() - t0
    return run


def bench_rgbd(args, o3d) -> None:
    from chimera.semantics import MappingConfig
    from chimera.semantics.rgbd_folder import RgbdFolder

    folder = RgbdFolder(args.rgbd)
    idx = range(0, len(folder), args.stride)[: args.max_frames]
    frames = []
    for i in idx:
        f = folder.frame(i)
        frames.append(
            {"depth": f.depth, "depth_pinhole": f.depth, "T": f.T_world_cam, "K": folder.K,
             "gray": f.gray}
        )  # fmt: skip
    cfg = MappingConfig(voxel_size=args.voxel, max_ray_length=args.depth_max)
    ours, _ = run_chimera(frames, cfg, None, "Chimera (1 core)", args.stages)
    runs = [ours]
    if args.raycast:
        raycast = cfg.model_copy(update={"integration": "raycast"})
        runs.append(run_chimera(frames, raycast, None, "Chimera raycast (1 core)", args.stages)[0])
    extra = ""
    if o3d is not None:
        theirs = run_open3d(
            o3d,
            frames,
            args.voxel,
            cfg.truncation,
            args.depth_max,
            folder.K,
            frames[0]["depth"].shape,
        )
        runs.append(theirs)
        a = mesh_distances(o3d, ours.vertices, theirs.vertices, theirs.faces)
        b = mesh_distances(o3d, theirs.vertices, ours.vertices, ours.faces)
        extra = (
            f"mesh-to-mesh, Chimera vertices -> Open3D mesh: mean {a.mean() * 100:.2f} cm, "
            f"median {np.median(a) * 100:.2f} cm; Open3D vertices -> Chimera mesh: mean "
            f"{b.mean() * 100:.2f} cm, median {np.median(b) * 100:.2f} cm "
            f"(voxel {args.voxel * 100:g} cm)"
        )
    h, w = frames[0]["depth"].shape
    print_table(
        f"{Path(args.rgbd).name}: {len(frames)} real RGB-D frames {w}x{h}, voxel {args.voxel} m",
        [r.row() for r in runs],
    )
    if extra:
        print("\n" + extra)
    print_stages(runs)


def aligned_estimate(gt, path: Path):
    """An odometry TUM file rigidly aligned onto the ground truth (as for ATE) and its ATE RMSE.

    The estimate lives in its own world frame; the map is scored in the ground-truth frame.
    """
    from chimera.core.trajectory import Trajectory
    from chimera.eval.trajectory_metrics import ate
    from chimera.io.tum import read_tum

    est = read_tum(path)
    errors = ate(gt, est, align="se3")
    rmse = float(np.sqrt(np.mean(errors.errors**2)))
    return Trajectory.from_poses(est.stamps, errors.alignment @ est.poses), rmse


def bench_euroc(args, o3d) -> None:
    import cv2

    from chimera.eval.map_metrics import evaluate_map
    from chimera.io.euroc import EurocDataset, ns_to_seconds
    from chimera.semantics import MappingConfig, RawDepth, StereoDepth, interpolate_poses

    ds = EurocDataset.open(args.euroc)
    if not ds.has_depth:
        print(f"{args.euroc}: no depth0, skipping the synthetic benchmark", file=sys.stderr)
        return
    gt = ds.gt_points()
    stamps = ns_to_seconds(ds.stereo_stamps_ns)
    gt_traj = ds.ground_truth.trajectory()
    gt_poses, ok = interpolate_poses(gt_traj, stamps)
    pose_sets = {"GT poses": gt_poses}
    if args.trajectory:
        est, rmse = aligned_estimate(gt_traj, args.trajectory)
        est_poses, est_ok = interpolate_poses(est, stamps)
        ok &= est_ok
        pose_sets[f"{args.trajectory.name} (ATE {rmse * 100:.1f} cm)"] = est_poses
    cam = ds.cam0
    K = cam.K
    w, h = cam.resolution
    # Open3D needs a pinhole image: undistort depth with nearest-neighbour remapping
    mapx, mapy = cv2.initUndistortRectifyMap(K, cam.distortion, None, K, (w, h), cv2.CV_32FC1)
    raw = RawDepth(cam)
    cfg = MappingConfig(voxel_size=args.voxel, max_ray_length=args.depth_max)
    stereo = StereoDepth(ds.cam0, ds.cam1, cfg) if args.stereo or args.trajectory else None
    # a `chimera synth --impair` dataset keeps the uncorrupted labels beside the corrupted ones
    clean_dir = Path(args.euroc) / "mav0" / "semantic0_clean" / "data"
    clean_labels: dict[int, np.ndarray] = {}
    depth_frames, stereo_frames = [], []
    idx = [k for k in range(0, len(ds), args.stride) if ok[k]][: args.max_frames]
    for k in idx:
        f = ds.frame(k)
        df = raw(f.depth, f.semantic, f.left)
        clean_png = clean_dir / f"{int(ds.stereo_stamps_ns[k])}.png"
        if clean_png.is_file():
            clean_labels[k] = cv2.imread(str(clean_png), cv2.IMREAD_UNCHANGED)
        depth_frames.append(
            {"k": k, "depth": df.depth, "rays": df.rays, "labels": df.labels,
             "gray": df.intensity,
             "depth_pinhole": cv2.remap(f.depth, mapx, mapy, cv2.INTER_NEAREST)}
        )  # fmt: skip
        if stereo is not None:
            sf = stereo(f.left, f.right, f.semantic)
            stereo_frames.append(
                {"k": k, "depth": sf.depth, "rays": sf.rays, "labels": sf.labels,
                 "gray": sf.intensity}
            )  # fmt: skip

    def posed(frames, poses):
        return [{**f, "T": poses[f["k"]] @ cam.T_BS} for f in frames]

    label_ids = ds.labels.ids if ds.labels is not None else None
    names = dict(zip(ds.labels.ids.tolist(), ds.labels.names, strict=True)) if ds.labels else None
    quality = Path(args.euroc) / "semantics" / "labels_2d_quality.json"
    miou_2d = json.loads(quality.read_text()).get("miou_2d") if quality.is_file() else None
    corrupted = " (corrupted labels)" if clean_labels else ""
    runs = []
    if len(clean_labels) == len(depth_frames) and clean_labels:
        frames = [{**f, "labels": clean_labels[f["k"]]} for f in posed(depth_frames, gt_poses)]
        name = "Chimera depth0, GT poses, clean labels"
        runs.append(run_chimera(frames, cfg, label_ids, name, args.stages)[0])
    runs.append(
        run_chimera(
            posed(depth_frames, gt_poses),
            cfg,
            label_ids,
            f"Chimera depth0, GT poses{corrupted}",
            args.stages,
        )[0]
    )
    if args.raycast:
        runs.append(
            run_chimera(
                posed(depth_frames, gt_poses), cfg.model_copy(update={"integration": "raycast"}),
                label_ids, f"Chimera raycast, depth0, GT poses{corrupted}", args.stages,
            )[0]
        )  # fmt: skip
    for src, poses in pose_sets.items():
        if stereo_frames:
            frames = posed(stereo_frames, poses)
            name = f"Chimera SGBM stereo, {src}{corrupted}"
            stereo_cfg = cfg.model_copy(update={"depth_source": "stereo"})
            runs.append(run_chimera(frames, stereo_cfg, label_ids, name, args.stages)[0])
            if args.raycast:  # the other integrator on the same stereo depth
                mode = "raycast" if stereo_cfg.integration_mode == "projective" else "projective"
                other = stereo_cfg.model_copy(update={"integration": mode})
                other_name = f"{name}, {mode}"
                runs.append(run_chimera(frames, other, label_ids, other_name, args.stages)[0])
    if o3d is not None:
        frames = posed(depth_frames, gt_poses)
        runs.append(run_open3d(o3d, frames, args.voxel, cfg.truncation, args.depth_max, K, (h, w)))
    seen = seen_mask(gt[0], posed(depth_frames, gt_poses), cfg) if gt is not None else None
    rows = []
    for r in runs:
        row = r.row()
        if gt is not None and r.vertices is not None and len(r.vertices):
            m = evaluate_map(
                r.vertices, r.labels, gt[0], gt[1], class_names=names,
                vertex_label_prob=r.label_prob,
            )  # fmt: skip
            clean = "clean labels" in r.name or not corrupted
            if r.labels is not None:
                row["2D mIoU %"] = "100" if clean else f"{miou_2d * 100:.1f}" if miou_2d else "-"
            row["RMSE cm"] = f"{m.accuracy_rmse * 100:.2f}"
            row["completeness %"] = f"{m.completeness * 100:.1f}"
            if seen is not None and seen.any():
                d = cKDTree(r.vertices).query(gt[0][seen], workers=-1)[0]
                row["of seen %"] = f"{np.mean(d <= m.threshold) * 100:.1f}"
            row["sem. acc %"] = f"{m.semantic_accuracy * 100:.1f}" if m.semantic_accuracy else "-"
            row["mIoU %"] = f"{m.miou * 100:.1f}" if m.miou else "-"
            row["label ECE"] = f"{m.label_ece:.3f}" if m.label_ece is not None else "-"
        rows.append(row)
    print_table(f"{Path(args.euroc).name}: {len(idx)} frames {w}x{h}, voxel {args.voxel} m", rows)
    print(
        "\nChimera times cover integration of depth + labels + intensity from the raw "
        "(distorted) pixels (SGBM itself not included); Open3D's cover its integrate call on "
        "pre-undistorted depth. Completeness counts every GT point; 'of seen' only those that "
        "some frame's depth0 measured within max range (5 cm + 1 % agreement)"
        + (f": {seen.mean() * 100:.1f} % of the GT points." if seen is not None else ".")
    )
    print_stages(runs)


def score_mesh(args) -> None:
    """``--score-mesh``: the README's per-map figures for one mesh file."""
    from chimera.eval.map_metrics import evaluate_map_files
    from chimera.io.euroc import EurocDataset, ns_to_seconds
    from chimera.io.ply import read_ply
    from chimera.semantics import MappingConfig, RawDepth, interpolate_poses

    ds = EurocDataset.open(args.euroc)
    points, _ = ds.gt_points()
    poses, ok = interpolate_poses(ds.ground_truth.trajectory(), ns_to_seconds(ds.stereo_stamps_ns))
    raw = RawDepth(ds.cam0)
    frames = []
    for k in range(0, len(ds), args.seen_stride):
        if ok[k]:
            d = raw(ds.frame(k).depth, None, None)
            frames.append({"depth": d.depth, "rays": d.rays, "T": poses[k] @ ds.cam0.T_BS})
    cfg = MappingConfig(max_ray_length=args.depth_max)
    seen = seen_mask(points, frames, cfg)
    measured = seen_mask(points, frames, cfg, 0.02, 0.0)
    labels_csv = Path(args.euroc) / "semantics" / "labels.csv"
    m = evaluate_map_files(
        args.score_mesh,
        Path(args.euroc) / "semantics" / "gt_labeled_points.npz",
        labels_csv if labels_csv.is_file() else None,
    )  # as chimera eval map scores it
    near = cKDTree(read_ply(args.score_mesh).vertices).query(points, workers=-1)[0] <= m.threshold
    ious = " ".join(f"{m.class_names.get(c, c)}={iou:.2f}" for c, iou in m.class_iou.items())
    print(
        f"{args.score_mesh}: mIoU {m.miou or 0:.3f} ECE {m.label_ece or 0:.3f} "
        f"RMSE {m.accuracy_rmse * 100:.2f} cm; of seen (5 cm + 1 %) {near[seen].mean() * 100:.1f} "
        f"%, of measured (2 cm) {near[measured].mean() * 100:.1f} % ({seen.sum()} / "
        f"{measured.sum()} of {len(points)} GT points, frame stride {args.seen_stride}); {ious}"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rgbd", type=Path, default=DEFAULT_RGBD)
    p.add_argument("--euroc", type=Path, default=None)
    p.add_argument(
        "--trajectory", type=Path, default=None, help="TUM odometry body poses for --euroc"
    )
    p.add_argument("--stereo", action="store_true", help="also map --euroc from SGBM stereo")
    p.add_argument(
        "--raycast", action="store_true", help="also run the ray-casting integrator (Kimera's)"
    )
    p.add_argument(
        "--stages", action="store_true", help="also print the CPU ms of each integrator step"
    )
    p.add_argument("--voxel", type=float, default=0.05)
    p.add_argument("--depth-max", type=float, default=5.0)
    p.add_argument("--max-frames", type=int, default=200)
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--score-mesh", type=Path, default=None, help="only score this mesh (--euroc)")
    p.add_argument("--seen-stride", type=int, default=3, help="--score-mesh: depth0 frame stride")
    args = p.parse_args()
    if args.score_mesh is not None:
        score_mesh(args)
        return
    o3d = import_open3d(args.threads)
    if args.rgbd and args.rgbd.exists():
        bench_rgbd(args, o3d)
    else:
        print(f"{args.rgbd}: not found, skipping the RGB-D benchmark", file=sys.stderr)
    if args.euroc is not None:
        bench_euroc(args, o3d)


if __name__ == "__main__":
    main()
