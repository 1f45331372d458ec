"""The full system (``chimera run``): VIO → mesher → loop closures + robust PGO → metric-semantic
map, sequential or threaded, writing a run folder with metrics and a report; the same runner
serves ``chimera vio`` and ``chimera map`` with stages switched off.

Names load on first use (PEP 562), so ``import chimera.system.config`` stays free of GTSAM,
OpenCV and numba.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.system.config import ChimeraConfig, SystemConfig, load_config, save_config
    from chimera.system.depth import DepthSource, make_depth_source
    from chimera.system.run_folder import create_run_folder
    from chimera.system.runner import Progress, ProgressCallback, RunResult, run_system
    from chimera.system.stages import KeyframePacket, PoseSourceStage
    from chimera.system.system import SlamSystem
    from chimera.system.threads import StageThreads

_WHERE = {
    "ChimeraConfig": "config",
    "SystemConfig": "config",
    "load_config": "config",
    "save_config": "config",
    "DepthSource": "depth",
    "make_depth_source": "depth",
    "create_run_folder": "run_folder",
    "Progress": "runner",
    "ProgressCallback": "runner",
    "RunResult": "runner",
    "run_system": "runner",
    "KeyframePacket": "stages",
    "PoseSourceStage": "stages",
    "SlamSystem": "system",
    "StageThreads": "threads",
}

__all__ = [
    "ChimeraConfig",
    "DepthSource",
    "KeyframePacket",
    "PoseSourceStage",
    "Progress",
    "ProgressCallback",
    "RunResult",
    "SlamSystem",
    "StageThreads",
    "SystemConfig",
    "create_run_folder",
    "load_config",
    "make_depth_source",
    "run_system",
    "save_config",
]

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
