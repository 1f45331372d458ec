"""Behind the VIO, deferrable stages fall back instead of holding the frames up: every frame
still passes the VIO, and what a stage skipped is counted."""

from __future__ import annotations

import threading

from chimera.system.threads import StageThreads


class _Stage:
    def __init__(self, deferrable: bool, gate: threading.Event | None = None):
        self.deferrable = deferrable
        self.gate = gate
        self.handled: list[int] = []
        self.deferred: list[int] = []

    def defer(self, packet: int) -> int | None:
        self.deferred.append(packet)
        return None

    def handle(self, packet: int) -> None:
        if self.gate is not None:
            self.gate.wait(5.0)  # stuck until the frames are all in
        self.handled.append(packet)


class _System:
    def __init__(self, stages: list[_Stage]):
        self.keyframe_stages = stages
        self.frames_done = 0

    def track(self, frame: int) -> int:
        return frame

    def complete(self, frame: int) -> tuple[None, int]:
        self.frames_done += 1
        return None, frame


def test_a_stuck_deferrable_stage_skips_keyframes_and_the_vio_drops_none() -> None:
    gate = threading.Event()
    slow, fast = _Stage(True, gate), _Stage(False)
    system = _System([slow, fast])
    threads = StageThreads(system, queue_size=3)  # type: ignore[arg-type]
    n = 40
    for k in range(n):
        threads.put(k)  # type: ignore[arg-type]
    while system.frames_done < n:  # the VIO finishes while the slow stage is stuck
        threading.Event().wait(0.01)
    gate.set()
    threads.close()
    assert system.frames_done == n
    assert fast.handled == list(range(n))  # a stage that cannot defer sees every keyframe
    # the stuck stage took at most one keyframe, then kept a backlog of three; the rest it skipped
    assert 3 <= len(slow.handled) <= 4
    assert sorted(slow.handled + slow.deferred) == list(range(n))
    assert len(slow.deferred) >= n - 4
