"""Online pose graph of the keyframes: VIO odometry plus loop closures, optimized robustly.

Kimera-RPGO's role in the system: every keyframe adds a vertex and an odometry edge (the VIO's
relative motion since the previous keyframe); every detected loop adds a candidate edge; an
optimization runs PCM + GNC (:func:`chimera.pgo.robust_pgo`) over the whole graph, so a loop that
a later one contradicts can still be dropped. Keyframes added after the last optimization are
placed by chaining their odometry onto the last optimized keyframe, so ``poses()`` always holds
one corrected pose per keyframe.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
from pydantic import Field

from chimera.config import Section
from chimera.geometry import invert_pose
from chimera.io.g2o import PoseGraph, write_g2o
from chimera.lcd import LoopClosure
from chimera.pgo.robust import ROBUST_METHODS, RobustPgoConfig, robust_pgo

_ROT_TRANS_TO_G2O = np.array([3, 4, 5, 0, 1, 2])  # tangent (rotation, translation) -> g2o (t, r)


class OnlinePgoConfig(Section):
    """Robust PGO of the keyframe graph; odometry noise is per keyframe-to-keyframe edge."""

    method: str = Field(
        "pcm+gnc",
        pattern=f"^({'|'.join(ROBUST_METHODS).replace('+', '[+]')})$",
        description=f"Outlier rejection: one of {', '.join(ROBUST_METHODS)}.",
    )
    odometry_sigma_rot: float = Field(0.01, gt=0.0, description="Odometry rotation sigma [rad].")
    odometry_sigma_trans: float = Field(0.05, gt=0.0, description="Odometry translation sigma [m].")
    robust: RobustPgoConfig = Field(default_factory=RobustPgoConfig)


class OnlinePoseGraph:
    """Keyframes in id order (0, 1, 2, ...); thread-safe, so a viewer may read while it grows."""

    def __init__(self, config: OnlinePgoConfig | None = None):
        self.config = config or OnlinePgoConfig()
        c = self.config
        cov = np.diag([c.odometry_sigma_trans**2] * 3 + [c.odometry_sigma_rot**2] * 3)
        self._odom_info = np.linalg.inv(cov)  # g2o order (translation first)
        self._ids: list[int] = []
        self._stamps: list[float] = []
        self._vio: list[np.ndarray] = []
        self._loops: list[LoopClosure] = []
        self._optimized: dict[int, np.ndarray] = {}
        self._accepted: list[tuple[int, int]] = []
        self._lock = threading.Lock()
        self.optimizations = 0

    @property
    def num_loops(self) -> int:
        return len(self._loops)

    @property
    def accepted_loops(self) -> list[tuple[int, int]]:
        """(match_id, query_id) of the loops the last optimization kept."""
        return list(self._accepted)

    def add_keyframe(self, kf_id: int, stamp: float, T_world_body: np.ndarray) -> None:
        with self._lock:
            if self._ids and kf_id != self._ids[-1] + 1:
                raise ValueError(f"keyframe ids must be consecutive: {self._ids[-1]} then {kf_id}")
            self._ids.append(int(kf_id))
            self._stamps.append(float(stamp))
            self._vio.append(np.asarray(T_world_body, dtype=float).copy())

    def add_loop_closure(self, loop: LoopClosure) -> None:
        with self._lock:
            known = set(self._ids)
            if loop.query_id not in known or loop.match_id not in known:
                raise ValueError(f"loop {loop.match_id}-{loop.query_id} joins unknown keyframes")
            self._loops.append(loop)

    def optimize(self) -> dict[int, np.ndarray]:
        """Robust optimization of the graph so far; returns T_world_body per keyframe id."""
        with self._lock:
            graph = self._graph()
            n = len(self._ids)
        if n == 0:
            return {}
        res = robust_pgo(
            graph, self.config.method, self.config.robust,
            initial=(graph.rotations, graph.translations),
        )  # fmt: skip
        poses = np.tile(np.eye(4), (n, 1, 1))
        poses[:, :3, :3], poses[:, :3, 3] = res.rotations, res.translations
        with self._lock:
            self._optimized = {self._ids[k]: poses[k] for k in range(n)}
            self._accepted = [tuple(p) for p in res.pairs(graph, res.accepted)]  # type: ignore[misc]
            self.optimizations += 1
        return dict(self._optimized)

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps [s], T_world_body (N,4,4)) of every keyframe, corrected where optimized."""
        with self._lock:
            stamps = np.array(self._stamps)
            out = np.array(self._vio).reshape(-1, 4, 4).copy()
            last = max(self._optimized, default=None)
            for k, kf in enumerate(self._ids):
                if kf in self._optimized:
                    out[k] = self._optimized[kf]
                elif last is not None:  # newer than the last optimization: chain its odometry
                    i = self._ids.index(last)
                    out[k] = self._optimized[last] @ invert_pose(self._vio[i]) @ self._vio[k]
        return stamps, out

    def correction(self) -> np.ndarray:
        """World correction T_pgo_vio at the newest optimized keyframe (identity before any)."""
        with self._lock:
            last = max(self._optimized, default=None)
            if last is None:
                return np.eye(4)
            i = self._ids.index(last)
            return self._optimized[last] @ invert_pose(self._vio[i])

    def write_g2o(self, path: str | Path) -> None:
        """The graph (VIO odometry, every loop candidate) with the corrected vertex estimate."""
        _, poses = self.poses()
        with self._lock:
            graph = self._graph()
        n = min(graph.num_poses, len(poses))
        write_g2o(path, graph.with_estimate(poses[:n, :3, :3], poses[:n, :3, 3]))

    def _graph(self) -> PoseGraph:
        """The current graph; the vertex estimate is the VIO chain."""
        n = len(self._ids)
        vio = np.array(self._vio).reshape(-1, 4, 4)
        rel = [invert_pose(vio[k]) @ vio[k + 1] for k in range(n - 1)]
        rel += [lc.T_match_query for lc in self._loops]
        p = _ROT_TRANS_TO_G2O
        infos = [self._odom_info] * (n - 1)
        infos += [_information(lc.covariance)[np.ix_(p, p)] for lc in self._loops]
        rel_a = np.array(rel).reshape(-1, 4, 4)
        return PoseGraph(
            dim=3,
            vertex_ids=np.array(self._ids, dtype=np.int64),
            rotations=vio[:, :3, :3].copy(),
            translations=vio[:, :3, 3].copy(),
            edge_i=np.array(self._ids[:-1] + [lc.match_id for lc in self._loops], np.int64),
            edge_j=np.array(self._ids[1:] + [lc.query_id for lc in self._loops], np.int64),
            edge_R=rel_a[:, :3, :3].copy(),
            edge_t=rel_a[:, :3, 3].copy(),
            information=np.array(infos).reshape(-1, 6, 6),
        )


def _information(cov: np.ndarray) -> np.ndarray:
    """Inverse of a loop covariance, symmetrized; a singular one gets a tiny diagonal floor."""
    cov = 0.5 * (np.asarray(cov, dtype=float) + np.asarray(cov, dtype=float).T)
    return np.linalg.inv(cov + 1e-12 * np.eye(6))
