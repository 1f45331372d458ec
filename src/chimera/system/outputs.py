"""Everything a run writes into its folder, rewritten atomically at checkpoints and at the end.

Each file is complete whenever it exists: an interrupted run leaves the last checkpoint's (or
the interrupt's) consistent set of trajectories, meshes, pose graph, timing and status. The
sections of timing.json and status.json come from the stages themselves (``timing()``,
``status()``); a stage that is off has no section. Every command writes the same schema.
"""

from __future__ import annotations

import dataclasses
import re
import resource
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from chimera.core.trajectory import Trajectory
from chimera.io.atomic import atomic_open, atomic_write_json
from chimera.io.euroc import LabelTable
from chimera.io.ply import write_ply
from chimera.io.tum import write_tum
from chimera.system.stages import PoseSourceStage, ReportingStage, StageTiming, write_mesh
from chimera.system.system import SlamSystem

if TYPE_CHECKING:
    from chimera.semantics.marching_cubes import Mesh


class MemoryMonitor:
    """Resident memory over the run, sampled by a thread of its own (the calling thread blocks
    on full queues, and would miss the busiest moments), with its peak and trend."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.t0 = time.perf_counter()
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="chimera-memory", daemon=True)

    def start(self) -> None:
        self.samples.append((time.perf_counter() - self.t0, current_rss_mb()))
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.samples.append((time.perf_counter() - self.t0, current_rss_mb()))

    def summary(self) -> dict[str, Any]:
        samples = list(self.samples)
        mb = np.array([m for _, m in samples])
        # medians per quarter of the run: robust to the short peaks of a mesh or PGO solve
        quarters = [float(np.median(q)) for q in np.array_split(mb, 4) if len(q)]
        return {
            "peak_rss_mb": peak_rss_mb(),
            "rss_mb_first": float(mb[0]) if len(mb) else None,
            "rss_mb_last": float(mb[-1]) if len(mb) else None,
            "rss_mb_median_by_quarter": quarters,
            # last quarter against the second (the first is warm-up): ~0 when memory is flat
            "rss_growth_after_warmup_mb": quarters[3] - quarters[1] if len(quarters) == 4 else None,
            "rss_mb_samples": [[round(t, 3), round(m, 2)] for t, m in samples],
        }


def current_rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * resource.getpagesize() / 2**20
    except (OSError, ValueError, IndexError):
        return peak_rss_mb()


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


@dataclasses.dataclass
class RunTrajectories:
    vio: Trajectory | None  # keyframes
    frames: Trajectory | None
    imu: Trajectory | None
    pgo: Trajectory | None  # keyframes after loop closures


def trajectories(system: SlamSystem) -> RunTrajectories:
    t = system.trajectories
    pgo = None
    if system.pose_graph is not None:
        pg = system.pose_graph.trajectory()  # keyframes 0..k-1, k <= recorded while it catches up
        kf_stamps = t.keyframes.stamps_ns()
        if len(pg) and len(kf_stamps) >= len(pg):
            pgo = Trajectory.from_poses(kf_stamps[: len(pg)] * 1e-9, pg.poses)
    return RunTrajectories(t.keyframes.trajectory(), t.frames.trajectory(), t.imu.trajectory(), pgo)


def _stages(system: SlamSystem) -> list[ReportingStage]:
    return [system.source, *system.keyframe_stages]


def _name(stage: ReportingStage) -> str:
    """``LoopClosureStage`` → ``loop_closure``."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", type(stage).__name__.removesuffix("Stage")).lower()


def _duration_s(system: SlamSystem) -> float:
    if system.vio is not None:
        return system.trajectories.duration_s
    stamps = list(system.source.stats.outputs)
    return stamps[-1] - stamps[0] if len(stamps) > 1 else 0.0


def timing(
    system: SlamSystem, wall_s: float, cpu_s: float, memory: MemoryMonitor
) -> dict[str, Any]:
    """timing.json: per-stage milliseconds, seconds per stage, output rates, speed and memory."""
    merged = StageTiming()
    for stage in _stages(system):
        t = stage.timing()
        merged.stages.update(t.stages)
        merged.seconds.update(t.seconds)
        merged.outputs.update(t.outputs)
        merged.lags.update(t.lags)
        merged.extra.update(t.extra)
    duration = _duration_s(system)
    rates = {k: (n / duration if duration > 0 else None) for k, n in merged.outputs.items()}
    return {
        "mode": "sequential" if system.config.system.sequential else "threaded",
        **merged.extra,
        "stages": merged.stages,
        "stage_seconds": merged.seconds,
        "output_counts": merged.outputs,
        "output_rates_hz": rates,
        # how far behind a live stream each output appeared (wall vs data clock; < 0: ahead)
        "output_lag_s": merged.lags,
        "total_wall_s": wall_s,
        "sequence_duration_s": duration,
        "real_time_factor": duration / wall_s if wall_s > 0 else None,
        # CPU time of this process (all threads): the load-independent cost on a shared machine
        "total_cpu_s": cpu_s,
        "real_time_factor_cpu": duration / cpu_s if cpu_s > 0 else None,
        "memory": memory.summary(),
    }


def status(system: SlamSystem, finished: bool, interrupted: bool) -> dict[str, Any]:
    """status.json: what happened (VIO incidents, loops found and kept, map coverage, notes)."""
    stages = _stages(system)
    out: dict[str, Any] = {
        "finished": finished,
        "interrupted": interrupted,
        "dataset": str(system.dataset.root),
        "frames_total": len(system.dataset),
        "stages": [_name(s) for s in stages],
        "notes": list(system.notes),
        "dataset_problems": list(system.dataset.problems),
    }
    for stage in stages:
        out.update(stage.status())
    return out


def write_map_files(
    out_dir: Path,
    mesh: Mesh,
    labels: LabelTable | None,
    labels_csv: Path | None,
    stats: dict[str, Any],
) -> None:
    """``mesh.ply`` (grey intensity), ``semantic_mesh.ply`` (label colours, label and its
    probability per vertex), ``labels.csv`` (the dataset's, copied) and ``map_stats.json``."""
    grey = np.clip(np.rint(mesh.intensity), 0, 255).astype(np.uint8)
    write_ply(out_dir / "mesh.ply", mesh.vertices, mesh.faces, np.repeat(grey[:, None], 3, axis=1))
    colors = (
        labels.color_lut()[mesh.labels]
        if labels is not None
        else np.full((len(mesh.labels), 3), 128, np.uint8)
    )
    write_ply(
        out_dir / "semantic_mesh.ply", mesh.vertices, mesh.faces, colors,
        {"label": mesh.labels, "label_prob": mesh.label_prob},
    )  # fmt: skip
    if labels_csv is not None and labels_csv.is_file():
        with atomic_open(out_dir / "labels.csv", "wb") as f:
            f.write(labels_csv.read_bytes())
    atomic_write_json(out_dir / "map_stats.json", stats)


def write_objects(run_dir: Path, system: SlamSystem) -> None:
    """``objects.json``: the object instances of the final semantic mesh (connected components
    per label), also shown in the live view. Only at the end: the map changes until then."""
    mp = system.mapping
    if mp is None or mp.latest is None or mp.labels is None:
        return
    from chimera.semantics.objects import map_objects, write_objects_json

    m = mp.latest
    objects = map_objects(
        m.vertices, m.faces, m.labels, mp.labels, merge_distance=mp.integrator.grid.voxel_size
    )
    write_objects_json(run_dir / "objects.json", objects)
    if system.viz.enabled and objects:
        lo = np.array([o.bbox_min for o in objects])
        hi = np.array([o.bbox_max for o in objects])
        with system.viz.at(mp.mesh_stats.outputs[-1] if mp.mesh_stats.outputs else 0.0) as v:
            v.log_objects((lo + hi) / 2, (hi - lo) / 2, [f"{o.name} {o.id}" for o in objects])


def write_outputs(
    run_dir: Path,
    system: SlamSystem,
    timing_info: dict[str, Any],
    finished: bool,
    interrupted: bool,
) -> RunTrajectories:
    """(Re)write every output file of the run from the system's current state."""
    trajs = trajectories(system)
    for name, tr in (
        ("trajectory.tum", trajs.vio),
        ("trajectory_frames.tum", trajs.frames),
        ("trajectory_imu.tum", trajs.imu),
        ("trajectory_pgo.tum", trajs.pgo),
    ):
        if tr is not None:
            write_tum(run_dir / name, tr)
    if system.mesher is not None:
        write_mesh(run_dir / "mesh_local.ply", system.mesher.latest)
        atomic_write_json(run_dir / "mesh_stats.json", system.mesher.summary())
    if system.pose_graph is not None and system.keyframes:
        system.pose_graph.write_g2o(str(run_dir / "pose_graph.g2o"))
    mp = system.mapping
    mesh = None if mp is None else mp.latest  # an extraction replaces it, never changes it
    if mp is not None and mesh is not None:
        ds = system.dataset
        src = system.source
        skipped = src.without_pose if isinstance(src, PoseSourceStage) else 0
        with mp.lock:  # the map's figures while no frame is integrated; the files after
            stats = mp.map_stats(mesh, skipped)
        write_map_files(run_dir, mesh, mp.labels, ds.root / "semantics" / "labels.csv", stats)
        if finished:
            write_objects(run_dir, system)
    atomic_write_json(run_dir / "timing.json", timing_info)
    atomic_write_json(run_dir / "status.json", status(system, finished, interrupted))
    return trajs
