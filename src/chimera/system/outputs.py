"""Everything a run writes into its folder, rewritten atomically at checkpoints and at the end.

Each file is complete whenever it exists: an interrupted run leaves the last checkpoint's (or
the interrupt's) consistent set of trajectories, meshes, pose graph, timing and status.
"""

from __future__ import annotations

import copy
import dataclasses
import resource
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from chimera.core.trajectory import Trajectory
from chimera.io.atomic import atomic_write_json
from chimera.io.ply import write_ply
from chimera.io.tum import write_tum
from chimera.semantics import MapResult, write_map
from chimera.system.system import SlamSystem
from chimera.vio.runner import timing_stats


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
    pg = system.pose_graph.trajectory()  # keyframes 0..k-1, k <= recorded while it catches up
    kf_stamps = t.keyframes.stamps_ns()
    pgo = None
    if len(pg) and len(kf_stamps) >= len(pg):
        pgo = Trajectory.from_poses(kf_stamps[: len(pg)] * 1e-9, pg.poses)
    return RunTrajectories(t.keyframes.trajectory(), t.frames.trajectory(), t.imu.trajectory(), pgo)


def timing(
    system: SlamSystem, wall_s: float, cpu_s: float, memory: MemoryMonitor
) -> dict[str, Any]:
    """timing.json: per-stage milliseconds, seconds per stage, output rates, speed and memory."""
    v = system.vio
    pipe = v.pipeline
    duration = system.trajectories.duration_s
    stages: dict[str, Any] = {
        "vio_per_frame": timing_stats(v.stats.ms),
        "frontend_per_frame": timing_stats(pipe.frontend_ms),
        "backend_per_keyframe": timing_stats(pipe.backend_ms),
    }
    seconds = {"vio": sum(v.stats.ms) / 1e3}
    outputs = {
        "imu_state": v.imu_states,
        "frame_state": len(v.stats.outputs),
        "keyframe_state": v.keyframes,
    }
    if system.mesher is not None:
        stages["mesher_per_keyframe"] = timing_stats(system.mesher.stats.ms)
        seconds["mesher"] = sum(system.mesher.stats.ms) / 1e3
        outputs["local_mesh"] = len(system.mesher.stats.outputs)
    lc = system.loop_closure
    stages["loop_closure_per_keyframe"] = timing_stats(lc.stats.ms)
    stages["pgo_per_optimization"] = timing_stats(lc.pgo_stats.ms)
    seconds["loop_closure"] = sum(lc.stats.ms) / 1e3
    seconds["pgo"] = sum(lc.pgo_stats.ms) / 1e3
    outputs["loop_closures"] = len(lc.loops)
    outputs["pgo_trajectory"] = len(lc.pgo_stats.outputs)
    if system.mapping is not None:
        mp = system.mapping
        stages["mapping_per_keyframe"] = timing_stats(mp.stats.ms)
        stages["global_mesh_per_extraction"] = timing_stats(mp.mesh_stats.ms)
        seconds["mapping"] = sum(mp.stats.ms) / 1e3
        seconds["global_mesh"] = sum(mp.mesh_stats.ms) / 1e3
        outputs["global_mesh"] = len(mp.mesh_stats.outputs)
    rates = {k: (n / duration if duration > 0 else None) for k, n in outputs.items()}
    return {
        "mode": "sequential" if system.config.system.sequential else "threaded",
        "stages": stages,
        "stage_seconds": seconds,
        "output_counts": outputs,
        "output_rates_hz": rates,
        "total_wall_s": wall_s,
        "sequence_duration_s": duration,
        "real_time_factor": duration / wall_s if wall_s > 0 else None,
        "total_cpu_s": cpu_s,
        "real_time_factor_cpu": duration / cpu_s if cpu_s > 0 else None,
        "memory": memory.summary(),
    }


def status(system: SlamSystem, finished: bool, interrupted: bool) -> dict[str, Any]:
    """status.json: what happened (VIO incidents, loops found and kept, map coverage, notes)."""
    pipe = system.vio.pipeline
    report = _snapshot(pipe.report)
    lc = system.loop_closure
    det = lc.detector
    out: dict[str, Any] = {
        "finished": finished,
        "interrupted": interrupted,
        "dataset": str(system.dataset.root),
        "frames_total": len(system.dataset),
        "frames_processed": len(system.vio.stats.outputs),
        "keyframes": system.vio.keyframes,
        "notes": list(system.notes),
        "dataset_problems": list(system.dataset.problems),
        "vio": report,
        "vio_backend": pipe.backend.stats.as_dict(),
        "loop_closure": {
            "enabled": det is not None,
            "detected": [
                {
                    "query_id": lp.query_id,
                    "match_id": lp.match_id,
                    "query_stamp": lp.query_stamp,
                    "match_stamp": lp.match_stamp,
                    "mono_inliers": lp.mono_inliers,
                    "stereo_inliers": lp.stereo_inliers,
                }
                for lp in lc.loops
            ],
            "accepted_by_pgo": [list(p) for p in system.pose_graph.accepted],
            "rejected_by_pgo": [list(p) for p in system.pose_graph.rejected],
            "optimizations": system.pose_graph.optimizations,
            "detector": None if det is None else _snapshot(det.stats, skip=("timing_ms",)),
        },
    }
    if system.mapping is not None:
        out["mapping"] = {
            "integrated_keyframes": len(system.mapping.frames),
            "skipped_keyframes": system.mapping.skipped,
        }
    return out


def _snapshot(obj: Any, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """A dataclass's fields, each copied in one C-level call: another thread may be updating
    them (``dataclasses.asdict`` iterates in Python and can see a dict change size)."""
    return {
        f.name: copy.copy(getattr(obj, f.name))
        for f in dataclasses.fields(obj)
        if f.name not in skip
    }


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
        mesh = system.mesher.latest
        write_ply(run_dir / "mesh_local.ply", mesh.vertices, mesh.faces)
    if system.vio.keyframes:
        system.pose_graph.write_g2o(str(run_dir / "pose_graph.g2o"))
    mp = system.mapping
    if mp is not None and mp.latest is not None:
        ds = system.dataset
        with mp.lock:
            write_map(
                run_dir, MapResult(mp.integrator, mp.latest, list(mp.frames), mp.skipped),
                ds.labels if ds.has_semantics else None, ds.root / "semantics" / "labels.csv",
            )  # fmt: skip
    atomic_write_json(run_dir / "timing.json", timing_info)
    atomic_write_json(run_dir / "status.json", status(system, finished, interrupted))
    return trajs
