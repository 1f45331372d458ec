"""Synthetic world benchmark: ray-casting speed and full ``chimera synth`` generation time.

Usage::

    .venv/bin/python benchmarks/synth.py [--duration 30] [--scenes room warehouse] [--frames 20]
        [--skip-generate]

Two tables:

1. Per-image ray casting (752x480, cam0 along the patrol trajectory): the uniform-grid walk
   (Chimera) against testing every box for every ray (baseline, same kernel with one grid
   cell), CPU and wall milliseconds per image.
2. ``generate`` of a ``--duration`` second sequence per scene (stereo PNGs + depth + labels +
   IMU + ground truth + GT points): wall seconds, CPU seconds, frames per second, clean
   (``--impair none``, the baseline) and with the ``difficult`` impairments (motion blur,
   exposure, noise, label failures) in the same run.

The target is 30 s of data (600 stereo frames) in under a minute on 2 cores. On a shared
machine wall time is inflated by other processes; CPU seconds / 2 is the idle-machine bound.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from chimera.datasets import EUROC_CAM0, generate, load_impairments, make_scene, make_trajectory
from chimera.datasets.renderer import ray_table, render_raw


def _cpu() -> float:
    """CPU seconds of this process and its threads (children excluded)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def bench_render(scene_name: str, frames: int) -> list[tuple[str, int, float, float]]:
    scene = make_scene(scene_name, 0)
    traj = make_trajectory(scene, 30.0, 0)
    table = ray_table(EUROC_CAM0)
    poses = [traj.pose(t) @ EUROC_CAM0.T_BS for t in np.linspace(0.0, 30.0, frames)]
    # Baseline: one grid cell holding every box, i.e. each ray tests all boxes.
    brute = dataclasses.replace(
        scene,
        grid_cell=float(scene.size.max()) + 1.0,
        grid_dims=np.ones(3, dtype=np.int64),
        cell_start=np.array([0, scene.n_boxes], dtype=np.int64),
        cell_items=np.arange(scene.n_boxes, dtype=np.int64),
    )
    rows = []
    for label, s, n in (
        ("all boxes per ray (baseline)", brute, min(3, frames)),
        ("uniform grid walk", scene, frames),
    ):
        render_raw(s, table, poses[0])  # compile / warm up
        c, w = _cpu(), time.perf_counter()
        for T in poses[:n]:
            render_raw(s, table, T)
        rows.append((label, n, (_cpu() - c) / n * 1e3, (time.perf_counter() - w) / n * 1e3))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--scenes", nargs="+", default=["room", "warehouse"])
    ap.add_argument("--frames", type=int, default=20, help="images per render timing")
    ap.add_argument("--skip-generate", action="store_true")
    args = ap.parse_args()

    print("\n1. ray casting one 752x480 image (ms per image; shared machine: noisy)")
    print(f"{'scene':<10} {'method':<30} {'images':>6} {'cpu ms':>8} {'wall ms':>8}")
    for name in args.scenes:
        for label, n, cpu_ms, wall_ms in bench_render(name, args.frames):
            print(f"{name:<10} {label:<30} {n:6d} {cpu_ms:8.1f} {wall_ms:8.1f}")

    if args.skip_generate:
        return
    print(f"\n2. chimera synth, {args.duration:g} s sequence (target: 30 s in < 60 s wall)")
    print(
        f"{'scene':<10} {'impair':<10} {'frames':>6} {'wall s':>8} {'cpu s':>8} {'cpu/2 s':>8} "
        f"{'fps':>6}"
    )
    for name in args.scenes:
        for preset in ("none", "difficult"):
            with tempfile.TemporaryDirectory() as tmp:
                c = _cpu()
                report = generate(
                    Path(tmp) / name,
                    name,
                    duration=args.duration,
                    seed=0,
                    impairments=load_impairments(preset),
                )
                cpu = _cpu() - c
                print(
                    f"{name:<10} {preset:<10} {report.frames:6d} {report.seconds:8.1f} "
                    f"{cpu:8.1f} {cpu / 2:8.1f} {report.frames / report.seconds:6.1f}"
                )


if __name__ == "__main__":
    main()
