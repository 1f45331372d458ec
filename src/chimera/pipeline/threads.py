"""The threaded runner: the VIO in one thread, each keyframe stage (mesher, loop closure,
mapping) in its own, joined by bounded queues as in Kimera; the robust PGO runs in one more
thread owned by the loop-closure stage, so a long optimization never holds up detection.

Queues block when full (back-pressure), so no frame or keyframe is ever dropped: the threaded
run computes the same VIO and keyframes as the sequential one, only concurrently. The stages
spend their time in OpenCV, numba and GTSAM, much of which releases the GIL. The first error in
any thread stops all of them and is re-raised by :meth:`StageThreads.close`.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

from chimera.io.euroc import StereoFrame
from chimera.pipeline.system import SlamSystem

_END = object()
_POLL_S = 0.1


class StageThreads:
    """``put`` frames, then ``close``; a failure in a stage thread surfaces in either."""

    def __init__(self, system: SlamSystem, queue_size: int = 4):
        self.system = system
        self._stop = threading.Event()
        self._errors: list[BaseException] = []
        self._frames: queue.Queue[Any] = queue.Queue(queue_size)
        stages = system.keyframe_stages
        self._queues: list[queue.Queue[Any]] = [queue.Queue(queue_size) for _ in stages]
        self._threads = [threading.Thread(target=self._run_vio, name="chimera-vio", daemon=True)]
        for stage, q in zip(stages, self._queues, strict=True):
            name = f"chimera-{type(stage).__name__.removesuffix('Stage').lower()}"
            self._threads.append(
                threading.Thread(target=self._run_stage, args=(stage, q), name=name, daemon=True)
            )
        for t in self._threads:
            t.start()

    def put(self, frame: StereoFrame) -> None:
        """Queue one frame for the VIO thread (blocks while the queue is full)."""
        if not self._put(self._frames, frame):
            self._raise()

    def close(self, abort: bool = False) -> None:
        """Finish the queued work and join (``abort``: stop as soon as each stage can)."""
        if abort:
            self._stop.set()
        else:
            self._put(self._frames, _END)
        for t in self._threads:
            while t.is_alive():
                t.join(_POLL_S)
        self._raise()

    @property
    def frames_done(self) -> int:
        return len(self.system.vio.stats.outputs)

    # -- threads -------------------------------------------------------------------------

    def _put(self, q: queue.Queue[Any], item: Any) -> bool:
        while not self._stop.is_set():
            try:
                q.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _get(self, q: queue.Queue[Any]) -> Any:
        while not self._stop.is_set():
            try:
                return q.get(timeout=_POLL_S)
            except queue.Empty:
                continue
        return _END

    def _run_vio(self) -> None:
        try:
            while (frame := self._get(self._frames)) is not _END:
                _, packet = self.system.step_vio(frame)
                if packet is not None:
                    for q in self._queues:
                        self._put(q, packet)
        except BaseException as e:
            self._fail(e)
        finally:
            for q in self._queues:
                self._put(q, _END)

    def _run_stage(self, stage: Any, q: queue.Queue[Any]) -> None:
        try:
            while (packet := self._get(q)) is not _END:
                stage.handle(packet)
        except BaseException as e:
            self._fail(e)

    def _fail(self, e: BaseException) -> None:
        self._errors.append(e)
        self._stop.set()

    def _raise(self) -> None:
        if self._errors:
            raise self._errors[0]
