"""Small inputs for the ``chimera batch`` tests: pose graphs, a tiny sequence, suite files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from chimera.io import write_g2o
from chimera.pgo.synthetic import synthetic_pose_graph

# the vio grid of the tests: both keys change the trajectory
VIO_GRID = {"vio.frontend.max_features": [40, 300], "vio.backend.lag_keyframes": [3, 15]}


def pose_graphs(root: Path, n: int = 2) -> list[Path]:
    """``n`` noisy 3D sphere graphs of 60 poses (seeds 11, 12, ...)."""
    root.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(n):
        graph, _, _ = synthetic_pose_graph(60, dim=3, rot_sigma=0.05, trans_sigma=0.1, seed=11 + k)
        paths.append(root / f"sphere{k}.g2o")
        write_g2o(paths[-1], graph)
    return paths


def tiny_sequence(root: Path) -> Path:
    """A 3 s synthetic room at 0.3 image scale (~13 s to render under load)."""
    from chimera.datasets import generate

    return generate(root, scene="room", duration=3.0, seed=21, scale=0.3).path


def write_suite(path: Path, **suite: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(suite, sort_keys=False))
    return path


def results(out: Path) -> dict[str, dict[str, Any]]:
    """Every job's result.json under ``out/jobs``, by job id."""
    return {
        p.parent.name: json.loads(p.read_text()) for p in sorted(out.glob("jobs/*/result.json"))
    }
