"""The full system's parts that need no dataset: configuration, run folders, PGO scheduling
on a synthetic loop, and the threaded runner's ordering, back-pressure and errors."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from chimera.core.geometry import invert_pose, make_pose, so3_exp
from chimera.errors import ConfigError
from chimera.lcd import LoopClosure
from chimera.pgo.config import OnlinePgoConfig
from chimera.pgo.online import OnlinePoseGraph
from chimera.system import (
    ChimeraConfig,
    StageThreads,
    create_run_folder,
    load_config,
    save_config,
)
from chimera.system.run_folder import completed_run

# -- configuration ----------------------------------------------------------------------


def test_config_has_a_section_per_stage_and_round_trips(tmp_path: Path) -> None:
    cfg = ChimeraConfig()
    assert set(type(cfg).model_fields) >= {
        "vio",
        "mesher",
        "loop_closure",
        "pgo",
        "mapping",
        "system",
    }
    cfg.system.queue_size = 7
    cfg.pgo.robust = "pcm"
    save_config(cfg, tmp_path / "c.yaml")
    back = load_config(tmp_path / "c.yaml")
    assert back == cfg
    assert back.system.queue_size == 7 and back.pgo.robust == "pcm"


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("system:\n  queue_sizee: 3\n", "system.queue_sizee: unknown key"),
        ("vio:\n  frontend:\n    bogus: 1\n", "vio.frontend.bogus: unknown key"),
        ("pgo:\n  robust: ransac\n", "pgo.robust"),
        ("mappin: {}\n", "mappin: unknown key"),
    ],
)
def test_config_error_names_the_key(tmp_path: Path, text: str, key: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert key in str(e.value)
    assert str(path) in str(e.value)


# -- run folders ------------------------------------------------------------------------


def test_run_folders_are_unique_and_latest_follows_completed_runs(tmp_path: Path) -> None:
    a = create_run_folder(tmp_path / "runs", now=1_700_000_000.0)
    b = create_run_folder(tmp_path / "runs", now=1_700_000_000.0)
    assert a.name == "20231114-221320" and b.name == "20231114-221320-2"
    latest = tmp_path / "runs" / "latest"
    assert not os.path.lexists(latest)  # no run has completed yet
    with completed_run(b):
        (b / "x.txt").write_text("ok")
    assert latest.is_symlink() and latest.resolve() == b.resolve()
    assert (latest / "x.txt").read_text() == "ok"


# -- loop closure + PGO scheduling -------------------------------------------------------


def _circle(n: int) -> np.ndarray:
    """Ground-truth body poses on a circle of radius 3 m, yawing with the motion."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    R = so3_exp(np.stack([np.zeros(n), np.zeros(n), a + np.pi / 2], axis=1))
    return make_pose(R, np.stack([3 * np.cos(a), 3 * np.sin(a), np.zeros(n)], axis=1))


def _loop(query: int, match: int, T_match_query: np.ndarray) -> LoopClosure:
    cov = np.diag([1e-4] * 3 + [1e-4] * 3)
    return LoopClosure(query, match, float(query), float(match), T_match_query, cov, 1.0, 50, 40)


# -- threaded runner --------------------------------------------------------------------


class _Stage:
    def __init__(self, delay: float = 0.0, fail_at: int | None = None):
        self.seen: list[int] = []
        self.delay, self.fail_at = delay, fail_at
        self.threads: set[int] = set()

    def handle(self, packet: int) -> None:
        if packet == self.fail_at:
            raise RuntimeError(f"stage failed at {packet}")
        time.sleep(self.delay)
        self.threads.add(threading.get_ident())
        self.seen.append(packet)


class _System:
    """Duck-typed SlamSystem: every 3rd frame is a keyframe packet."""

    def __init__(self, stages: list[_Stage]):
        self.keyframe_stages = stages
        self.frames_done = 0
        self.step_threads: dict[str, set[int]] = {"track": set(), "complete": set()}
        self.completed: list[int] = []

    def track(self, frame: int) -> int:
        self.step_threads["track"].add(threading.get_ident())
        return frame

    def complete(self, frame: int) -> tuple[None, int | None]:
        self.step_threads["complete"].add(threading.get_ident())
        self.completed.append(frame)
        self.frames_done += 1
        return None, (frame if frame % 3 == 0 else None)


def test_stage_threads_keep_order_under_back_pressure() -> None:
    slow, fast = _Stage(delay=0.002), _Stage()
    system = _System([slow, fast])
    threads = StageThreads(system, queue_size=1)  # type: ignore[arg-type]
    for k in range(60):
        threads.put(k)  # type: ignore[arg-type]
    threads.close()
    expected = list(range(0, 60, 3))
    assert slow.seen == expected and fast.seen == expected
    assert threads.frames_done == 60 and system.completed == list(range(60))
    frontend, backend = system.step_threads["track"], system.step_threads["complete"]
    assert len(frontend) == len(backend) == 1 and frontend.isdisjoint(backend)
    everyone = [slow.threads, fast.threads, frontend, backend, {threading.get_ident()}]
    assert len(set().union(*everyone)) == 5  # frontend, backend, 2 stages, caller


def test_stage_thread_error_reaches_the_caller() -> None:
    system = _System([_Stage(fail_at=9), _Stage()])
    threads = StageThreads(system, queue_size=2)  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="stage failed at 9"):
        for k in range(1000):
            threads.put(k)  # type: ignore[arg-type]
            time.sleep(0.001)
        threads.close()


def test_stage_threads_abort_stops_promptly() -> None:
    system = _System([_Stage(delay=0.05)])
    threads = StageThreads(system, queue_size=2)  # type: ignore[arg-type]
    for k in range(12):
        threads.put(k)  # type: ignore[arg-type]
    threads.close(abort=True)  # how fast: benchmarks/pipeline.py
    assert len(system.keyframe_stages[0].seen) < 4


class _FakeDetector:
    """Reports a loop back to keyframe 0 at the given query keyframes."""

    def __init__(self, gt: np.ndarray, queries: set[int]):
        self.gt, self.queries = gt, queries

    def add_keyframe(self, kf_id: int, stamp: float, left, right) -> LoopClosure | None:
        if kf_id not in self.queries:
            return None
        return _loop(kf_id, 0, invert_pose(self.gt[0]) @ self.gt[kf_id])


def _drifting_circle() -> tuple[np.ndarray, list[np.ndarray]]:
    """Ground truth and an odometry chain with a small yaw and scale bias (something to fix)."""
    gt = _circle(40)
    drift = make_pose(so3_exp(np.array([0.0, 0.0, 0.002])), np.array([0.005, 0.0, 0.0]))
    vio = [gt[0]]
    for k in range(1, len(gt)):
        vio.append(vio[-1] @ invert_pose(gt[k - 1]) @ gt[k] @ drift)
    return gt, vio


def _feed(stage, vio: list[np.ndarray], n: int) -> None:
    from chimera.system.stages import KeyframePacket

    img = np.zeros((4, 4), np.uint8)
    for k in range(n):
        packet = KeyframePacket(
            k, 0.2 * k, vio[k], None, img, img, np.zeros((0, 2)), np.zeros(0, np.int64), {}
        )  # type: ignore[arg-type]
        stage.handle(packet)


def test_background_pgo_never_blocks_detection_and_covers_every_loop() -> None:
    from chimera.system.stages import LoopClosureStage, SharedVisualizer
    from chimera.viz import NullVisualizer

    gt, vio = _drifting_circle()
    graph = OnlinePoseGraph(OnlinePgoConfig(min_loop_spacing=0))
    detector = _FakeDetector(gt, {30, 31, 32, 33, 34, 35, 36, 37})
    stage = LoopClosureStage(
        detector, graph, SharedVisualizer(NullVisualizer()), min_period=0.0, background=True
    )  # type: ignore[arg-type]
    _feed(stage, vio, 38)
    stage.finish(7.6)  # waits for the last optimization
    assert 1 <= graph.optimizations <= 8 and len(graph.accepted) == 8
    assert stage.pgo_stats.outputs[-1] == pytest.approx(7.4)  # the request of the last loop


def test_loop_closure_stage_throttles_pgo_and_flushes_at_the_end() -> None:
    from chimera.system.stages import LoopClosureStage, SharedVisualizer
    from chimera.viz import NullVisualizer

    gt, vio = _drifting_circle()
    graph = OnlinePoseGraph(OnlinePgoConfig(min_loop_spacing=0))
    queries = {30, 31, 32, 37}  # keyframes 0.2 s apart: 30-32 within one second, 37 later
    stage = LoopClosureStage(
        _FakeDetector(gt, queries), graph, SharedVisualizer(NullVisualizer()), min_period=1.0
    )  # type: ignore[arg-type]
    _feed(stage, vio, 38)
    assert len(stage.loops) == 4
    # kf 30 optimizes at once; 31 and 32 wait until the period has passed (kf 35, no loop of
    # its own); 37 comes too soon after and waits for the end of the run
    assert stage.pgo_stats.outputs == pytest.approx([6.0, 7.0])
    assert graph.optimizations == 2 and len(graph.accepted) == 3
    stage.finish(7.6)
    assert stage.pgo_stats.outputs == pytest.approx([6.0, 7.0, 7.6])
    assert len(graph.accepted) == 4
    stage.finish(7.8)
    assert graph.optimizations == 3  # nothing pending
    pgo = graph.trajectory().positions
    err_pgo = np.linalg.norm(pgo - gt[:38, :3, 3], axis=1)
    err_vio = np.linalg.norm(np.array(vio)[:38, :3, 3] - gt[:38, :3, 3], axis=1)
    assert err_pgo[30:].max() < 0.5 * err_vio[30:].min()  # the loop pulled the end back
    assert len(stage.stats.ms) == 38


def test_loop_closure_every_nth_keyframe_queries_only_those_and_graphs_every_pose() -> None:
    from chimera.system.stages import LoopClosureStage, SharedVisualizer
    from chimera.viz import NullVisualizer

    class Counting(_FakeDetector):
        def __init__(self, gt: np.ndarray, queries: set[int]):
            super().__init__(gt, queries)
            self.asked: list[int] = []

        def add_keyframe(self, kf_id: int, stamp: float, left, right) -> LoopClosure | None:
            self.asked.append(kf_id)
            return super().add_keyframe(kf_id, stamp, left, right)

    gt, vio = _drifting_circle()
    graph = OnlinePoseGraph(OnlinePgoConfig(min_loop_spacing=0))
    detector = Counting(gt, {30, 31, 32, 33})
    stage = LoopClosureStage(detector, graph, SharedVisualizer(NullVisualizer()), every_keyframes=3)  # type: ignore[arg-type]
    _feed(stage, vio, 38)
    stage.finish(7.6)
    assert detector.asked == list(range(0, 38, 3))
    assert [lp.query_id for lp in stage.loops] == [30, 33]
    assert len(graph.trajectory().positions) == 38 and len(graph.accepted) == 2


def test_heap_tuning_is_glibc_only_and_harmless() -> None:
    import platform

    from chimera.cli.process import release_free_memory, tune_heap

    assert not tune_heap(0, 0)  # 0 keeps the C library's defaults
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert tune_heap(8, 4096)
    release_free_memory()


def test_memory_monitor_samples_in_the_background() -> None:
    from chimera.system.outputs import MemoryMonitor

    monitor = MemoryMonitor(0.02)
    monitor.start()
    ballast = bytearray(64 * 2**20)  # touched: 64 MB more resident memory
    ballast[::4096] = b"x" * len(ballast[::4096])
    deadline = time.perf_counter() + 5.0
    while len(monitor.samples) < 12 and time.perf_counter() < deadline:
        time.sleep(0.02)  # the caller busy elsewhere: samples still arrive
    monitor.stop()
    s = monitor.summary()
    assert len(s["rss_mb_samples"]) >= 12 and len(s["rss_mb_median_by_quarter"]) == 4
    assert s["rss_mb_last"] - s["rss_mb_first"] > 50
    assert s["peak_rss_mb"] >= s["rss_mb_last"] - 1
    assert len(ballast) == 64 * 2**20
