"""The full system (``chimera run``): VIO → mesher → loop closures + robust PGO → metric-semantic
map, sequential or threaded, writing a timestamped run folder with metrics and a report."""

from chimera.pipeline.config import SystemConfig, default_config, load_config, save_config
from chimera.pipeline.run import RunResult, run_pipeline
from chimera.pipeline.run_folder import create_run_folder
from chimera.pipeline.stages import KeyframePacket
from chimera.pipeline.system import SlamSystem
from chimera.pipeline.threads import StageThreads

__all__ = [
    "KeyframePacket",
    "RunResult",
    "SlamSystem",
    "StageThreads",
    "SystemConfig",
    "create_run_folder",
    "default_config",
    "load_config",
    "run_pipeline",
    "save_config",
]
