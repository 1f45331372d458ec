"""File formats with strict validation: EuRoC ASL datasets, TUM trajectories, g2o pose graphs, PLY."""

from chimera.io.trajectory import Trajectory
from chimera.io.tum import read_tum, write_tum

__all__ = ["Trajectory", "read_tum", "write_tum"]
