"""Global mesh extraction: this tree's MeshExtractor against a baseline revision, same grid.

Usage::

    PYTHONPATH=src .venv/bin/python benchmarks/mesh_extraction.py DATASET [--baseline-rev REV]
        [--every 5] [--stride 1] [--max-frames 400]

Integrates DATASET's depth0 (a ``chimera synth`` sequence) at ground-truth poses with the default
``MappingConfig`` and, every ``--every`` integrated frames, extracts the mesh with both
extractors back to back (periodic extractions within ``mapping.mesh_max_blocks``, the last one
complete), as the system's global mesh does. Reports CPU time (``time.process_time``) per
extraction and checks that both final meshes hold the same vertices and labels. The baseline
is ``src/chimera/semantics/marching_cubes.py`` at ``--baseline-rev`` (git), loaded as a module.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MODULE = "src/chimera/semantics/marching_cubes.py"


def load_baseline(rev: str):
    """The extractor module of revision ``rev``."""
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(
        ["git", "-C", str(root), "show", f"{rev}:{MODULE}"], check=True, capture_output=True,
        text=True,
    ).stdout  # fmt: skip
    path = Path(tempfile.mkdtemp()) / "baseline_marching_cubes.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("baseline_marching_cubes", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def same_mesh(a, b, voxel_size: float) -> bool:
    """Same vertex positions (to 1e-6 voxel) with the same labels, in any order."""
    if len(a.vertices) != len(b.vertices) or len(a.faces) != len(b.faces):
        return False
    oa, ob = np.lexsort(a.vertices.T), np.lexsort(b.vertices.T)
    close = np.abs(a.vertices[oa] - b.vertices[ob]).max(initial=0.0) < 1e-6 * voxel_size
    return bool(close and np.array_equal(a.labels[oa], b.labels[ob]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--baseline-rev", default="135ec75", help="git revision of the baseline")
    ap.add_argument("--every", type=int, default=5, help="extract every N integrated frames")
    ap.add_argument("--stride", type=int, default=1, help="integrate every K-th frame")
    ap.add_argument("--max-frames", type=int, default=400)
    args = ap.parse_args()

    from chimera.io.euroc import EurocDataset, ns_to_seconds
    from chimera.semantics import (
        MappingConfig,
        MeshExtractor,
        RawDepth,
        TsdfIntegrator,
        interpolate_poses,
    )

    base = load_baseline(args.baseline_rev)
    ds = EurocDataset.open(args.dataset)
    if not ds.has_depth:
        sys.exit(f"{args.dataset}: no depth0")
    poses, ok = interpolate_poses(ds.ground_truth.trajectory(), ns_to_seconds(ds.stereo_stamps_ns))
    raw = RawDepth(ds.cam0)
    cfg = MappingConfig()
    integ = TsdfIntegrator(cfg, ds.labels.ids if ds.labels is not None else None)
    extractors = {
        f"baseline {args.baseline_rev}": base.MeshExtractor(
            cfg.mesh_min_weight, cfg.mesh_max_blocks
        ),
        "this tree": MeshExtractor(cfg.mesh_min_weight, cfg.mesh_max_blocks),
    }
    cpu: dict[str, list[float]] = {name: [] for name in extractors}
    meshes: dict[str, object] = {}
    remeshed: list[int] = []
    idx = [k for k in range(0, len(ds), args.stride) if ok[k]][: args.max_frames]
    for n, k in enumerate(idx):
        f = ds.frame(k)
        df = raw(f.depth, f.semantic, f.left)
        T = poses[k] @ ds.cam0.T_BS
        integ.integrate(df.depth, T, rays=df.rays, labels=df.labels, intensity=df.intensity)
        if n == 0:  # warm-up: load the numba caches of both
            for ex in (base.MeshExtractor(), MeshExtractor()):
                ex.extract(integ.grid, integ.class_ids)
        last = n == len(idx) - 1
        if (n + 1) % args.every and not last:
            continue
        for name, ex in extractors.items():
            t0 = time.process_time()
            meshes[name] = ex.extract(integ.grid, integ.class_ids, complete=last)
            cpu[name].append(time.process_time() - t0)
        remeshed.append(extractors["this tree"].remeshed)
    names = list(extractors)
    print(
        f"{args.dataset}: {len(idx)} frames, {integ.grid.num_blocks} blocks, "
        f"{len(remeshed)} extractions, blocks re-meshed per extraction mean "
        f"{np.mean(remeshed):.0f} max {max(remeshed)}"
    )
    print("| extractor | CPU ms / extraction (mean) | median | p95 | total s |")
    print("|---|---|---|---|---|")
    for name in names:
        ms = np.array(cpu[name]) * 1e3
        print(
            f"| {name} | {ms.mean():.1f} | {np.median(ms):.1f} | "
            f"{np.percentile(ms, 95):.1f} | {ms.sum() / 1e3:.2f} |"
        )
    ratio = sum(cpu[names[0]]) / max(sum(cpu[names[1]]), 1e-12)
    same = same_mesh(meshes[names[0]], meshes[names[1]], cfg.voxel_size)
    print(f"speed-up {ratio:.2f}x; final meshes equivalent: {same}")


if __name__ == "__main__":
    main()
