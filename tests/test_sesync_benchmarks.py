"""SE-Sync on the public benchmark graphs: the published optima, certified (skipped when absent).

Reference optima: the authors' C++ SE-Sync run on this machine (shared/design/sesync.md). Our
rotations are the files' quaternions normalized (the reference uses them unnormalized), which moves
F in the 6th-7th digit; the targets are 5 significant digits.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from chimera.io import read_g2o
from chimera.pgo import solve

PUBLISHED = {
    "sphere2500": 1687.005678,
    "torus3D": 24227.04155,
    "parking-garage": 1.262485535,
    "cubicle": 717.1340433,
    "intel": 52.34822759,
    "CSAIL": 31.70371599,
    "manhattan": 6431.39139,
    "city10000": 638.6246219,
}
SLOW = {"ais2klinik", "cubicle", "city10000"}  # 2-7 s each; the rest take < 1.5 s
ALL = [
    "sphere2500", "torus3D", "parking-garage", "cubicle", "intel", "CSAIL", "manhattan",
    "city10000", "MIT", "kitti_00", "kitti_02", "kitti_05", "ais2klinik", "smallGrid3D",
    "tinyGrid3D", "sphere_bignoise_vertex3",
]  # fmt: skip


def _params() -> list:
    return [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in ALL]


@pytest.mark.parametrize("name", _params())
def test_sesync_certifies_benchmark(shared_data: Callable[..., Path], name: str) -> None:
    graph = read_g2o(shared_data("se-sync", f"{name}.g2o"))
    result = solve(graph)
    assert result.certified, f"{name}: lambda_min {result.lambda_min}"
    assert result.suboptimality_bound <= 1e-5 * result.objective
    if name in PUBLISHED:
        assert f"{result.objective:.5g}" == f"{PUBLISHED[name]:.5g}"


@pytest.mark.slow
def test_sesync_reaches_torus_optimum_where_lm_from_odometry_stops(
    shared_data: Callable[..., Path],
) -> None:
    graph = read_g2o(shared_data("se-sync", "torus3D.g2o"))
    se = solve(graph)
    lm = solve(graph, solver="gtsam-lm", init="odometry")
    assert se.certified
    assert lm.objective > 2.0 * se.objective  # measured: ~57954 vs 24227
    assert not lm.certified
