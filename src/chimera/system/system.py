"""The whole system as one step object: ``SlamSystem.process(frame)`` runs every stage in order.

The same stage objects serve the threaded runner (:mod:`chimera.system.threads`), so the
sequential mode is not a second implementation but the same code without threads; the one
difference is timing: a threaded frontend predicts from the newest estimate its backend has
published, not always the previous keyframe's.

Which stages exist follows ``config.system`` (``mesher``, ``pose_graph``, ``loop_closure``,
``mapping``) and the source: the VIO, or known poses (:class:`PoseSourceStage`, ``chimera map``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from chimera.io.euroc import EurocDataset, StereoFrame
from chimera.system.config import ChimeraConfig
from chimera.system.stages import (
    KeyframePacket,
    LoopClosureStage,
    MappingStage,
    MesherStage,
    PoseSourceStage,
    SharedVisualizer,
    TrackedFrame,
    VioStage,
)
from chimera.vio.recording import StateRecorder
from chimera.vio.stereo_vio import State, StereoVio
from chimera.viz.visualizer import NullVisualizer

if TYPE_CHECKING:
    from chimera.pgo.online import OnlinePoseGraph

KeyframeStage = MesherStage | LoopClosureStage | MappingStage


class SlamSystem:
    """VIO → mesher → loop closure + robust PGO → metric-semantic map, for one dataset."""

    def __init__(
        self,
        dataset: EurocDataset,
        config: ChimeraConfig,
        viz: NullVisualizer | None = None,
        poses: PoseSourceStage | None = None,
        keep_meshes: Path | None = None,
    ):
        """``poses``: a pose source in place of the VIO; ``keep_meshes``: a folder for every
        keyframe's local mesh."""
        self.dataset = dataset
        self.config = config
        self.notes: list[str] = []  # decisions worth telling the user (stage off, fallback)
        sc = config.system
        self.viz = SharedVisualizer(viz or NullVisualizer())
        self.trajectories = StateRecorder()
        self.source: VioStage | PoseSourceStage
        self.vio: VioStage | None = None
        if poses is None:
            self.vio = VioStage(
                StereoVio.from_dataset(dataset, config.vio), self.viz,
                config.mesher.min_observations,
            )  # fmt: skip
            self.source = self.vio
        else:
            self.source = poses
        # each keyframe stage's modules load with the stage (`chimera vio` needs none: ~0.5 s)
        self.pose_graph: OnlinePoseGraph | None = None
        if sc.pose_graph or sc.loop_closure:
            from chimera.pgo.online import OnlinePoseGraph

            self.pose_graph = OnlinePoseGraph(config.pgo)
        self.mesher: MesherStage | None = None
        if sc.mesher and self.vio is not None:
            from chimera.mesher.mesher import Mesher

            rig = self.vio.pipeline.rig
            self.mesher = MesherStage(Mesher(config.mesher), rig.T_B_Lrect, self.viz, keep_meshes)
        self.loop_closure: LoopClosureStage | None = None
        if self.pose_graph is not None:
            detector = None
            if sc.loop_closure and self.vio is not None:
                from chimera.lcd.detector import LoopClosureDetector

                detector = LoopClosureDetector(self.vio.pipeline.rig, config=config.loop_closure)
            self.loop_closure = LoopClosureStage(
                detector, self.pose_graph, self.viz, sc.pgo_min_period_s,
                background=not sc.sequential, every_keyframes=sc.loop_closure_every_keyframes,
            )  # fmt: skip
        self.mapping = self._mapping_stage() if sc.mapping else None
        self._finished: list[KeyframeStage] = []  # stages whose end-of-data work is done

    def _mapping_stage(self) -> MappingStage:
        from chimera.semantics.budget import check_map_budget
        from chimera.semantics.integrator import TsdfIntegrator
        from chimera.system.depth import make_depth_source

        ds, cfg = self.dataset, self.config
        depth = make_depth_source(ds, cfg.system.depth_source, cfg.mapping)
        if cfg.system.depth_source == "auto":
            self.notes.append(f"map depth from {depth.description}")
        mapping_cfg = cfg.mapping.model_copy(update={"depth_source": depth.name})
        label_ids = ds.labels.ids if ds.labels is not None else np.zeros(0, np.int64)
        check_map_budget(self._expected_camera_positions(), mapping_cfg, len(label_ids))
        integrator = TsdfIntegrator(mapping_cfg, label_ids)
        every = cfg.system.map_every_keyframes if self.vio is not None else 1
        # without a VIO there is no live view to feed: mesh once, at the end
        period = cfg.system.global_mesh_period_s if self.vio is not None else None
        return MappingStage(
            integrator, depth, ds.cam0.T_BS, ds.labels if ds.has_semantics else None,
            self.pose_graph, self.viz, every, period, background=not cfg.system.sequential,
        )  # fmt: skip

    def _expected_camera_positions(self) -> np.ndarray:
        """Where the cameras will be, for the map budget: the given poses, else the ground
        truth; none when neither is known (a VIO run on data without ground truth)."""
        T_bs = self.dataset.cam0.T_BS
        if isinstance(self.source, PoseSourceStage):
            poses = self.source.T_world_body[self.source.have_pose]
        elif self.dataset.ground_truth is not None:
            poses = self.dataset.ground_truth.trajectory().poses
        else:
            return np.zeros((0, 3))
        return (poses @ T_bs)[:, :3, 3]

    # -- the step ------------------------------------------------------------------------

    @property
    def keyframe_stages(self) -> list[KeyframeStage]:
        """Stages fed with every keyframe packet, in the order the sequential mode runs them."""
        stages: list[KeyframeStage | None] = [self.mesher, self.loop_closure, self.mapping]
        return [s for s in stages if s is not None]

    @property
    def frames_done(self) -> int:
        return self.source.frames

    @property
    def keyframes(self) -> int:
        return self.source.keyframes

    def track(self, frame: StereoFrame) -> TrackedFrame:
        """The source's first step (the frontend thread)."""
        return self.source.track(frame)

    def complete(self, tracked: TrackedFrame) -> tuple[State | None, KeyframePacket | None]:
        """The source's second step (the backend thread): the frame's state, a keyframe's
        packet."""
        state, packet = self.source.complete(tracked)
        if state is not None:
            self.trajectories.add(state)
        return state, packet

    def process(self, frame: StereoFrame) -> State | None:
        """One frame through every stage, in order (the sequential, deterministic mode)."""
        state, packet = self.complete(self.track(frame))
        if packet is not None:
            for stage in self.keyframe_stages:
                stage.handle(packet)
        return state

    def finish_stage(self, stage: KeyframeStage) -> None:
        """End of data for one keyframe stage, once its last packet is handled: loop closure
        optimizes the loops still pending (in its PGO thread, when it has one), mapping
        extracts the final global mesh. The threaded runner calls it in each stage's own
        thread as soon as that stage has drained its queue, so the final PGO, the final mesh
        and the other stages' last keyframes overlap; the mesh does not depend on that
        optimization (keyframes were fused at the poses of their time)."""
        if stage in self._finished:
            return
        self._finished.append(stage)
        if stage is self.loop_closure:
            last = self.trajectories.last_stamp
            self.loop_closure.flush(0.0 if last is None else last * 1e-9)
        elif stage is self.mapping:
            self.mapping.close()  # the periodic extraction under way first
            if self.mapping.frames or self.vio is None:
                self.mapping.extract()  # a map of known poses is written even when empty

    def finish(self) -> None:
        """End of data: :meth:`finish_stage` of every stage not finished yet, in order, then
        wait for the last optimization."""
        for stage in self.keyframe_stages:
            self.finish_stage(stage)
        if self.loop_closure is not None:
            self.loop_closure.close()

    def close(self, abort: bool = False) -> None:
        """Stop the background PGO and meshing (``abort``: without their pending work), close
        the viewer."""
        try:
            if self.loop_closure is not None:
                self.loop_closure.close(abort)
        finally:
            try:
                if self.mapping is not None:
                    self.mapping.close(abort)
            finally:
                self.viz.close()
