"""The root configuration of a run, written out in code: one section per stage, each defined
in its stage's ``config.py`` (none imports GTSAM or OpenCV, so ``--help`` stays fast), plus the
``system`` section that belongs to no single stage: threading, stage switches, output rates and
checkpoints.

To add a stage, give it a ``config.py`` with its section and add a field to :class:`ChimeraConfig`;
``chimera config dump`` and every run's saved ``config.yaml`` then include it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from chimera.config import Section, load_section, save_commented
from chimera.eval.config import EvalConfig
from chimera.lcd.config import LoopClosureConfig
from chimera.mesher.config import MesherConfig
from chimera.pgo.config import OnlinePgoConfig
from chimera.semantics.config import MappingConfig
from chimera.vio.config import VioConfig


class SystemConfig(Section):
    """How the stages are run together (``chimera run``; ``chimera vio`` and ``chimera map``
    switch stages off)."""

    sequential: bool = Field(
        False, description="Run every stage in the calling thread, in order (deterministic)."
    )
    queue_size: int = Field(
        4, ge=1,
        description="Capacity of each queue between stage threads (back-pressure); the one "
        "from the VIO frontend to its backend holds twice as many frames.",
    )  # fmt: skip
    mesher: bool = Field(True, description="Build the local 3D mesh per keyframe.")
    pose_graph: bool = Field(
        True,
        description="Keep the keyframe pose graph (pose_graph.g2o, trajectory_pgo.tum); loop "
        "closure implies it.",
    )
    loop_closure: bool = Field(True, description="Detect loops and run robust PGO.")
    mapping: bool = Field(True, description="Fuse the metric-semantic TSDF map.")
    depth_source: Literal["auto", "depth0", "stereo"] = Field(
        "stereo",
        description="Map depth: dense stereo on cam0/cam1 (a stereo-inertial system's depth), "
        "the dataset's depth0 (in synthetic data: ground-truth depth), or auto (depth0 when "
        "present, else stereo).",
    )
    pgo_min_period_s: float = Field(
        5.0, ge=0.0,
        description="Optimize the pose graph at most this often [s of sequence time]; loops "
        "arriving in between join the next optimization (and the final one). Each whole-graph "
        "PCM + GNC solve costs ~1 s on a 5-minute graph, so batching keeps the run real-time.",
    )  # fmt: skip
    map_every_keyframes: int = Field(
        2, ge=1,
        description="Integrate the depth of every n-th keyframe into the map (dense stereo + "
        "TSDF is the costliest stage: ~140 ms of CPU a full-size keyframe). 2 halves it; on "
        "the tuning room (seed 9151, 20 s, stereo depth) map RMSE 3.59 vs 3.57 cm, mIoU 0.930 "
        "vs 0.933, completeness 40.9 vs 43.9 % against every keyframe. Every 3rd saves another "
        "third but cost 4.4 % of the mIoU on the tuning room 9123 (0.877 vs 0.917, 40 s).",
    )  # fmt: skip
    loop_closure_every_keyframes: int = Field(
        2, ge=1,
        description="Query loop closure with every n-th keyframe (the others join the pose "
        "graph without a query): ORB, the place query and its verification cost ~45 ms of "
        "CPU a full-size keyframe, and neighbouring keyframes see the same place. Tuning room "
        "9123 (40 s, keyframes at 5 Hz): every 2nd finds 48 loops instead of 95, none wrong, "
        "in all 11 two-second stretches with a loop, for half the CPU; PGO ATE 3.8 vs 3.6 mm. "
        "Tuning warehouse 9124 (30 s, sequential): PGO ATE 1.45 vs 1.61 cm, but the map, fused "
        "at the corrections of the loops found so far, 4.7 vs 4.1 cm RMSE, mIoU 0.516 vs 0.526.",
    )  # fmt: skip
    global_mesh_period_s: float = Field(
        4.0, gt=0.0,
        description="Extract the global mesh this often [s of sequence time] (the live view's "
        "and the checkpoints' mesh; the final mesh is extracted in full at the end, the same "
        "whatever the period). Each extraction re-meshes the blocks fused since the last one, "
        "and most blocks in view are fused again within a second or two, so the work falls "
        "with the period: tuning room 9123 (40 s, ground-truth poses and depth, every 8th "
        "frame) re-meshed 3919 blocks in 22 extractions at 2 s (2.8 s of CPU under load), "
        "2545 in 12 at 4 s (1.7 s); the final mesh byte-identical.",
    )  # fmt: skip
    checkpoint_period_s: float = Field(
        10.0, gt=0.0, description="Rewrite the outputs this often [s of wall time]."
    )
    memory_sample_period_s: float = Field(
        1.0, gt=0.0, description="Sample the resident memory this often [s of wall time]."
    )
    malloc_arenas: int = Field(
        2, ge=0,
        description="glibc heap arenas for the stage threads (0: glibc's default of 8 per "
        "core). Each arena keeps the pages its thread freed, so many arenas grow the resident "
        "memory by fragmentation alone; ignored off glibc.",
    )  # fmt: skip
    malloc_mmap_threshold_kb: int = Field(
        2048, ge=0,
        description="Blocks from this size [KiB] get their own mapping, returned on free (0: "
        "glibc's adaptive threshold, which lets freed images and meshes fragment the heaps). "
        "Images and their pyramids (0.4-1.5 MB at 752x480) stay below it: mapping and "
        "unmapping each one cost 4.5 s of system time in a 40 s `chimera vio` at 256 KiB.",
    )  # fmt: skip


class ChimeraConfig(Section):
    """Every stage's configuration, in data-flow order (what ``chimera config dump`` writes)."""

    vio: VioConfig = Field(default_factory=VioConfig, description=VioConfig.__doc__)
    mesher: MesherConfig = Field(default_factory=MesherConfig, description=MesherConfig.__doc__)
    loop_closure: LoopClosureConfig = Field(
        default_factory=LoopClosureConfig, description=LoopClosureConfig.__doc__
    )
    pgo: OnlinePgoConfig = Field(
        default_factory=OnlinePgoConfig, description=OnlinePgoConfig.__doc__
    )
    mapping: MappingConfig = Field(default_factory=MappingConfig, description=MappingConfig.__doc__)
    system: SystemConfig = Field(default_factory=SystemConfig, description=SystemConfig.__doc__)
    eval: EvalConfig = Field(default_factory=EvalConfig, description=EvalConfig.__doc__)


def load_config(path: str | Path | None) -> ChimeraConfig:
    """Defaults overridden by a YAML file; an unknown or bad key fails naming the key."""
    return load_section(ChimeraConfig, path)


def save_config(config: ChimeraConfig, path: str | Path) -> None:
    """Write ``config`` as commented YAML (atomically); it loads back to an equal config."""
    save_commented(config, path)
