"""The full system (``chimera run``): VIO → mesher → loop closures + robust PGO → metric-semantic
map, sequential or threaded, writing a timestamped run folder with metrics and a report."""

from chimera.system.config import ChimeraConfig, SystemConfig, load_config, save_config
from chimera.system.run import RunResult, run_pipeline
from chimera.system.run_folder import create_run_folder
from chimera.system.stages import KeyframePacket
from chimera.system.system import SlamSystem
from chimera.system.threads import StageThreads

__all__ = [
    "ChimeraConfig",
    "KeyframePacket",
    "RunResult",
    "SlamSystem",
    "StageThreads",
    "SystemConfig",
    "create_run_folder",
    "load_config",
    "run_pipeline",
    "save_config",
]
