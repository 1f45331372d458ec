"""The whole system as one step object: ``SlamSystem.process(frame)`` runs every stage in order.

The same stage objects serve the threaded runner (:mod:`chimera.pipeline.threads`), so the
sequential mode is not a second implementation but the same code without threads: what tests
check in it is what the threaded run computes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chimera.errors import ConfigError
from chimera.io.euroc import EurocDataset, StereoFrame
from chimera.lcd import LoopClosureDetector
from chimera.mesher import Mesher
from chimera.pgo.online import OnlinePoseGraph
from chimera.pipeline.stages import (
    KeyframePacket,
    LoopClosureStage,
    MappingStage,
    MesherStage,
    SharedVisualizer,
    VioStage,
)
from chimera.semantics import RawDepth, StereoDepth, TsdfIntegrator
from chimera.vio import Pipeline, State
from chimera.viz.visualizer import NullVisualizer


@dataclass
class Trajectories:
    """The VIO's outputs as they arrive: body poses at keyframes, frames and IMU rate."""

    kf_stamps: list[int] = field(default_factory=list)
    kf_poses: list[np.ndarray] = field(default_factory=list)
    frame_stamps: list[int] = field(default_factory=list)
    frame_poses: list[np.ndarray] = field(default_factory=list)
    imu_stamps: list[np.ndarray] = field(default_factory=list)
    imu_poses: list[np.ndarray] = field(default_factory=list)
    first_stamp: int | None = None
    last_stamp: int | None = None

    def add(self, state: State) -> None:
        if self.first_stamp is None:
            self.first_stamp = state.stamp_ns
        self.last_stamp = state.stamp_ns
        if not state.initialized:
            return
        self.frame_stamps.append(state.stamp_ns)
        self.frame_poses.append(state.pose)
        if state.is_keyframe:
            self.kf_stamps.append(state.stamp_ns)
            self.kf_poses.append(state.pose)
        if len(state.imu_stamps_ns):
            self.imu_stamps.append(state.imu_stamps_ns)
            self.imu_poses.append(state.imu_poses)

    @property
    def duration_s(self) -> float:
        if self.first_stamp is None or self.last_stamp is None:
            return 0.0
        return (self.last_stamp - self.first_stamp) * 1e-9


class SlamSystem:
    """VIO → mesher → loop closure + robust PGO → metric-semantic map, for one dataset."""

    def __init__(self, dataset: EurocDataset, config: Any, viz: NullVisualizer | None = None):
        self.dataset = dataset
        self.config = config
        self.notes: list[str] = []  # decisions worth telling the user (stage off, fallback)
        sys_cfg = config.system
        self.viz = SharedVisualizer(viz or NullVisualizer())
        self.vio = VioStage(
            Pipeline.from_dataset(dataset, config.vio), self.viz, config.mesher.min_observations
        )
        rig = self.vio.pipeline.rig
        self.trajectories = Trajectories()
        self.pose_graph = OnlinePoseGraph(config.pgo)
        self.mesher = (
            MesherStage(Mesher(config.mesher), rig.T_B_Lrect, self.viz) if sys_cfg.mesher else None
        )
        detector = None
        if sys_cfg.loop_closure:
            detector = LoopClosureDetector(rig, config=config.loop_closure)
        self.loop_closure = LoopClosureStage(
            detector, self.pose_graph, self.viz, sys_cfg.pgo_min_period_s,
            background=not sys_cfg.sequential,
        )  # fmt: skip
        self.mapping = self._mapping_stage() if sys_cfg.mapping else None

    # -- construction --------------------------------------------------------------------

    def _mapping_stage(self) -> MappingStage:
        ds, cfg = self.dataset, self.config
        source = cfg.system.depth_source
        if source == "auto":
            source = "depth0" if ds.has_depth else "stereo"
            self.notes.append(f"map depth from {source}")
        mapping_cfg = cfg.mapping.model_copy(update={"depth_source": source})
        label_ids = ds.labels.ids if ds.labels is not None else np.zeros(0, np.int64)
        integrator = TsdfIntegrator(mapping_cfg, label_ids)
        depth: RawDepth | StereoDepth
        if source == "stereo":
            depth = StereoDepth(ds.cam0, ds.cam1, mapping_cfg)
        else:
            if not ds.has_depth:
                raise ConfigError(
                    f"{ds.root}: system.depth_source is depth0 but the dataset has no depth0 "
                    "(use auto or stereo)"
                )
            depth = RawDepth(ds.cam0)
        return MappingStage(
            integrator, depth, ds.cam0.T_BS, ds.labels if ds.has_semantics else None,
            self.pose_graph, self.viz, cfg.system.map_every_keyframes,
            cfg.system.global_mesh_period_s,
        )  # fmt: skip

    # -- the step ------------------------------------------------------------------------

    @property
    def keyframe_stages(self) -> list[MesherStage | LoopClosureStage | MappingStage]:
        """Stages fed with every keyframe packet, in the order the sequential mode runs them."""
        stages: list[Any] = [self.mesher, self.loop_closure, self.mapping]
        return [s for s in stages if s is not None]

    def step_vio(self, frame: StereoFrame) -> tuple[State, KeyframePacket | None]:
        state, packet = self.vio.handle(frame)
        self.trajectories.add(state)
        return state, packet

    def process(self, frame: StereoFrame) -> State:
        """One frame through every stage, in order (the sequential, deterministic mode)."""
        state, packet = self.step_vio(frame)
        if packet is not None:
            for stage in self.keyframe_stages:
                stage.handle(packet)
        return state

    def finish(self) -> None:
        """End of data: optimize the loops still pending, extract the final global mesh."""
        last = self.trajectories.last_stamp
        self.loop_closure.finish(0.0 if last is None else last * 1e-9)
        if self.mapping is not None and self.mapping.frames:
            self.mapping.extract()

    def close(self, abort: bool = False) -> None:
        """Stop the background PGO (``abort``: without its pending work), close the viewer."""
        try:
            self.loop_closure.close(abort)
        finally:
            self.viz.close()
