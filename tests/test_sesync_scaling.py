"""SE-Sync under any scaling of the information matrices (issue 13, item 4).

Scaling every information matrix by c scales the objective by exactly c and changes neither the
optimum nor what the certificate can prove; before the tolerances were made relative to the
data's weight scale, tinyGrid3D x 1e-4 stopped after 0 iterations at F = 0.00287 (optimum
0.00185) and was reported "certified" with a bound larger than F.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from chimera.io import read_g2o
from chimera.pgo import solve
from chimera.pgo.sesync.certificate import Certificate

SCALES = (1e-6, 1e-4, 1e-2, 1e2, 1e4, 1e6)


def _relative_poses(rotations: np.ndarray, translations: np.ndarray):
    """Poses in the frame of vertex 0 (the solution is unique only up to a global gauge)."""
    R0, t0 = rotations[0], translations[0]
    return np.einsum("ji,njk->nik", R0, rotations), (translations - t0) @ R0


@pytest.fixture(scope="module")
def tiny(shared_data: Callable[..., Path]) -> Path:
    return shared_data("se-sync", "tinyGrid3D.g2o")


@pytest.fixture(scope="module")
def reference(tiny: Path):
    return solve(read_g2o(tiny))


@pytest.mark.parametrize("scale", SCALES)
def test_scaled_information_gives_the_same_certified_optimum(tiny, reference, scale) -> None:
    graph = read_g2o(tiny)
    graph.information = graph.information * scale
    result = solve(graph)
    assert result.certified
    assert result.objective == pytest.approx(scale * reference.objective, rel=1e-9)
    assert result.suboptimality_bound <= 1e-6 * result.objective
    R, t = _relative_poses(result.rotations, result.translations)
    R_ref, t_ref = _relative_poses(reference.rotations, reference.translations)
    np.testing.assert_allclose(R, R_ref, atol=1e-9)
    np.testing.assert_allclose(t, t_ref, atol=1e-9)
    assert result.iterations == reference.iterations


def test_reference_matches_an_independent_solver(tiny, reference) -> None:
    # GTSAM's Levenberg-Marquardt from the same chordal start reaches the same minimum; no
    # estimate can beat the certified lower bound
    lm = solve(read_g2o(tiny), solver="gtsam-lm")
    assert lm.objective == pytest.approx(reference.objective, rel=1e-4)  # LM stops earlier
    assert lm.objective >= reference.lower_bound
    assert reference.certified and reference.iterations > 0


def test_a_bound_larger_than_its_slack_does_not_certify() -> None:
    cert = Certificate(
        lambda_blocks=np.zeros((3, 3, 3)), lambda_min=-1e-4, certified=True, direction=None,
        dual_value=1.0, eta=1e-3, n=3, d=3,
    )  # fmt: skip
    assert cert.proves(1.0 + 9 * 1e-4)  # within n d |lambda_min|
    assert not cert.proves(1.0 + 9 * 1e-3 + 1e-3)  # rounding lost more than the test allows
    assert not Certificate(**{**cert.__dict__, "certified": False}).proves(1.0)
