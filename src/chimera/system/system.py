"""The whole system as one step object: ``SlamSystem.process(frame)`` runs every stage in order.

The same stage objects serve the threaded runner (:mod:`chimera.system.threads`), so the
sequential mode is not a second implementation but the same code without threads; the one
difference is timing: a threaded frontend predicts from the newest estimate its backend has
published, not always the previous keyframe's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chimera.errors import ConfigError
from chimera.io.euroc import EurocDataset, StereoFrame
from chimera.lcd import LoopClosureDetector
from chimera.mesher import Mesher
from chimera.pgo.online import OnlinePoseGraph
from chimera.semantics import RawDepth, StereoDepth, TsdfIntegrator
from chimera.system.stages import (
    KeyframePacket,
    LoopClosureStage,
    MappingStage,
    MesherStage,
    SharedVisualizer,
    TrackedFrame,
    VioStage,
)
from chimera.vio import State, StereoVio
from chimera.vio.recording import StateRecorder
from chimera.viz.visualizer import NullVisualizer


class SlamSystem:
    """VIO → mesher → loop closure + robust PGO → metric-semantic map, for one dataset."""

    def __init__(self, dataset: EurocDataset, config: Any, viz: NullVisualizer | None = None):
        self.dataset = dataset
        self.config = config
        self.notes: list[str] = []  # decisions worth telling the user (stage off, fallback)
        sys_cfg = config.system
        self.viz = SharedVisualizer(viz or NullVisualizer())
        self.vio = VioStage(
            StereoVio.from_dataset(dataset, config.vio), self.viz, config.mesher.min_observations
        )
        rig = self.vio.pipeline.rig
        self.trajectories = StateRecorder()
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

    def track(self, frame: StereoFrame) -> TrackedFrame:
        """The VIO frontend step (the frontend thread)."""
        return self.vio.track(frame)

    def complete(self, tracked: TrackedFrame) -> tuple[State, KeyframePacket | None]:
        """The VIO backend step (the backend thread): the frame's state, a keyframe's packet."""
        state, packet = self.vio.complete(tracked)
        self.trajectories.add(state)
        return state, packet

    def process(self, frame: StereoFrame) -> State:
        """One frame through every stage, in order (the sequential, deterministic mode)."""
        state, packet = self.complete(self.track(frame))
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
