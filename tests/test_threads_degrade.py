"""Behind the VIO, deferrable stages fall back instead of holding the frames up: every frame
still passes the VIO, and what a stage skipped is counted."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from chimera.system.stages import DataClock
from chimera.system.threads import StageThreads


@dataclass
class _Packet:
    kf_id: int
    stamp: float
    clock: DataClock


class _Stage:
    def __init__(self, deferrable: bool, gate: threading.Event | None = None):
        self.deferrable = deferrable
        self.gate = gate
        self.handled: list[int] = []
        self.deferred: list[int] = []

    def defer(self, packet: _Packet) -> None:
        self.deferred.append(packet.kf_id)

    def handle(self, packet: _Packet) -> None:
        if self.gate is not None:
            self.gate.wait(5.0)  # stuck until the frames are all in
        self.handled.append(packet.kf_id)


class _System:
    """Every frame a keyframe, stamped 1 s apart on a clock started ``late`` seconds ago."""

    def __init__(self, stages: list[_Stage], late: float):
        self.keyframe_stages = stages
        self.frames_done = 0
        self.clock = DataClock()
        self.clock.origin = (time.perf_counter() - late, 0.0)

    def track(self, frame: int) -> int:
        return frame

    def complete(self, frame: int) -> tuple[None, _Packet]:
        self.frames_done += 1
        return None, _Packet(frame, float(frame), self.clock)


def _run(late: float, release_at: int | None) -> tuple[_System, _Stage, _Stage]:
    gate = threading.Event()
    slow, fast = _Stage(True, gate), _Stage(False)
    system = _System([slow, fast], late)
    threads = StageThreads(system, queue_size=3)  # type: ignore[arg-type]
    for k in range(40):
        threads.put(k)  # type: ignore[arg-type]
        if k == release_at:
            gate.set()  # unstick the stage (ahead of the clock the VIO waits for it)
    while system.frames_done < 40:  # the VIO finishes while the stage may still be stuck
        time.sleep(0.01)
    gate.set()
    threads.close()
    return system, slow, fast


def test_behind_the_data_clock_a_stuck_stage_skips_and_the_vio_drops_none() -> None:
    n = 40
    system, slow, fast = _run(late=1e3, release_at=None)  # 1000 s behind a live stream
    assert system.frames_done == n
    assert fast.handled == list(range(n))  # a stage that cannot defer sees every keyframe
    # the stuck stage took (at most) one keyframe and kept a backlog of three; it skipped the rest
    assert sorted(slow.handled + slow.deferred) == list(range(n))
    assert len(slow.deferred) in (n - 4, n - 3)


def test_ahead_of_the_data_clock_nothing_is_skipped() -> None:
    system, slow, fast = _run(late=-1e3, release_at=30)  # 1000 s ahead: the queues block
    assert system.frames_done == 40
    assert slow.deferred == []
    assert slow.handled == fast.handled == list(range(40))


def test_numba_compilation_does_not_put_the_run_behind_the_data_clock() -> None:
    """A cold kernel cache (a fresh install's first run) compiles on first use; a live system
    has done that before its sensor starts, so those seconds do not count as falling behind."""
    import numba

    clock = DataClock()
    clock.start(0.0)
    t0 = time.perf_counter()

    @numba.njit
    def _kernel(x: float) -> float:  # defined here: no cache, so the call compiles it
        return x * 2.0 + 1.0

    assert _kernel(3.0) == 7.0
    took = time.perf_counter() - t0
    assert took > 0.02  # the compilation took real time
    # a clock that counted it would be behind data stamped half-way through it
    assert not clock.behind(0.5 * took)
    time.sleep(0.1)  # real time still counts
    assert clock.behind(0.05)
