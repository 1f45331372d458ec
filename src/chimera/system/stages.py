"""The stages of the full system, each a step object that the sequential system and the
threaded runner drive the same way: a source per frame (the VIO's frontend, then its backend,
or poses read from a trajectory); mesher, loop closure + PGO and mapping per keyframe. A stage
keeps its own timing and output counts and reports them (``timing()``, ``status()``): the
outputs layer only collects the sections. Stages share data only through the
:class:`KeyframePacket` the source emits and the pose graph's correction (which mapping reads).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numba.core import event as numba_event

from chimera.io.euroc import LabelTable, StereoFrame
from chimera.io.ply import write_ply
from chimera.vio.remote import RemoteEstimation
from chimera.vio.stereo_vio import KeyframeJob, State, StereoVio
from chimera.viz.visualizer import NullVisualizer

if TYPE_CHECKING:  # the keyframe stages' modules load with their stage (`chimera vio`: none)
    from chimera.lcd.detector import LoopClosure, LoopClosureDetector
    from chimera.mesher.mesher import Mesh3D, Mesher
    from chimera.pgo.online import OnlinePoseGraph
    from chimera.semantics.integrator import FrameStats, TsdfIntegrator
    from chimera.semantics.marching_cubes import Mesh
    from chimera.system.depth import DepthSource


class SharedVisualizer:
    """One visualizer for every stage thread: a lock makes "set time, then log" atomic (rerun's
    time cursor is per thread, so each stage sets its own before logging)."""

    def __init__(self, viz: NullVisualizer):
        self.viz = viz
        self.enabled = type(viz) is not NullVisualizer
        self._lock = threading.Lock()

    @contextlib.contextmanager
    def at(self, stamp: float) -> Iterator[NullVisualizer]:
        with self._lock:
            self.viz.set_time(stamp)
            yield self.viz

    def close(self) -> None:
        with self._lock:
            self.viz.close()


def timing_stats(ms: list[float], cpu_ms: list[float] | None = None) -> dict[str, float | int]:
    """Count, mean, median, 95th percentile and maximum of per-call times [ms]; with
    ``cpu_ms``, the mean, median and 95th percentile of the calling thread's CPU time too
    (wall time on a shared machine includes waiting for a core, CPU time does not)."""
    a = np.asarray(ms, dtype=float)
    if a.size == 0:
        return {"count": 0}
    out: dict[str, float | int] = {
        "count": int(a.size),
        "mean_ms": float(a.mean()),
        "median_ms": float(np.median(a)),
        "p95_ms": float(np.percentile(a, 95)),
        "max_ms": float(a.max()),
    }
    c = np.asarray(cpu_ms if cpu_ms is not None else [], dtype=float)[: a.size]
    if c.size:
        out |= {
            "cpu_mean_ms": float(c.mean()),
            "cpu_median_ms": float(np.median(c)),
            "cpu_p95_ms": float(np.percentile(c, 95)),
        }
    return out


class _CompileTime(numba_event.Listener):
    """Wall seconds numba has spent compiling (cache misses only; nested compilations, which
    run under numba's one compiler lock in the same thread, counted once)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._depth = 0
        self._t0 = 0.0

    def on_start(self, event: Any) -> None:
        if self._depth == 0:
            self._t0 = time.perf_counter()
        self._depth += 1

    def on_end(self, event: Any) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.seconds += time.perf_counter() - self._t0


_COMPILE_TIME = _CompileTime()
numba_event.register("numba:compile", _COMPILE_TIME)


class DataClock:
    """The data clock against the wall: started by the source at the first frame it receives,
    so an output's lag is how far behind a live sensor stream it appeared (negative: ahead)."""

    def __init__(self) -> None:
        self.origin: tuple[float, float] | None = None  # (wall perf_counter, data stamp)
        self._compiled0 = 0.0  # numba's compile seconds at the start

    def start(self, stamp: float) -> None:
        if self.origin is None:
            self.origin = (time.perf_counter(), stamp)
            self._compiled0 = _COMPILE_TIME.seconds

    def behind(self, stamp: float) -> bool:
        """Is it later now than when a live stream would have delivered data at ``stamp``,
        not counting numba's compilation since the start? A fresh install's first run compiles
        the kernels' cache on first use (about 40 s of a 40 s room's `chimera run`), which a
        live system does before its sensor starts: counted, it made the threaded mapping leave
        most keyframes out of the first run's map (8 % of the room mapped instead of 59 %)."""
        if self.origin is None:
            return False
        w0, t0 = self.origin
        compiling = _COMPILE_TIME.seconds - self._compiled0
        return time.perf_counter() - w0 - compiling > stamp - t0

    def lags(self, stamps: list[float], walls: list[float]) -> dict[str, float | int]:
        """Median, 95th percentile, maximum and last lag [s] of outputs (stamps, wall times)."""
        n = min(len(stamps), len(walls))
        if self.origin is None or n == 0:
            return {"count": 0}
        w0, t0 = self.origin
        lag = (np.asarray(walls[:n]) - w0) - (np.asarray(stamps[:n]) - t0)
        return {
            "count": n,
            "median_s": float(np.median(lag)),
            "p95_s": float(np.percentile(lag, 95)),
            "max_s": float(lag.max()),
            "last_s": float(lag[-1]),
        }


@dataclass
class StageStats:
    """Wall and thread CPU time per call, and the sequence stamp [s] and wall time of each
    output."""

    ms: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)  # the calling thread's CPU time
    outputs: list[float] = field(default_factory=list)
    walls: list[float] = field(default_factory=list)  # perf_counter when each output appeared

    def timed(self) -> _Timer:
        return _Timer(self.ms, self.cpu_ms)

    def summary(self) -> dict[str, float | int]:
        """:func:`timing_stats` of the calls (wall and CPU)."""
        return timing_stats(self.ms, self.cpu_ms)

    def emit(self, stamp: float) -> None:
        """Record one output of sequence time ``stamp``, produced now."""
        self.outputs.append(stamp)
        self.walls.append(time.perf_counter())

    @property
    def seconds(self) -> float:
        return sum(self.ms) / 1e3


@dataclass
class StageTiming:
    """A stage's part of timing.json: per-call statistics by name, seconds spent by name, and
    outputs produced by name (their rates follow from the sequence duration)."""

    stages: dict[str, Any] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    outputs: dict[str, int] = field(default_factory=dict)
    lags: dict[str, Any] = field(default_factory=dict)  # output name -> lag statistics
    extra: dict[str, Any] = field(default_factory=dict)  # top-level keys of timing.json


class ReportingStage(Protocol):
    """What every stage tells the outputs layer about itself."""

    def timing(self) -> StageTiming: ...

    def status(self) -> dict[str, Any]: ...


def snapshot(obj: Any, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """A dataclass's fields, each copied in one C-level call: another thread may be updating
    them (``dataclasses.asdict`` iterates in Python and can see a dict change size)."""
    return {
        f.name: copy.copy(getattr(obj, f.name))
        for f in dataclasses.fields(obj)
        if f.name not in skip
    }


class _Timer:
    def __init__(self, sink: list[float], cpu_sink: list[float]):
        self._sink = sink
        self._cpu_sink = cpu_sink

    def __enter__(self) -> None:
        self._t0 = time.perf_counter()
        self._c0 = time.thread_time()

    def __exit__(self, *exc: object) -> None:
        # CPU first: the wall list's length is what readers count
        self._cpu_sink.append((time.thread_time() - self._c0) * 1e3)
        self._sink.append((time.perf_counter() - self._t0) * 1e3)


@dataclass
class KeyframePacket:
    """What the VIO hands the keyframe stages (a snapshot: the VIO moves on meanwhile)."""

    kf_id: int
    stamp: float  # seconds
    T_world_body: np.ndarray  # VIO estimate (4, 4)
    frame: StereoFrame  # raw images, depth0, semantic0 for the map
    left_rect: np.ndarray
    right_rect: np.ndarray | None
    keypoints_rect: np.ndarray  # (N, 2) rectified left pixels of the tracked features
    keypoint_ids: np.ndarray  # (N,) landmark ids
    landmarks: dict[int, np.ndarray]  # world points of the landmarks in the smoother horizon
    clock: DataClock | None = None  # the source's data clock (for output lags)
    detect: bool = True  # False: loop closure is behind; add the pose, skip detection


@dataclass
class TrackedFrame:
    """A frame after the VIO's frontend step, on its way to the backend step."""

    frame: StereoFrame
    result: State | KeyframeJob | None  # the frame's state, the keyframe's backend job, or
    # None (a pose source: nothing left to do)
    ms: float  # frontend step wall time


class VioStage:
    """Stereo VIO per frame in two steps (frontend ``track``, backend ``complete``, which may
    run in two threads); on keyframes, packs what the other stages need."""

    def __init__(self, pipeline: StereoVio, viz: SharedVisualizer, min_observations: int = 0):
        self.pipeline = pipeline
        self.viz = viz
        self.min_observations = min_observations  # of the landmarks handed to the mesher
        self.stats = StageStats()  # per frame: both steps
        self.clock = DataClock()
        self.imu_states = 0
        self.keyframes = 0

    def estimate_in_process(self, landmarks: bool) -> None:
        """Run the VIO's estimation step in a child process (threaded runs): GTSAM holds the
        GIL while it optimizes. ``landmarks``: keyframe stages want the horizon's landmarks."""
        self.pipeline.estimate_in_process(self.min_observations if landmarks else None)

    def close(self) -> None:
        self.pipeline.close()

    def track(self, frame: StereoFrame) -> TrackedFrame:
        self.clock.start(frame.t)
        t0 = time.perf_counter()
        result = self.pipeline.track(frame)
        return TrackedFrame(frame, result, (time.perf_counter() - t0) * 1e3)

    @property
    def frames(self) -> int:
        return len(self.stats.outputs)

    def complete(self, tracked: TrackedFrame) -> tuple[State | None, KeyframePacket | None]:
        t0 = time.perf_counter()
        state = tracked.result
        assert state is not None  # the VIO's frontend always hands a state or a job on
        if isinstance(state, KeyframeJob):
            state = self.pipeline.estimate(state)
        self.stats.ms.append(tracked.ms + (time.perf_counter() - t0) * 1e3)
        stamp = state.stamp_ns * 1e-9
        self.imu_states += len(state.imu_stamps_ns)
        self.stats.emit(stamp)
        out = state.frontend
        if self.viz.enabled and out is not None and out.left_rect is not None:
            with self.viz.at(stamp) as v:
                v.log_frame(out.left_rect, out.stereo_meas[:, [0, 2]])
                if state.initialized:
                    v.log_pose(state.pose, state.is_keyframe)
        if not (state.is_keyframe and state.initialized) or out is None or out.left_rect is None:
            return state, None
        landmarks = self.pipeline.backend.landmarks(self.min_observations)
        packet = KeyframePacket(
            kf_id=self.keyframes,
            stamp=stamp,
            T_world_body=state.pose.copy(),
            frame=tracked.frame,
            left_rect=out.left_rect,
            right_rect=out.right_rect,
            keypoints_rect=np.asarray(out.stereo_meas, dtype=float)[:, [0, 2]],
            keypoint_ids=np.asarray(out.landmark_ids, dtype=np.int64),
            landmarks=landmarks,
            clock=self.clock,
        )
        self.keyframes += 1
        if self.viz.enabled and landmarks:
            with self.viz.at(stamp) as v:
                v.log_landmarks(np.array(list(landmarks.values())))
        return state, packet

    def timing(self) -> StageTiming:
        p = self.pipeline
        frontend, backend = timing_stats(p.frontend_ms), timing_stats(p.backend_ms)
        per_frame = timing_stats(self.stats.ms)
        return StageTiming(
            stages={
                "vio_per_frame": per_frame,
                "frontend_per_frame": frontend,
                "backend_per_keyframe": backend,
            },
            seconds={"vio": self.stats.seconds, **self._process_seconds()},
            outputs={
                "imu_state": self.imu_states,
                "frame_state": self.frames,
                "keyframe_state": self.keyframes,
            },
            lags={"frame_state": self.clock.lags(self.stats.outputs, self.stats.walls)},
            # the keys `chimera vio` wrote before the runners were one
            extra={
                "frontend_per_frame": frontend,
                "backend_per_keyframe": backend,
                "pipeline_per_frame": per_frame,
            },
        )

    def _process_seconds(self) -> dict[str, float]:
        est = self.pipeline.estimation
        if isinstance(est, RemoteEstimation):
            return {"vio_backend_process_cpu": est.child_cpu_s}
        return {}

    def status(self) -> dict[str, Any]:
        p = self.pipeline
        r = snapshot(p.report)
        backend = p.backend.stats.as_dict()
        n_kf = max(r["keyframes"], 1)
        return {
            "frames_processed": self.frames,
            "keyframes": self.keyframes,
            "initialization": {
                "method": r["init_method"],
                "t": None if r["init_stamp_ns"] is None else r["init_stamp_ns"] * 1e-9,
                "requested": p.config.init.method,
            },
            "tracked_features_per_frame": r["tracked_features"] / max(r["frames"], 1),
            "mono_ransac_inliers_per_keyframe": r["mono_inliers"] / n_kf,
            "stereo_ransac_inliers_per_keyframe": r["stereo_inliers"] / n_kf,
            "new_features_per_keyframe": r["new_features"] / n_kf,
            "frontend_status_counts": r["frontend_status"],
            "backend": backend,
            "incidents": {
                "dropped_frames": r["dropped_frames"],
                "frames_without_right_image": r["frames_without_right"],
                "frames_without_left_image": r["frames_without_left"],
                "blank_frames": r["blank_frames"],
                "imu_gaps": r["imu_gaps"],
                "longest_imu_gap_s": r["longest_imu_gap_s"],
                "reinitializations": r["reinitializations"],
                "backend_failures": backend["failures"],
                "backend_recoveries": backend["recoveries"],
                "stationary_keyframes": r["stationary_keyframes"],
                "vision_lost_keyframes": r["vision_lost_keyframes"],
            },
            "events": r["events"],
            "events_total": r["n_events"],
            "vio": r,
            "vio_backend": backend,
        }


class PoseSourceStage:
    """Known body poses in place of the VIO (``chimera map``): every frame with a pose becomes a
    keyframe packet for the map; frames without one are counted and skipped."""

    def __init__(self, T_world_body: np.ndarray, have_pose: np.ndarray, source: str):
        self.T_world_body = T_world_body  # (len(dataset), 4, 4)
        self.have_pose = have_pose
        self.source = source  # where the poses came from, for status.json
        self.stats = StageStats()
        self.clock = DataClock()
        self.keyframes = 0
        self.without_pose = 0

    @property
    def frames(self) -> int:
        return len(self.stats.outputs)

    def track(self, frame: StereoFrame) -> TrackedFrame:
        self.clock.start(frame.t)
        return TrackedFrame(frame, None, 0.0)

    def complete(self, tracked: TrackedFrame) -> tuple[State | None, KeyframePacket | None]:
        f = tracked.frame
        self.stats.emit(f.t)
        if not self.have_pose[f.index]:
            self.without_pose += 1
            return None, None
        empty = np.zeros((0, 2))
        packet = KeyframePacket(
            self.keyframes, f.t, self.T_world_body[f.index], f, empty, None, empty,
            np.zeros(0, np.int64), {}, self.clock,
        )  # fmt: skip
        self.keyframes += 1
        return None, packet

    def timing(self) -> StageTiming:
        return StageTiming(
            outputs={"posed_frames": self.keyframes},
            lags={"posed_frames": self.clock.lags(self.stats.outputs, self.stats.walls)},
        )

    def status(self) -> dict[str, Any]:
        return {
            "frames_processed": self.frames,
            "keyframes": self.keyframes,
            "poses": {"source": self.source, "frames_without_pose": self.without_pose},
        }


class MesherStage:
    """Kimera-Mesher per keyframe: the local mesh over the smoother horizon."""

    def __init__(
        self,
        mesher: Mesher,
        T_body_cam: np.ndarray,
        viz: SharedVisualizer,
        keep_dir: Path | None = None,
    ):
        self.mesher = mesher
        self.T_body_cam = T_body_cam
        self.viz = viz
        self.keep_dir = keep_dir  # keep every keyframe's mesh as keep_dir/mesh_<stamp_ns>.ply
        from chimera.mesher.mesher import Mesh3D

        self.stats = StageStats()
        self.clock: DataClock | None = None
        self.latest: Mesh3D = Mesh3D.empty()

    def handle(self, p: KeyframePacket) -> None:
        with self.stats.timed():
            mesh = self.mesher.update(
                p.keypoints_rect, p.keypoint_ids, p.landmarks, p.T_world_body @ self.T_body_cam
            )
        self.latest = mesh
        self.clock = p.clock
        self.stats.emit(p.stamp)
        if self.keep_dir is not None:
            write_mesh(self.keep_dir / f"mesh_{p.frame.stamp_ns}.ply", mesh)
        if self.viz.enabled:
            with self.viz.at(p.stamp) as v:
                v.log_mesh("mesh_local", mesh.vertices, mesh.faces)

    def timing(self) -> StageTiming:
        return StageTiming(
            stages={"mesher_per_keyframe": self.stats.summary()},
            seconds={"mesher": self.stats.seconds},
            outputs={"local_mesh": len(self.stats.outputs)},
            lags={"local_mesh": _lags(self.clock, self.stats)},
        )

    def status(self) -> dict[str, Any]:
        return {"mesher": {k: v for k, v in self.summary().items() if k != "mesher_per_keyframe"}}

    def summary(self) -> dict[str, Any]:
        """mesh_stats.json: meshed keyframes, the latest local mesh's size, time per keyframe."""
        mesh = self.latest
        return {
            "keyframes": len(self.stats.outputs),
            "vertices": len(mesh.vertices),
            "faces": len(mesh.faces),
            "mesher_per_keyframe": self.stats.summary(),
        }


def _lags(clock: DataClock | None, stats: StageStats) -> dict[str, float | int]:
    return {"count": 0} if clock is None else clock.lags(stats.outputs, stats.walls)


def write_mesh(path: Path, mesh: Mesh3D) -> None:
    """The local mesh as PLY, one writer for ``mesh_local.ply`` and the per-keyframe meshes."""
    write_ply(path, mesh.vertices, mesh.faces)


class BackgroundOptimizer:
    """Runs ``optimize(stamp)`` in its own thread on request. Requests made while it is busy
    merge into one, so the requesting stage never waits (loop detection for PGO, integration
    for the global mesh) and the work runs as often as it can."""

    def __init__(self, optimize: Callable[[float], None], name: str = "chimera-pgo"):
        self._optimize = optimize
        self._cv = threading.Condition()
        self._request: float | None = None
        self._closed = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def request(self, stamp: float) -> None:
        with self._cv:
            self._request = stamp
            self._cv.notify()

    def close(self, abort: bool = False) -> None:
        """Finish the pending request (unless ``abort``) and stop; re-raise a failure."""
        with self._cv:
            if abort:
                self._request = None
            self._closed = True
            self._cv.notify()
        self._thread.join()
        if self._error is not None:
            raise self._error

    def _loop(self) -> None:
        while True:
            with self._cv:
                while self._request is None and not self._closed:
                    self._cv.wait()
                if self._request is None:
                    return
                stamp, self._request = self._request, None
            try:
                self._optimize(stamp)
            except BaseException as e:  # re-raised by close()
                self._error = e
                return


class LoopClosureStage:
    """Loop detection per keyframe; verified loops trigger a robust PGO of the graph, at most
    every ``min_period`` seconds (each optimization covers every loop found so far), inline or
    (``background``) in a thread of its own. Only every ``every_keyframes``-th keyframe queries
    the detector; the others' poses join the graph. When it falls behind the VIO (threaded
    runs), the runner hands it keyframes to :meth:`defer`: their poses join the graph, detection
    is skipped and counted."""

    deferrable = True

    def __init__(
        self,
        detector: LoopClosureDetector | None,
        graph: OnlinePoseGraph,
        viz: SharedVisualizer,
        min_period: float = 0.0,
        background: bool = False,
        every_keyframes: int = 1,
    ):
        self.detector = detector
        self.graph = graph
        self.every = every_keyframes
        self.viz = viz
        self.min_period = min_period
        self.stats = StageStats()  # per keyframe: detection (+ inline optimization)
        self.pgo_stats = StageStats()  # per optimization; outputs = PGO trajectory updates
        self.loop_stats = StageStats()  # outputs = verified loops
        self.clock: DataClock | None = None
        self.skipped = 0  # keyframes added to the graph without a detection (behind)
        self.loops: list[LoopClosure] = []
        self._pending = 0  # loops not yet handed to an optimization
        self._last_request: float | None = None
        self._background = BackgroundOptimizer(self._optimize) if background else None

    def defer(self, p: KeyframePacket) -> KeyframePacket | None:
        """The packet to queue while behind: only the pose (the graph needs every keyframe)."""
        if p.kf_id % self.every == 0:
            self.skipped += 1
        return dataclasses.replace(p, detect=False, landmarks={})

    def handle(self, p: KeyframePacket) -> None:
        self.clock = p.clock
        if not p.detect or p.kf_id % self.every:
            self.graph.add_keyframe(p.kf_id, p.stamp, p.T_world_body)
            return
        with self.stats.timed():
            self.graph.add_keyframe(p.kf_id, p.stamp, p.T_world_body)
            loop = None
            if self.detector is not None:
                loop = self.detector.add_keyframe(p.kf_id, p.stamp, p.left_rect, p.right_rect)
            if loop is not None:
                self.loops.append(loop)
                self.loop_stats.emit(p.stamp)
                self._pending += self.graph.add_loop_closure(
                    loop.match_id, loop.query_id, loop.T_match_query, loop.covariance
                )
            due = self._last_request is None or p.stamp - self._last_request >= self.min_period
            if not (self._pending and due):
                return
            self._request(p.stamp)
        if self.viz.enabled and loop is not None:
            xyz = self.graph.trajectory().positions
            with self.viz.at(p.stamp) as v:
                v.log_loop_closure(xyz[loop.query_id], xyz[loop.match_id])
                v.log_trajectory("trajectory_pgo", xyz)

    def _request(self, stamp: float) -> None:
        self._pending = 0
        self._last_request = stamp
        if self._background is not None:
            self._background.request(stamp)
        else:
            self._optimize(stamp)

    def _optimize(self, stamp: float) -> None:
        """Robust PGO over every loop so far (the PGO trajectory output)."""
        with self.pgo_stats.timed():
            self.graph.optimize()
        self.pgo_stats.emit(stamp)

    def flush(self, stamp: float) -> None:
        """Optimize the loops that arrived since the last optimization (in the background
        thread, when there is one: :meth:`close` waits for it)."""
        if self._pending:
            self._request(stamp)

    def finish(self, stamp: float) -> None:
        """:meth:`flush`, then wait for the optimization."""
        self.flush(stamp)
        self.close()

    def close(self, abort: bool = False) -> None:
        if self._background is not None:
            background, self._background = self._background, None
            background.close(abort)

    def timing(self) -> StageTiming:
        return StageTiming(
            stages={
                "loop_closure_per_keyframe": self.stats.summary(),
                "pgo_per_optimization": self.pgo_stats.summary(),
            },
            seconds={"loop_closure": self.stats.seconds, "pgo": self.pgo_stats.seconds},
            outputs={
                "loop_closures": len(self.loops),
                "pgo_trajectory": len(self.pgo_stats.outputs),
            },
            lags={
                "loop_closures": _lags(self.clock, self.loop_stats),
                "pgo_trajectory": _lags(self.clock, self.pgo_stats),
            },
        )

    def status(self) -> dict[str, Any]:
        det = self.detector
        return {
            "loop_closure": {
                "enabled": det is not None,
                "skipped_keyframes": self.skipped,
                "detected": [
                    {
                        "query_id": lp.query_id,
                        "match_id": lp.match_id,
                        "query_stamp": lp.query_stamp,
                        "match_stamp": lp.match_stamp,
                        "mono_inliers": lp.mono_inliers,
                        "stereo_inliers": lp.stereo_inliers,
                    }
                    for lp in list(self.loops)
                ],
                "accepted_by_pgo": [list(p) for p in self.graph.accepted],
                "rejected_by_pgo": [list(p) for p in self.graph.rejected],
                "optimizations": self.graph.optimizations,
                "detector": None if det is None else snapshot(det.stats, skip=("timing_ms",)),
            }
        }


class MappingStage:
    """TSDF + label fusion of keyframe depth at PGO-corrected poses (at the given poses without a
    pose graph); the global mesh about every ``mesh_period`` seconds of sequence time (None:
    only when asked, at the end), inline or (``background``, threaded runs) in a thread of its
    own, so the next keyframe's dense stereo overlaps the meshing (requests made while it meshes
    merge into one). Behind the VIO (threaded runs), keyframes handed to :meth:`defer` are
    skipped and counted."""

    deferrable = True

    def __init__(
        self,
        integrator: TsdfIntegrator,
        depth: DepthSource,
        T_body_cam0: np.ndarray,
        labels: LabelTable | None,
        graph: OnlinePoseGraph | None,
        viz: SharedVisualizer,
        every_keyframes: int = 1,
        mesh_period: float | None = 1.0,
        background: bool = False,
    ):
        self.integrator = integrator
        self.depth = depth
        self.T_body_cam0 = T_body_cam0
        self.labels = labels
        self.graph = graph
        self.viz = viz
        self.every = every_keyframes
        self.mesh_period = mesh_period
        self.stats = StageStats()  # per integrated keyframe
        self.mesh_stats = StageStats()  # per global mesh extraction
        self.frames: list[FrameStats] = []  # of the integrated frames
        self.skipped = 0  # keyframes without depth
        self.skipped_behind = 0  # keyframes left out while behind the VIO
        self.clock: DataClock | None = None
        self.latest: Mesh | None = None
        self.lock = threading.Lock()  # held while the map changes
        self._last_mesh_stamp: float | None = None
        self._last_stamp = 0.0
        from chimera.semantics.marching_cubes import MeshExtractor

        ic = integrator.config
        self._extractor = MeshExtractor(ic.mesh_min_weight, ic.mesh_max_blocks)
        self.remeshed: list[int] = []  # blocks re-meshed per extraction (the mesh budget's work)
        self._background = (
            BackgroundOptimizer(self._periodic, "chimera-global-mesh") if background else None
        )

    def defer(self, p: KeyframePacket) -> KeyframePacket | None:
        """Nothing to queue while behind: the keyframe is left out of the map."""
        if p.kf_id % self.every == 0:
            self.skipped_behind += 1
        return None

    def handle(self, p: KeyframePacket) -> None:
        self.clock = p.clock
        if p.kf_id % self.every:
            return
        with self.stats.timed():
            df = self.depth(p.frame, self.labels is not None)
            if df is None:
                self.skipped += 1
                return
            T = p.T_world_body @ self.T_body_cam0
            if self.graph is not None:
                T = self.graph.map_from_odometry() @ T
            with self.lock:
                st = self.integrator.integrate(
                    df.depth, T, rays=df.rays, labels=df.labels, intensity=df.intensity
                )
            self.frames.append(st)
        self._last_stamp = p.stamp
        if self.mesh_period is None:
            return
        if self._last_mesh_stamp is None or p.stamp - self._last_mesh_stamp >= self.mesh_period:
            self._last_mesh_stamp = p.stamp
            if self._background is not None:
                self._background.request(p.stamp)
            else:
                self._periodic(p.stamp)

    def _periodic(self, stamp: float) -> None:
        self.extract(stamp, complete=False)

    def close(self, abort: bool = False) -> None:
        """Wait for the periodic extraction under way (``abort``: drop a pending one)."""
        if self._background is not None:
            background, self._background = self._background, None
            background.close(abort)

    def extract(self, stamp: float | None = None, complete: bool = True) -> Mesh:
        """Mesh the map now (the global mesh output); a periodic extraction (``complete``
        False) re-meshes at most ``mapping.mesh_max_blocks`` changed blocks."""
        stamp = self._last_stamp if stamp is None else stamp
        with self.mesh_stats.timed(), self.lock:
            mesh = self._extractor.extract(
                self.integrator.grid, self.integrator.class_ids, complete=complete
            )
            if complete:
                from chimera.semantics.objects import clean_mesh

                ic = self.integrator.config
                mesh = clean_mesh(
                    mesh,
                    ic.mesh_min_component_vertices,
                    ic.mesh_min_label_island_vertices,
                    ic.label_confidence_base,
                    ic.mesh_label_island_keep_ratio,
                )
        self.remeshed.append(self._extractor.remeshed)
        self.latest = mesh
        # a background extraction may finish after a newer one was requested: keep the newer
        last = self._last_mesh_stamp
        self._last_mesh_stamp = stamp if last is None else max(last, stamp)
        self.mesh_stats.emit(stamp)
        if self.viz.enabled and len(mesh.faces):
            colors = (
                self.labels.color_lut()[mesh.labels]
                if self.labels is not None
                else np.repeat(np.clip(mesh.intensity, 0, 255).astype(np.uint8)[:, None], 3, 1)
            )
            with self.viz.at(stamp) as v:
                v.log_mesh("semantic_mesh", mesh.vertices, mesh.faces, colors)
        return mesh

    def timing(self) -> StageTiming:
        return StageTiming(
            stages={
                "mapping_per_keyframe": self.stats.summary(),
                "global_mesh_per_extraction": self.mesh_stats.summary(),
            },
            seconds={"mapping": self.stats.seconds, "global_mesh": self.mesh_stats.seconds},
            outputs={"global_mesh": len(self.mesh_stats.outputs)},
            lags={"global_mesh": _lags(self.clock, self.mesh_stats)},
        )

    def status(self) -> dict[str, Any]:
        return {
            "mapping": {
                "integrated_keyframes": len(self.frames),
                "skipped_keyframes": self.skipped + self.skipped_behind,
                "skipped_behind": self.skipped_behind,
                "skipped_without_depth": self.skipped,
                "rays_thinned": sum(f.rays_thinned for f in list(self.frames)),
                "mesh_blocks_remeshed_max": max(self.remeshed, default=0),
                "mesh_blocks_waiting": self._extractor.deferred,
                "depth_source": self.depth.name,
                "depth_description": self.depth.description,
            }
        }

    def map_stats(self, mesh: Mesh, skipped_before: int = 0) -> dict[str, Any]:
        """Figures for ``map_stats.json``: size, memory, speed, surface (``skipped_before``:
        frames the source dropped, e.g. for want of a pose)."""
        g = self.integrator.grid
        frames = list(self.frames)
        ms = np.array([f.seconds * 1e3 for f in frames]) if frames else np.zeros(1)
        cpu = np.array([f.cpu_seconds * 1e3 for f in frames]) if frames else np.zeros(1)
        area = mesh.area()
        mem_mb = g.memory_bytes() / 1e6
        return {
            "frames": len(frames),
            "skipped_frames": self.skipped + self.skipped_behind + skipped_before,
            "voxel_size_m": g.voxel_size,
            "block_size": g.block_size,
            "blocks": g.num_blocks,
            "voxels": g.num_voxels,
            "observed_voxels": g.observed_voxels(self.integrator.config.mesh_min_weight),
            "classes": self.integrator.num_classes,
            "memory_mb": mem_mb,
            "ms_per_frame_mean": float(ms.mean()),
            "ms_per_frame_p95": float(np.percentile(ms, 95)),
            "cpu_ms_per_frame_mean": float(cpu.mean()),
            "cpu_ms_per_frame_p95": float(np.percentile(cpu, 95)),
            "mesh_vertices": len(mesh.vertices),
            "mesh_faces": len(mesh.faces),
            "surface_area_m2": area,
            "mb_per_m2": mem_mb / area if area > 0 else None,
        }
