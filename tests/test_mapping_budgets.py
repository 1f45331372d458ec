"""The mapping stage's budgets, on work counted: rays cast per frame, blocks re-meshed per
periodic extraction; the final extraction still gives the full mesh."""

from __future__ import annotations

import numpy as np

from chimera.semantics import MappingConfig, MeshExtractor, TsdfIntegrator, extract_mesh
from semantics_scenes import camera_rays, look_at, render_box_inside

RAYS = camera_rays().astype(np.float32)
LO, HI = np.array([-2.0, -1.5, 0.0]), np.array([2.0, 1.5, 2.5])
CENTER = np.array([0.0, 0.0, 1.2])


def _poses(n: int = 8) -> list[np.ndarray]:
    return [
        look_at(CENTER, CENTER + np.array([np.cos(a), np.sin(a), -0.2]))
        for a in np.linspace(0, 2 * np.pi, n, endpoint=False)
    ]


def test_rays_per_frame_stay_within_the_budget_and_the_surface_comes_first() -> None:
    T = _poses()[0]
    depth = render_box_inside(T, LO, HI, RAYS)[0]
    free = TsdfIntegrator(
        MappingConfig(voxel_size=0.05, block_size=8, integration="raycast")
    ).integrate(depth, T, rays=RAYS)
    total = free.rays + free.clearing_rays
    assert free.rays_thinned == 0 and total > 2000
    budget = total // 3
    cfg = MappingConfig(
        voxel_size=0.05, block_size=8, max_rays_per_frame=budget, integration="raycast"
    )
    st = TsdfIntegrator(cfg).integrate(depth, T, rays=RAYS)
    assert st.rays + st.clearing_rays <= budget
    assert st.rays_thinned == total - st.rays - st.clearing_rays
    assert st.rays == min(free.rays, budget)  # surface bundles are kept before clearing rays


def test_periodic_extraction_keeps_its_block_budget_and_the_final_mesh_is_whole() -> None:
    integ = TsdfIntegrator(MappingConfig(voxel_size=0.05, block_size=8))
    budget = 20
    extractor = MeshExtractor(max_blocks=budget)
    for T in _poses():
        integ.integrate(render_box_inside(T, LO, HI, RAYS)[0], T, rays=RAYS)
        extractor.extract(integ.grid, integ.class_ids)
        assert extractor.remeshed <= budget
    assert extractor.deferred > 0  # the views changed more blocks than the budget allowed
    # no new data: the waiting blocks drain at the budget's pace, oldest first
    waiting = extractor.deferred
    extractor.extract(integ.grid, integ.class_ids)
    assert extractor.remeshed == min(budget, waiting)
    assert extractor.deferred == max(waiting - budget, 0)
    final = extractor.extract(integ.grid, integ.class_ids, complete=True)
    assert extractor.deferred == 0
    full = extract_mesh(integ.grid, integ.class_ids)
    assert len(full.faces) > 1000 and len(final.faces) == len(full.faces)
    oi, of = np.lexsort(final.vertices.T), np.lexsort(full.vertices.T)
    np.testing.assert_allclose(final.vertices[oi], full.vertices[of], atol=1e-9)
