"""The one runner behind ``chimera vio``, ``chimera map`` and ``chimera run``: a dataset through
the stages ``config.system`` switches on, into an output folder.

Frames are read ahead (their PNGs decoded) in a worker thread, and fed either to the sequential
system or to the stage threads. Every output is rewritten atomically every
``system.checkpoint_period_s`` of wall time and once more at the end; on Ctrl-C the stages stop,
the outputs of what was processed are written with ``interrupted: true`` in status.json, and the
interrupt propagates (the commands keep that folder apart from complete runs:
:mod:`chimera.system.output_folder`). Progress goes to a callback (the CLI draws it); the runner
changes nothing process-wide (heap and thread-pool settings belong to the command line).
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

from chimera.io.euroc import EurocDataset, StereoFrame
from chimera.system.config import ChimeraConfig, save_config
from chimera.system.output_folder import deferred_interrupts
from chimera.system.outputs import MemoryMonitor, RunTrajectories, status, timing, write_outputs
from chimera.system.stages import PoseSourceStage
from chimera.system.system import SlamSystem
from chimera.system.threads import StageThreads
from chimera.viz.visualizer import NullVisualizer

#: Frames whose PNGs are decoded ahead in a worker thread (cv2.imread releases the GIL).
PREFETCH_FRAMES = 3


@dataclass(frozen=True)
class Progress:
    """Where a run is: frames done of the total, and a short line about the stages."""

    done: int
    total: int
    info: str


#: Called after every frame the runner hands on; the CLI implements it with a progress bar.
ProgressCallback = Callable[[Progress], None]


@dataclass
class RunResult:
    run_dir: Path
    trajectories: RunTrajectories
    timing: dict[str, Any]
    status: dict[str, Any]
    metrics: dict[str, Any] | None
    notes: list[str]
    system: SlamSystem


def _read(dataset: EurocDataset, index: int, system: SlamSystem) -> StereoFrame:
    """Read frame ``index`` and decode its images here (cv2 releases the GIL); with the VIO,
    its left image is also rectified here and the right one left to the keyframes that use
    it. A bad image resurfaces in the stages, any other error (or an interrupt) where the
    frame is awaited."""
    frame = dataset.frame(index)
    if system.vio is not None:
        system.vio.pipeline.prepare(frame)
        return frame
    for name in ("left", "right"):
        with contextlib.suppress(Exception):
            getattr(frame, name)
    return frame


def _info(system: SlamSystem) -> str:
    parts = [f"KF {system.keyframes}" if system.vio is not None else f"posed {system.keyframes}"]
    if system.loop_closure is not None and system.loop_closure.detector is not None:
        parts.append(f"loops {len(system.loop_closure.loops)}")
    if system.mapping is not None:
        parts.append(f"mapped {len(system.mapping.frames)}")
    return " ".join(parts)


def run_system(
    dataset: EurocDataset,
    config: ChimeraConfig,
    out_dir: Path,
    *,
    viz: NullVisualizer | None = None,
    poses: PoseSourceStage | None = None,
    on_progress: ProgressCallback | None = None,
    on_checkpoint: Callable[[], None] | None = None,
    max_frames: int | None = None,
    keep_meshes: bool = False,
    evaluate: bool = False,
    config_name: str | None = "config.yaml",
) -> RunResult:
    """Run the stages ``config.system`` switches on over ``dataset`` and write ``out_dir``.

    ``poses``: known poses in place of the VIO (then every ``mapping.frame_stride``-th frame is
    read); ``on_checkpoint``: called after each checkpoint (the CLI hands the heap back);
    ``keep_meshes``: every keyframe's local mesh in ``out_dir/meshes``; ``evaluate``: scores
    against the ground truth and the report (``metrics.json``, ``report.md``);
    ``config_name``: where the resolved configuration is saved (None: not saved).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    if config_name is not None:
        save_config(config, out_dir / config_name)
    keep = out_dir / "meshes" if keep_meshes else None
    system = SlamSystem(dataset, config, viz, poses, keep)
    sc = config.system
    stride = config.mapping.frame_stride if poses is not None else 1
    indices = range(0, len(dataset), stride)
    if max_frames is not None:
        indices = indices[:max_frames]
    n = len(indices)
    memory = MemoryMonitor(sc.memory_sample_period_s)
    memory.start()
    wall0, cpu0 = time.perf_counter(), time.process_time()

    def info_now() -> dict[str, Any]:
        return timing(system, time.perf_counter() - wall0, time.process_time() - cpu0, memory)

    def write(finished: bool, interrupted: bool) -> tuple[RunTrajectories, dict[str, Any]]:
        info = info_now()
        return write_outputs(out_dir, system, info, finished, interrupted), info

    # only a live sensor stream (the VIO) justifies leaving keyframes out; known poses
    # (chimera map) are integrated every one, with back-pressure instead
    threads = (
        None if sc.sequential
        else StageThreads(system, sc.queue_size, degrade=system.vio is not None)
    )  # fmt: skip
    truth = None
    last_checkpoint = time.perf_counter()
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="chimera-imread")
    ahead: deque[Future[StereoFrame]] = deque()
    try:
        with pool:
            for k in range(n):
                while len(ahead) <= PREFETCH_FRAMES and k + len(ahead) < n:
                    ahead.append(pool.submit(_read, dataset, indices[k + len(ahead)], system))
                frame = ahead.popleft().result()
                if threads is None:
                    system.process(frame)
                else:
                    threads.put(frame)
                if on_progress is not None:
                    on_progress(Progress(system.frames_done, n, _info(system)))
                if time.perf_counter() - last_checkpoint > sc.checkpoint_period_s:
                    write(finished=False, interrupted=False)
                    if on_checkpoint is not None:
                        on_checkpoint()
                    last_checkpoint = time.perf_counter()
            if evaluate:  # read and thinned while the stages finish and the outputs are written
                from chimera.system.ground_truth import prefetch_ground_truth

                truth = prefetch_ground_truth(system)
            if threads is not None:
                threads.close()
                threads = None
        if on_progress is not None:
            on_progress(Progress(n, n, _info(system)))
        system.finish()
        info = info_now()
        pending = None
        if evaluate:  # trajectory metrics and the report's figures while the outputs are written
            from chimera.system.evaluation import evaluate_run, start_evaluation

            pending = start_evaluation(out_dir, system, info)
        trajs = write_outputs(out_dir, system, info, finished=True, interrupted=False)
        metrics = None
        if evaluate:
            metrics = evaluate_run(out_dir, system, info, truth, pending)
    except BaseException as e:
        # Ctrl-C or an error: stop every thread at once, keep what was processed
        for f in ahead:
            f.cancel()
        if threads is not None:
            with contextlib.suppress(Exception):
                threads.close(abort=True)
        with contextlib.suppress(Exception):
            system.close(abort=True)
        interrupted = isinstance(e, KeyboardInterrupt)
        # written in full before the interrupt goes on: a second Ctrl-C waits for it
        with deferred_interrupts():
            with contextlib.suppress(Exception) if not interrupted else contextlib.nullcontext():
                write(finished=False, interrupted=interrupted)
        raise
    finally:
        memory.stop()
    system.close()
    final = status(system, finished=True, interrupted=False)
    return RunResult(out_dir, trajs, info, final, metrics, system.notes, system)
