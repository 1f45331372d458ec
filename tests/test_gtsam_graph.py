"""core.gtsam_graph: the one GTSAM factor graph of a pose graph (keys, gauge, round trip)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from chimera.pgo.synthetic import synthetic_pose_graph

gtsam_graph = pytest.importorskip("chimera.core.gtsam_graph")


@pytest.mark.parametrize("dim", [2, 3])
def test_keys_are_vertex_ids_and_each_chain_gets_a_prior(dim: int) -> None:
    graph, R, t = synthetic_pose_graph(30, dim=dim, rot_sigma=0.0, trans_sigma=0.0, seed=1)
    ids = np.r_[np.arange(100, 115), np.arange(200, 215)]  # two robots: two runs of ids
    graph = dataclasses.replace(
        graph, vertex_ids=ids, edge_i=ids[graph.edge_i], edge_j=ids[graph.edge_j]
    )
    edges = np.arange(graph.num_edges)
    fg, values, n_priors = gtsam_graph.build_factor_graph(graph, edges, R, t, 1e-4)
    assert n_priors == 2
    assert fg.size() == 2 + graph.num_edges
    assert sorted(int(k) for k in values.keys()) == ids.tolist()
    # noise-free measurements at the ground truth: zero error, and the arrays come back
    assert fg.error(values) == pytest.approx(0.0, abs=1e-18)
    R2, t2 = gtsam_graph.values_to_arrays(graph, values)
    np.testing.assert_allclose(R2, R, atol=1e-14)
    np.testing.assert_allclose(t2, t, atol=1e-14)
