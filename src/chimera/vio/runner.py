"""Run the pipeline over a whole dataset and write the outputs of ``chimera vio``.

Every output is rewritten atomically at checkpoints (every few wall seconds) and once more at
the end or on Ctrl-C, so an interrupted run leaves complete files describing what was done.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from chimera.config import dump_yaml
from chimera.core.trajectory import Trajectory
from chimera.io.atomic import atomic_write_json
from chimera.io.euroc import EurocDataset, StereoFrame
from chimera.io.tum import write_tum
from chimera.vio.config import VioConfig
from chimera.vio.recording import StateRecorder
from chimera.vio.stereo_vio import State, StereoVio

CHECKPOINT_EVERY_S = 5.0
#: Frames whose PNGs are decoded ahead in a worker thread (cv2.imread releases the GIL).
PREFETCH_FRAMES = 3


def _load_images(frame: StereoFrame) -> StereoFrame:
    """Touch the lazy images so they are decoded here; errors resurface in the main thread."""
    for name in ("left", "right"):
        with contextlib.suppress(Exception):
            getattr(frame, name)
    return frame


def timing_stats(ms: list[float]) -> dict[str, float | int]:
    a = np.asarray(ms, dtype=float)
    if a.size == 0:
        return {"count": 0}
    return {
        "count": int(a.size),
        "mean_ms": float(a.mean()),
        "median_ms": float(np.median(a)),
        "p95_ms": float(np.percentile(a, 95)),
        "max_ms": float(a.max()),
    }


@dataclass
class VioResult:
    keyframes: Trajectory | None
    frames: Trajectory | None
    imu: Trajectory | None
    timing: dict[str, Any]
    status: dict[str, Any]


class _Recorder:
    """Accumulates states and writes the output files."""

    def __init__(self, pipeline: StereoVio, ds: EurocDataset, output_dir: Path | None):
        self.pipeline = pipeline
        self.ds = ds
        self.output_dir = output_dir
        self.states = StateRecorder()
        self.frame_ms: list[float] = []
        self.t_start = time.perf_counter()
        self.cpu_start = time.process_time()
        self.first_stamp: int | None = None
        self.last_stamp: int | None = None
        if output_dir is not None:
            output_dir.mkdir(parents=True, exist_ok=True)
            dump_yaml(pipeline.config, output_dir / "config.yaml")

    def add(self, state: State, ms: float) -> None:
        self.frame_ms.append(ms)
        self.states.add(state)

    def result(self, finished: bool, interrupted: bool) -> VioResult:
        wall = time.perf_counter() - self.t_start
        cpu = time.process_time() - self.cpu_start
        duration = self.states.duration_s
        p = self.pipeline
        timing = {
            "frontend_per_frame": timing_stats(p.frontend_ms),
            "backend_per_keyframe": timing_stats(p.backend_ms),
            "pipeline_per_frame": timing_stats(self.frame_ms),
            "total_wall_s": wall,
            "sequence_duration_s": duration,
            "real_time_factor": duration / wall if wall > 0 else None,
            # CPU time of this process (all threads): the load-independent cost on a shared machine
            "total_cpu_s": cpu,
            "real_time_factor_cpu": duration / cpu if cpu > 0 else None,
        }
        r = p.report
        n_kf = max(r.keyframes, 1)
        status = {
            "finished": finished,
            "interrupted": interrupted,
            "dataset": str(self.ds.root),
            "frames_total": len(self.ds),
            "frames_processed": r.frames,
            "keyframes": r.keyframes,
            "initialization": {
                "method": r.init_method,
                "t": None if r.init_stamp_ns is None else r.init_stamp_ns * 1e-9,
                "requested": p.config.init.method,
            },
            "tracked_features_per_frame": r.tracked_features / max(r.frames, 1),
            "mono_ransac_inliers_per_keyframe": r.mono_inliers / n_kf,
            "stereo_ransac_inliers_per_keyframe": r.stereo_inliers / n_kf,
            "new_features_per_keyframe": r.new_features / n_kf,
            "frontend_status_counts": r.frontend_status,
            "backend": p.backend.stats.as_dict(),
            "incidents": {
                "dropped_frames": r.dropped_frames,
                "frames_without_right_image": r.frames_without_right,
                "frames_without_left_image": r.frames_without_left,
                "blank_frames": r.blank_frames,
                "imu_gaps": r.imu_gaps,
                "longest_imu_gap_s": r.longest_imu_gap_s,
                "reinitializations": r.reinitializations,
                "backend_failures": p.backend.stats.failures,
                "backend_recoveries": p.backend.stats.recoveries,
                "stationary_keyframes": r.stationary_keyframes,
                "vision_lost_keyframes": r.vision_lost_keyframes,
            },
            "dataset_problems": list(self.ds.problems),
            "events": r.events,
            "events_total": r.n_events,
        }
        st = self.states
        return VioResult(
            st.keyframes.trajectory(), st.frames.trajectory(), st.imu.trajectory(), timing, status
        )

    def write(self, finished: bool, interrupted: bool) -> VioResult:
        res = self.result(finished, interrupted)
        d = self.output_dir
        if d is None:
            return res
        for name, tr in (
            ("trajectory.tum", res.keyframes),
            ("trajectory_frames.tum", res.frames),
            ("trajectory_imu.tum", res.imu),
        ):
            if tr is not None:
                write_tum(d / name, tr)
        atomic_write_json(d / "timing.json", res.timing)
        atomic_write_json(d / "status.json", res.status)
        return res


def run_vio(
    ds: EurocDataset,
    config: VioConfig | None = None,
    output_dir: str | Path | None = None,
    progress: bool = True,
    max_frames: int | None = None,
    start_frame: int = 0,
    on_state: Callable[[State, StereoVio], None] | None = None,
) -> VioResult:
    """Process the frames of ``ds`` (from ``start_frame``, at most ``max_frames``); write the
    outputs to ``output_dir`` (if given) as it goes. ``on_state`` sees every state (later
    stages such as the mesher hook in there)."""
    pipeline = StereoVio.from_dataset(ds, config)
    rec = _Recorder(pipeline, ds, None if output_dir is None else Path(output_dir))
    first = min(max(start_frame, 0), len(ds))
    n = len(ds) - first if max_frames is None else min(len(ds) - first, max_frames)
    last_checkpoint = time.perf_counter()
    columns = (
        TextColumn("vio"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeRemainingColumn(),
    )
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="chimera-imread")
    ahead: deque[Future[StereoFrame]] = deque()
    with pool, Progress(*columns, console=Console(stderr=True), disable=not progress) as bar:
        task = bar.add_task("vio", total=n, info="")
        try:
            for k in range(n):
                while len(ahead) <= PREFETCH_FRAMES and k + len(ahead) < n:
                    ahead.append(pool.submit(_load_images, ds.frame(first + k + len(ahead))))
                frame = ahead.popleft().result()
                t0 = time.perf_counter()
                state = pipeline.process(frame)
                rec.add(state, (time.perf_counter() - t0) * 1e3)
                if on_state is not None:
                    on_state(state, pipeline)
                if state.is_keyframe or k % 10 == 0:
                    bar.update(task, info=f"KF {pipeline.report.keyframes} {state.status.value}")
                bar.advance(task)
                if time.perf_counter() - last_checkpoint > CHECKPOINT_EVERY_S:
                    rec.write(finished=False, interrupted=False)
                    last_checkpoint = time.perf_counter()
        except KeyboardInterrupt:
            rec.write(finished=False, interrupted=True)
            raise
    return rec.write(finished=True, interrupted=False)
