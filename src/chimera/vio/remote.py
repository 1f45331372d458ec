"""The VIO's estimation step in a process of its own, behind the interface of the in-thread one.

GTSAM's Python bindings hold the GIL while the smoother optimizes (30-50 ms a keyframe), so a
backend *thread* stops the frontend thread for as long: the two steps took turns instead of
overlapping. In a child process the smoother has an interpreter of its own; the parent's
backend thread only sends the job and waits on the pipe, which releases the GIL, so the frontend
tracks the next frames meanwhile. A job travels without its images (the backend reads only the
measurements, and the rectified pair for ``vio.backend.stereo_edge_check``); the answer carries
the keyframe's state, the new published estimate, the step's counters and the incidents it
recorded, and, when keyframe stages want them, the landmarks.

The child is forked on Linux (nothing to re-import; it builds its own estimation step from the
same rig, noise model and configuration before any job, so the result does not depend on
where the step runs) and spawned elsewhere. It ignores Ctrl-C: the parent stops it.
"""

from __future__ import annotations

import dataclasses
import gc
import multiprocessing as mp
import pickle
import signal
import sys
import time
from multiprocessing.connection import Connection
from typing import Any, cast

import numpy as np

from chimera.errors import SolverError
from chimera.vio.backend import BackendStats, NavEstimate
from chimera.vio.camera import StereoRig
from chimera.vio.config import VioConfig
from chimera.vio.estimation import EstimationReport, EstimationStep
from chimera.vio.frontend import FrontendOutput
from chimera.vio.imu import ImuNoise
from chimera.vio.state import EventLog, KeyframeJob, State

#: Seconds the parent waits for the child to exit after asking it to.
JOIN_TIMEOUT_S = 10.0


@dataclasses.dataclass
class _Answer:
    """What the child sends back for one job."""

    state: State
    published: NavEstimate | None
    report: EstimationReport
    stats: BackendStats
    backend_ms: list[float]  # new entries since the previous answer
    events: list[dict[str, Any]]  # new listed events
    n_events: int  # new events in all (listed or not)
    landmarks: tuple[np.ndarray, np.ndarray] | None  # (ids (N,), world points (N, 3))
    cpu_s: float  # the child's CPU time so far


def _serve(
    conn: Connection,
    rig: StereoRig,
    noise: ImuNoise,
    config: VioConfig,
    landmark_min_observations: int | None,
) -> None:
    """The child: answer jobs until the parent sends None or goes away."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    events = EventLog()
    step = EstimationStep(rig, noise, config, events)
    listed, count, sent_ms = 0, 0, 0
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        try:
            state = step.estimate(job)
            state.frontend = None  # the parent keeps its own copy (with the images)
            snap, total = events.snapshot()
            landmarks = None
            if landmark_min_observations is not None:
                lm = step.backend.landmarks(landmark_min_observations)
                ids = np.fromiter(lm.keys(), np.int64, len(lm))
                pts = np.array(list(lm.values()), dtype=float).reshape(-1, 3)
                landmarks = (ids, pts)
            answer: Any = _Answer(
                state,
                step.published,
                step.report,
                step.backend.stats,
                step.backend_ms[sent_ms:],
                snap[listed:],
                total - count,
                landmarks,
                time.process_time(),
            )
            listed, count, sent_ms = len(snap), total, len(step.backend_ms)
        except BaseException as e:  # handed to the parent, which raises it
            answer = _portable(e)
        try:
            conn.send(answer)
        except (EOFError, OSError):
            return


def _portable(e: BaseException) -> BaseException:
    """``e`` if it survives a trip through pickle (as ChimeraError's subclasses do), else a
    SolverError with its text: the parent must get an exception it can raise."""
    try:
        pickle.loads(pickle.dumps(e))
    except Exception:
        return SolverError(f"VIO backend process: {type(e).__name__}: {e}")
    return e


class BackendView:
    """What the parent reads of the child's backend: its counters and the landmarks shipped
    with the newest answer."""

    def __init__(self) -> None:
        self.stats = BackendStats()
        self.landmarks_min_observations: int | None = None
        self._landmarks: tuple[np.ndarray, np.ndarray] | None = None

    def landmarks(self, min_observations: int = 0) -> dict[int, np.ndarray]:
        if self._landmarks is None:
            return {}
        if min_observations != self.landmarks_min_observations:
            raise ValueError(
                f"landmarks seen {min_observations} times asked for, the backend process ships "
                f"those seen {self.landmarks_min_observations} times"
            )
        ids, pts = self._landmarks
        return dict(zip(ids.tolist(), pts, strict=True))


class RemoteEstimation:
    """:class:`~chimera.vio.estimation.EstimationStep`'s interface, the step in a child
    process. ``landmark_min_observations``: ship the landmarks seen this often with every
    keyframe (None: none are wanted)."""

    def __init__(
        self,
        rig: StereoRig,
        noise: ImuNoise,
        config: VioConfig,
        events: EventLog,
        landmark_min_observations: int | None = None,
    ) -> None:
        self.rig = rig
        self.config = config
        self.events = events
        self.report = EstimationReport()
        self.backend_ms: list[float] = []
        self.backend = BackendView()
        self.backend.landmarks_min_observations = landmark_min_observations
        self.published: NavEstimate | None = None
        self.child_cpu_s = 0.0
        ctx: Any = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(
            target=_serve,
            args=(child, rig, noise, config, landmark_min_observations),
            name="chimera-vio-backend",
            daemon=True,
        )
        # the child's collector leaves the inherited objects (and their pages) alone; a
        # process that froze its objects already (the command line) keeps them frozen
        was_frozen = gc.get_freeze_count() > 0
        gc.freeze()
        try:
            self._proc.start()
        finally:
            if not was_frozen:
                gc.unfreeze()
        child.close()
        self._closed = False

    def estimate(self, job: KeyframeJob) -> State:
        """Send the job (without its images unless the stereo depth-edge check reads them),
        wait for the answer, mirror it."""
        out = job.out
        light = job
        if not self.config.backend.stereo_edge_check:
            light = dataclasses.replace(
                job, out=dataclasses.replace(out, left_rect=None, right_rect=None)
            )
        try:
            self._conn.send(light)
            answer = self._conn.recv()
        except (EOFError, OSError, BrokenPipeError) as e:
            code = self._proc.exitcode
            raise SolverError(f"the VIO backend process died (exit code {code})") from e
        if isinstance(answer, BaseException):
            raise answer
        a = cast(_Answer, answer)
        self.report = a.report
        self.backend.stats = a.stats
        self.backend._landmarks = a.landmarks
        self.backend_ms.extend(a.backend_ms)
        self.events.merge(a.events, a.n_events)
        self.child_cpu_s = a.cpu_s
        state = a.state
        state.frontend = out
        self.published = a.published  # last: the tracking step reads it from another thread
        return state

    def vo_body_motion(self, out: FrontendOutput) -> np.ndarray | None:
        """Stereo-VO body motion last KF <- this KF (the rig alone decides it)."""
        return EstimationStep.vo_body_motion(cast(EstimationStep, self), out)

    def close(self) -> None:
        """Stop the child (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._proc.join(JOIN_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(JOIN_TIMEOUT_S)
        self._conn.close()
