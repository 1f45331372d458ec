"""``run_pipeline``: one dataset through the whole system into a run folder.

Frames are read (and their PNGs decoded) in the calling thread, which feeds either the
sequential system or the stage threads. Outputs are rewritten at checkpoints and once more at
the end; on Ctrl-C the stages stop, the outputs of what was processed are written with
``interrupted: true`` in status.json, and the interrupt propagates.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from chimera.io.euroc import EurocDataset, StereoFrame
from chimera.system.config import save_config
from chimera.system.evaluation import evaluate_run
from chimera.system.heap import release_free_memory, tune_heap
from chimera.system.outputs import MemoryMonitor, RunTrajectories, timing, write_outputs
from chimera.system.system import SlamSystem
from chimera.system.threads import StageThreads
from chimera.viz.visualizer import NullVisualizer


@dataclass
class RunResult:
    run_dir: Path
    trajectories: RunTrajectories
    timing: dict[str, Any]
    metrics: dict[str, Any] | None
    notes: list[str]


def _loaded(frame: StereoFrame) -> StereoFrame:
    """Decode the images here (cv2 releases the GIL); a bad file resurfaces in the VIO."""
    for name in ("left", "right"):
        with contextlib.suppress(Exception):
            getattr(frame, name)
    return frame


def run_pipeline(
    dataset: EurocDataset,
    config: Any,
    run_dir: Path,
    viz: NullVisualizer | None = None,
    progress: bool = True,
    max_frames: int | None = None,
) -> RunResult:
    """Run every stage over ``dataset`` (its first ``max_frames`` frames) and write ``run_dir``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(config, run_dir / "config.yaml")
    system = SlamSystem(dataset, config, viz)
    sc = config.system
    n = len(dataset) if max_frames is None else min(len(dataset), max_frames)
    memory = MemoryMonitor(sc.memory_sample_period_s)
    memory.start()
    wall0, cpu0 = time.perf_counter(), time.process_time()

    def write(finished: bool, interrupted: bool) -> tuple[RunTrajectories, dict[str, Any]]:
        info = timing(system, time.perf_counter() - wall0, time.process_time() - cpu0, memory)
        return write_outputs(run_dir, system, info, finished, interrupted), info

    tune_heap(sc.malloc_arenas, sc.malloc_mmap_threshold_kb)
    threads = None if sc.sequential else StageThreads(system, sc.queue_size)
    columns = (
        TextColumn("run"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
        TimeRemainingColumn(),
    )  # fmt: skip
    last_checkpoint = time.perf_counter()
    try:
        with Progress(*columns, console=Console(stderr=True), disable=not progress) as bar:
            task = bar.add_task("run", total=n, info="")
            for k in range(n):
                frame = _loaded(dataset.frame(k))
                if threads is None:
                    system.process(frame)
                else:
                    threads.put(frame)
                done = k + 1 if threads is None else threads.frames_done
                lc = system.loop_closure
                bar.update(
                    task, completed=done, info=f"KF {system.vio.keyframes} loops {len(lc.loops)}"
                )
                if time.perf_counter() - last_checkpoint > sc.checkpoint_period_s:
                    write(finished=False, interrupted=False)
                    release_free_memory()
                    last_checkpoint = time.perf_counter()
            if threads is not None:
                threads.close()
                threads = None
            bar.update(task, completed=n)
        system.finish()
        trajs, info = write(finished=True, interrupted=False)
        metrics = evaluate_run(run_dir, system, trajs, info)
    except BaseException as e:
        # Ctrl-C or an error: stop every thread at once, keep what was processed
        if threads is not None:
            with contextlib.suppress(Exception):
                threads.close(abort=True)
        with contextlib.suppress(Exception):
            system.close(abort=True)
        interrupted = isinstance(e, KeyboardInterrupt)
        with contextlib.suppress(Exception) if not interrupted else contextlib.nullcontext():
            write(finished=False, interrupted=interrupted)
        raise
    finally:
        memory.stop()
    system.close()
    return RunResult(run_dir, trajs, info, metrics, system.notes)
