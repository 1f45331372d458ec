"""The threaded runner, as in Kimera: the VIO frontend in one thread, its backend in another,
each keyframe stage (mesher, loop closure, mapping) in its own, joined by bounded queues; the
robust PGO runs in one more thread owned by the loop-closure stage, so a long optimization never
holds up detection, and the periodic global-mesh extraction in one owned by the mapping stage, so
the next keyframe's dense stereo overlaps it.

No VIO frame is ever dropped: the frame queues block when full (back-pressure). A keyframe stage
that falls behind does not hold the VIO up once the run is behind the data clock (slower than a
live stream): then, while ``queue_size`` keyframes wait for mapping or loop closure, the next
ones go to its ``defer`` (mapping leaves them out of the map, loop closure adds their pose to
the graph without detection), counted in status.json. Ahead of the data clock (an offline run
faster than real time) the queues block as before, so no work is lost for nothing; the mesher is
cheap and always keeps up (its queue blocks). The frontend
runs ahead of the backend by up to a queue of frames and predicts with the newest estimate the
backend has published (for KLT rotation priors, IMU-rate states, the start of initialization),
so a threaded run's VIO differs slightly from the sequential one, which always predicts from the
estimate of the previous keyframe. The stages spend their time in OpenCV, numba and GTSAM:
OpenCV and our numba kernels (``nogil=True``) release the GIL, GTSAM's Python bindings do not.
So the VIO's estimation step (the smoother) runs in a child process
(:class:`~chimera.vio.remote.RemoteEstimation`): the backend thread here only hands it each
keyframe's job and waits on a pipe, without the GIL, while the frontend tracks the next frames;
in a thread, each optimization had stopped the frontend for as long.
At the end of the data each stage thread does its stage's end-of-data work
(:meth:`~chimera.system.system.SlamSystem.finish_stage`: the final PGO request, the final global
mesh) as soon as its own queue is drained, and the backend thread ends the VIO's child process,
so these overlap the other stages' last keyframes.
The first error in any thread stops all of them and is re-raised by :meth:`StageThreads.close`.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

from chimera.io.euroc import StereoFrame
from chimera.system.system import SlamSystem

_END = object()
_POLL_S = 0.1


class StageThreads:
    """``put`` frames, then ``close``; a failure in a stage thread surfaces in either."""

    def __init__(
        self,
        system: SlamSystem,
        queue_size: int = 4,
        degrade: bool = True,
        vio_process: bool = True,
    ):
        """``degrade``: deferrable stages may leave keyframes out when behind the data clock;
        ``vio_process``: the VIO's estimation step runs in a child process."""
        self.system = system
        self._vio = getattr(system, "vio", None)  # None: a pose source, or a stand-in system
        if vio_process and self._vio is not None:
            # before any thread of ours starts: the child is forked
            self._vio.estimate_in_process(landmarks=bool(system.keyframe_stages))
        self._stop = threading.Event()
        self._errors: list[BaseException] = []
        self._frames: queue.Queue[Any] = queue.Queue(queue_size)
        # every frame passes the backend in order; it waits there while a keyframe optimizes
        self._tracked: queue.Queue[Any] = queue.Queue(2 * queue_size)
        stages = system.keyframe_stages
        self._degrade = degrade
        self._backlog = queue_size  # keyframes a deferrable stage may have waiting
        self._stages: list[Any] = list(stages)
        # a deferrable stage's queue is unbounded: what it defers beyond the backlog is small
        self._queues: list[queue.Queue[Any]] = [
            queue.Queue(0 if self._defers(s) else queue_size) for s in stages
        ]
        self._threads = [
            threading.Thread(target=self._run_frontend, name="chimera-frontend", daemon=True),
            threading.Thread(target=self._run_backend, name="chimera-backend", daemon=True),
        ]
        for stage, q in zip(stages, self._queues, strict=True):
            name = f"chimera-{type(stage).__name__.removesuffix('Stage').lower()}"
            self._threads.append(
                threading.Thread(target=self._run_stage, args=(stage, q), name=name, daemon=True)
            )
        for t in self._threads:
            t.start()

    def put(self, frame: StereoFrame) -> None:
        """Queue one frame for the frontend thread (blocks while the queue is full)."""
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
        if self._vio is not None:
            self._vio.close()
        self._raise()

    @property
    def frames_done(self) -> int:
        return self.system.frames_done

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

    def _defers(self, stage: Any) -> bool:
        return self._degrade and _deferrable(stage)

    def _run_frontend(self) -> None:
        try:
            while (frame := self._get(self._frames)) is not _END:
                self._put(self._tracked, self.system.track(frame))
        except BaseException as e:
            self._fail(e)
        finally:
            self._put(self._tracked, _END)

    def _run_backend(self) -> None:
        try:
            while (tracked := self._get(self._tracked)) is not _END:
                _, packet = self.system.complete(tracked)
                if packet is None:
                    continue
                for stage, q in zip(self._stages, self._queues, strict=True):
                    item: Any = packet
                    if (
                        self._defers(stage)
                        and q.qsize() >= self._backlog
                        and packet.clock is not None
                        and packet.clock.behind(packet.stamp)
                    ):
                        item = stage.defer(packet)
                    if item is not None:
                        self._put(q, item)
        except BaseException as e:
            self._fail(e)
        finally:
            for q in self._queues:
                self._put(q, _END)
        if self._vio is not None and not self._stop.is_set():
            try:  # the VIO's child process ends while the keyframe stages drain
                self._vio.close()
            except BaseException as e:
                self._fail(e)

    def _run_stage(self, stage: Any, q: queue.Queue[Any]) -> None:
        try:
            while (packet := self._get(q)) is not _END:
                stage.handle(packet)
            finish = getattr(self.system, "finish_stage", None)  # a stand-in system may lack it
            if finish is not None and not self._stop.is_set():
                finish(stage)  # its end-of-data work, overlapping the other stages' last
        except BaseException as e:
            self._fail(e)

    def _fail(self, e: BaseException) -> None:
        self._errors.append(e)
        self._stop.set()

    def _raise(self) -> None:
        if self._errors:
            raise self._errors[0]


def _deferrable(stage: Any) -> bool:
    """The stage can fall back (skip, defer) instead of holding up the VIO."""
    return bool(getattr(stage, "deferrable", False))
