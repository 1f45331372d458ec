"""Online keyframe pose graph: VIO odometry plus verified loop closures, optimized robustly.

Each keyframe adds a vertex and an odometry edge (the VIO relative motion since the previous
keyframe); each verified loop adds a candidate edge. :meth:`OnlinePoseGraph.optimize` runs the
robust back end (PCM + GNC by default) over the whole graph, starting from the last optimized
estimate extended with the new odometry, as Kimera-RPGO does after loop-closure batches.
Keyframes newer than the last optimization are corrected by the latest map-from-odometry
transform, so the PGO trajectory is defined at every keyframe at any time.

PCM is kept across optimizations: each one feeds it only the odometry and loops that arrived
since the last (a new loop is tested once against every earlier loop), so the pairwise tests
over a run total L(L-1)/2 for L loops instead of that much again at every optimization.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from chimera.core.geometry import invert_pose, make_pose
from chimera.core.pose_graph import PoseGraph, swap_tangent
from chimera.core.trajectory import Trajectory
from chimera.io.g2o import write_g2o
from chimera.pgo.config import OnlinePgoConfig
from chimera.pgo.pcm import Pcm
from chimera.pgo.robust import robust_pgo


@dataclass
class _Loop:
    match_id: int
    query_id: int
    T: np.ndarray
    information: np.ndarray  # (6, 6) g2o order


class OnlinePoseGraph:
    """Thread-safe: keyframes and loops may arrive while another thread optimizes."""

    def __init__(self, config: OnlinePgoConfig | None = None):
        self.config = config or OnlinePgoConfig()
        self._lock = threading.Lock()
        self._stamps: list[float] = []
        self._odom: list[np.ndarray] = []  # VIO poses T_world_body per keyframe
        self._loops: list[_Loop] = []
        self._optimized: np.ndarray | None = None  # (n_opt, 4, 4) from the last optimization
        self.accepted: list[tuple[int, int]] = []
        self.rejected: list[tuple[int, int]] = []
        self.optimizations = 0
        self.redundant_loops = 0
        self.pcm_pair_tests = 0  # loop pairs tested for consistency, over the whole run
        self._pcm: Pcm | None = None  # owned by the optimizing thread
        self._pcm_vertices = 0  # keyframes fed to it

    @property
    def num_keyframes(self) -> int:
        return len(self._odom)

    @property
    def num_loops(self) -> int:
        return len(self._loops)

    def add_keyframe(self, kf_id: int, stamp: float, T_world_body: np.ndarray) -> None:
        """Keyframe ids must be consecutive from 0: they are the graph's vertex ids."""
        with self._lock:
            if kf_id != len(self._odom):
                raise ValueError(f"keyframe {kf_id} out of order (expected {len(self._odom)})")
            self._stamps.append(float(stamp))
            self._odom.append(np.asarray(T_world_body, dtype=float).copy())

    def add_loop_closure(
        self, match_id: int, query_id: int, T_match_query: np.ndarray, covariance: np.ndarray
    ) -> bool:
        """A verified loop; ``covariance`` is (6, 6) in (rotation, translation) tangent order.

        Returns False (and keeps nothing) when a loop was kept fewer than ``min_loop_spacing``
        keyframes before this one.
        """
        c = self.config
        if self._loops and abs(query_id - self._loops[-1].query_id) < c.min_loop_spacing:
            self.redundant_loops += 1
            return False
        floor = np.r_[np.full(3, c.loop_min_sigma_r**2), np.full(3, c.loop_min_sigma_t**2)]
        cov = np.asarray(covariance, dtype=float) + np.diag(floor)
        info = swap_tangent(np.linalg.inv(cov))  # GTSAM order -> g2o order
        with self._lock:
            self._loops.append(_Loop(int(match_id), int(query_id), np.asarray(T_match_query), info))
        return True

    def graph(self) -> PoseGraph:
        """The current graph with the best estimate (optimized where available)."""
        with self._lock:
            odom = np.array(self._odom)
            loops = list(self._loops)
            est = self._estimate_locked()
        n = len(odom)
        rel = [invert_pose(odom[k]) @ odom[k + 1] for k in range(n - 1)]
        rel += [lp.T for lp in loops]
        c = self.config
        odo_info = np.diag(
            np.r_[np.full(3, c.odometry_sigma_t**-2), np.full(3, c.odometry_sigma_r**-2)]
        )
        info = [odo_info] * (n - 1) + [lp.information for lp in loops]
        edges_i = list(range(n - 1)) + [lp.match_id for lp in loops]
        edges_j = list(range(1, n)) + [lp.query_id for lp in loops]
        T_rel = np.array(rel).reshape(-1, 4, 4)
        return PoseGraph(
            dim=3,
            vertex_ids=np.arange(n, dtype=np.int64),
            rotations=est[:, :3, :3].copy(),
            translations=est[:, :3, 3].copy(),
            edge_i=np.array(edges_i, dtype=np.int64),
            edge_j=np.array(edges_j, dtype=np.int64),
            edge_R=T_rel[:, :3, :3].copy(),
            edge_t=T_rel[:, :3, 3].copy(),
            information=np.array(info).reshape(-1, 6, 6),
        )

    def optimize(self) -> None:
        """Robustly optimize the whole graph (call after new loops; safe from a worker thread)."""
        graph = self.graph()
        if graph.num_poses < 2:
            return
        pcm = self._update_pcm(graph) if self.config.robust in ("pcm", "pcm+gnc") else None
        result = robust_pgo(graph, self.config.robust, self.config.solver, pcm=pcm)
        poses = make_pose(result.rotations, result.translations)
        with self._lock:
            self._optimized = poses
            self.accepted = [(i, j) for i, j in result.pairs(graph, result.accepted)]
            self.rejected = [(i, j) for i, j in result.pairs(graph, result.rejected)]
            self.optimizations += 1

    def _update_pcm(self, graph: PoseGraph) -> Pcm:
        """Feed the PCM the keyframes and loops of ``graph`` it has not seen (edges: the n - 1
        odometry edges first, then the loops in arrival order, as :meth:`graph` builds them)."""
        if self._pcm is None:
            self._pcm = Pcm(3, self.config.solver.pcm)
            self._pcm.add_vertex(0)
            self._pcm_vertices = 1
        pcm, n = self._pcm, graph.num_poses
        for k in range(self._pcm_vertices - 1, n - 1):
            pcm.add_odometry(k, k + 1, graph.edge_R[k], graph.edge_t[k], graph.information[k])
        self._pcm_vertices = n
        new = slice(n - 1 + pcm.num_loops, graph.num_edges)
        before = pcm.num_loops
        pcm.add_loops(
            graph.edge_i[new], graph.edge_j[new], graph.edge_R[new], graph.edge_t[new],
            graph.information[new],
        )  # fmt: skip
        after = pcm.num_loops
        self.pcm_pair_tests += (after * (after - 1) - before * (before - 1)) // 2
        return pcm

    def _estimate_locked(self) -> np.ndarray:
        odom = np.array(self._odom).reshape(-1, 4, 4)
        if self._optimized is None:
            return odom
        n_opt = len(self._optimized)
        T_map_odom = self._optimized[-1] @ invert_pose(odom[n_opt - 1])
        return np.concatenate([self._optimized, T_map_odom @ odom[n_opt:]])

    def trajectory(self) -> Trajectory:
        """Corrected keyframe trajectory (VIO odometry until the first optimization)."""
        with self._lock:
            return Trajectory.from_poses(np.array(self._stamps), self._estimate_locked())

    def map_from_odometry(self) -> np.ndarray:
        """T_map_odom: applied to a VIO pose it gives the loop-corrected pose."""
        with self._lock:
            if self._optimized is None or not self._odom:
                return np.eye(4)
            n_opt = len(self._optimized)
            return self._optimized[-1] @ invert_pose(self._odom[n_opt - 1])

    def write_g2o(self, path: str) -> None:
        write_g2o(path, self.graph())
