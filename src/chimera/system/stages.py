"""The stages of the full system, each a step object that the sequential system and the
threaded runner drive the same way: VIO per frame (frontend, then backend); mesher, loop
closure + PGO and mapping per keyframe. A stage keeps its own timing and output counts; stages
share data only through the :class:`KeyframePacket` the VIO emits and the pose graph's
correction (which mapping reads).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chimera.io.euroc import LabelTable, StereoFrame
from chimera.lcd import LoopClosure, LoopClosureDetector
from chimera.mesher import Mesh3D, Mesher
from chimera.pgo.online import OnlinePoseGraph
from chimera.semantics import Mesh, MeshExtractor, RawDepth, StereoDepth, TsdfIntegrator
from chimera.vio import KeyframeJob, State, StereoVio
from chimera.viz.visualizer import NullVisualizer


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


@dataclass
class StageStats:
    """Wall time per call and the sequence stamps [s] of each output the stage produced."""

    ms: list[float] = field(default_factory=list)
    outputs: list[float] = field(default_factory=list)

    def timed(self) -> _Timer:
        return _Timer(self.ms)


class _Timer:
    def __init__(self, sink: list[float]):
        self._sink = sink

    def __enter__(self) -> None:
        self._t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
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


@dataclass
class TrackedFrame:
    """A frame after the VIO's frontend step, on its way to the backend step."""

    frame: StereoFrame
    result: State | KeyframeJob  # the frame's state, or the keyframe's backend job
    ms: float  # frontend step wall time


class VioStage:
    """Stereo VIO per frame in two steps (frontend ``track``, backend ``complete``, which may
    run in two threads); on keyframes, packs what the other stages need."""

    def __init__(self, pipeline: StereoVio, viz: SharedVisualizer, min_observations: int = 0):
        self.pipeline = pipeline
        self.viz = viz
        self.min_observations = min_observations  # of the landmarks handed to the mesher
        self.stats = StageStats()  # per frame: both steps
        self.imu_states = 0
        self.keyframes = 0

    def track(self, frame: StereoFrame) -> TrackedFrame:
        t0 = time.perf_counter()
        result = self.pipeline.track(frame)
        return TrackedFrame(frame, result, (time.perf_counter() - t0) * 1e3)

    def complete(self, tracked: TrackedFrame) -> tuple[State, KeyframePacket | None]:
        t0 = time.perf_counter()
        state = tracked.result
        if isinstance(state, KeyframeJob):
            state = self.pipeline.estimate(state)
        self.stats.ms.append(tracked.ms + (time.perf_counter() - t0) * 1e3)
        stamp = state.stamp_ns * 1e-9
        self.imu_states += len(state.imu_stamps_ns)
        self.stats.outputs.append(stamp)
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
        )
        self.keyframes += 1
        if self.viz.enabled and landmarks:
            with self.viz.at(stamp) as v:
                v.log_landmarks(np.array(list(landmarks.values())))
        return state, packet


class MesherStage:
    """Kimera-Mesher per keyframe: the local mesh over the smoother horizon."""

    def __init__(self, mesher: Mesher, T_body_cam: np.ndarray, viz: SharedVisualizer):
        self.mesher = mesher
        self.T_body_cam = T_body_cam
        self.viz = viz
        self.stats = StageStats()
        self.latest: Mesh3D = Mesh3D.empty()

    def handle(self, p: KeyframePacket) -> None:
        with self.stats.timed():
            mesh = self.mesher.update(
                p.keypoints_rect, p.keypoint_ids, p.landmarks, p.T_world_body @ self.T_body_cam
            )
        self.latest = mesh
        self.stats.outputs.append(p.stamp)
        if self.viz.enabled:
            with self.viz.at(p.stamp) as v:
                v.log_mesh("mesh_local", mesh.vertices, mesh.faces)


class BackgroundOptimizer:
    """Runs ``optimize(stamp)`` in its own thread on request. Requests made while it is busy
    merge into one, so loop detection never waits for PGO and PGO runs as often as it can."""

    def __init__(self, optimize: Callable[[float], None]):
        self._optimize = optimize
        self._cv = threading.Condition()
        self._request: float | None = None
        self._closed = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop, name="chimera-pgo", daemon=True)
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
    (``background``) in a thread of its own."""

    def __init__(
        self,
        detector: LoopClosureDetector | None,
        graph: OnlinePoseGraph,
        viz: SharedVisualizer,
        min_period: float = 0.0,
        background: bool = False,
    ):
        self.detector = detector
        self.graph = graph
        self.viz = viz
        self.min_period = min_period
        self.stats = StageStats()  # per keyframe: detection (+ inline optimization)
        self.pgo_stats = StageStats()  # per optimization; outputs = PGO trajectory updates
        self.loops: list[LoopClosure] = []
        self._pending = 0  # loops not yet handed to an optimization
        self._last_request: float | None = None
        self._background = BackgroundOptimizer(self._optimize) if background else None

    def handle(self, p: KeyframePacket) -> None:
        with self.stats.timed():
            self.graph.add_keyframe(p.kf_id, p.stamp, p.T_world_body)
            loop = None
            if self.detector is not None:
                loop = self.detector.add_keyframe(p.kf_id, p.stamp, p.left_rect, p.right_rect)
            if loop is not None:
                self.loops.append(loop)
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
        self.pgo_stats.outputs.append(stamp)

    def finish(self, stamp: float) -> None:
        """Optimize the loops that arrived since the last optimization; wait for it."""
        if self._pending:
            self._request(stamp)
        self.close()

    def close(self, abort: bool = False) -> None:
        if self._background is not None:
            background, self._background = self._background, None
            background.close(abort)


class MappingStage:
    """TSDF + label fusion of keyframe depth at PGO-corrected poses; the global mesh about every
    ``mesh_period`` seconds of sequence time."""

    def __init__(
        self,
        integrator: TsdfIntegrator,
        depth: RawDepth | StereoDepth,
        T_body_cam0: np.ndarray,
        labels: LabelTable | None,
        graph: OnlinePoseGraph,
        viz: SharedVisualizer,
        every_keyframes: int = 1,
        mesh_period: float = 1.0,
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
        self.frames: list[Any] = []  # FrameStats of the integrated frames
        self.skipped = 0
        self.latest: Mesh | None = None
        self.lock = threading.Lock()  # held while the map changes
        self._last_mesh_stamp: float | None = None
        self._last_stamp = 0.0
        self._extractor = MeshExtractor(integrator.config.mesh_min_weight)

    def handle(self, p: KeyframePacket) -> None:
        if p.kf_id % self.every:
            return
        with self.stats.timed():
            df = self._depth_frame(p.frame)
            if df is None:
                self.skipped += 1
                return
            T = self.graph.map_from_odometry() @ p.T_world_body @ self.T_body_cam0
            with self.lock:
                st = self.integrator.integrate(
                    df.depth, T, rays=df.rays, labels=df.labels, intensity=df.intensity
                )
            self.frames.append(st)
        self._last_stamp = p.stamp
        if self._last_mesh_stamp is None or p.stamp - self._last_mesh_stamp >= self.mesh_period:
            self.extract(p.stamp)

    def _depth_frame(self, frame: StereoFrame) -> Any:
        labels = frame.semantic
        if isinstance(self.depth, StereoDepth):
            return self.depth(frame.left, frame.right, labels)
        depth = frame.depth
        return None if depth is None else self.depth(depth, labels, frame.left)

    def extract(self, stamp: float | None = None) -> Mesh:
        """Mesh the whole map now (the global mesh output)."""
        stamp = self._last_stamp if stamp is None else stamp
        with self.mesh_stats.timed(), self.lock:
            mesh = self._extractor.extract(self.integrator.grid, self.integrator.class_ids)
        self.latest = mesh
        self._last_mesh_stamp = stamp
        self.mesh_stats.outputs.append(stamp)
        if self.viz.enabled and len(mesh.faces):
            colors = (
                self.labels.color_lut()[mesh.labels]
                if self.labels is not None
                else np.repeat(np.clip(mesh.intensity, 0, 255).astype(np.uint8)[:, None], 3, 1)
            )
            with self.viz.at(stamp) as v:
                v.log_mesh("semantic_mesh", mesh.vertices, mesh.faces, colors)
        return mesh
