"""Types and maths every stage shares: SE(3)/SO(3) helpers, the pose graph, trajectories.

``io/`` reads and writes these types; stages compute with them. The GTSAM factor graph of a
pose graph is in :mod:`chimera.core.gtsam_graph`, which is not imported here (it imports GTSAM).
Public names load on first use (:mod:`chimera.core.lazy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.core.geometry import (
        adjoint,
        invert_pose,
        make_pose,
        matrix_to_quat_wxyz,
        project_to_so,
        quat_wxyz_to_matrix,
        rotation_angle,
        se3_exp,
        se_log,
        skew,
        so3_exp,
        so3_left_jacobian,
        so3_log,
    )
    from chimera.core.pose_graph import G2O_TO_GTSAM_3D, PoseGraph, swap_tangent
    from chimera.core.trajectory import Trajectory, TrajectoryRecorder

_GEOMETRY = (
    "adjoint invert_pose make_pose matrix_to_quat_wxyz project_to_so quat_wxyz_to_matrix "
    "rotation_angle se3_exp se_log skew so3_exp so3_left_jacobian so3_log"
).split()
_EXPORTS = {
    **dict.fromkeys(_GEOMETRY, "chimera.core.geometry"),
    **dict.fromkeys(["G2O_TO_GTSAM_3D", "PoseGraph", "swap_tangent"], "chimera.core.pose_graph"),
    **dict.fromkeys(["Trajectory", "TrajectoryRecorder"], "chimera.core.trajectory"),
}

__all__ = [
    "G2O_TO_GTSAM_3D",
    "PoseGraph",
    "Trajectory",
    "TrajectoryRecorder",
    "adjoint",
    "invert_pose",
    "make_pose",
    "matrix_to_quat_wxyz",
    "project_to_so",
    "quat_wxyz_to_matrix",
    "rotation_angle",
    "se3_exp",
    "se_log",
    "skew",
    "so3_exp",
    "so3_left_jacobian",
    "so3_log",
    "swap_tangent",
]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
