"""Region check of a frame's labels against the map, and the label band in front of a surface."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.semantics import MappingConfig, TsdfIntegrator
from chimera.semantics.label_fusion import (
    class_index_table,
    label_bands,
    label_components,
    region_weights,
)
from semantics_scenes import camera_rays, look_at, render_plane

RAYS = camera_rays().astype(np.float32)
IDS = np.array([0, 1, 2, 3])


def test_label_components_are_4_connected_regions_of_one_label() -> None:
    lab = np.zeros((6, 8), np.uint8)
    lab[:, :3] = 1  # region A
    lab[:, 5:] = 1  # region B: same label, not connected to A
    lab[:2, 3:5] = 2  # region C
    lab[4:, 3:5] = 0  # void: no region
    comp, n = label_components(lab, class_index_table(IDS), 1)
    comp = comp.reshape(lab.shape)
    assert n == 3  # A, B, C (rows 2-5 of columns 3-4 are void)
    assert comp[0, 0] == comp[5, 2] and comp[0, 0] != comp[0, 7]
    assert comp[0, 3] == comp[1, 4] and comp[0, 3] not in (comp[0, 0], comp[0, 7])
    assert np.all(comp[4:, 3:5] == -1)
    # strided: every second sample
    comp2, n2 = label_components(lab, class_index_table(IDS), 2)
    assert comp2.shape == (3 * 4,) and n2 == 3


def test_region_weights_ramp_with_agreement_once_enough_is_known() -> None:
    size = np.array([100.0, 100.0, 100.0, 100.0, 100.0])
    known = np.array([80.0, 80.0, 80.0, 10.0, 0.0])
    agree = np.array([0.0, 20.0, 80.0, 0.0, 0.0])
    w = region_weights(size, known, agree, min_known=25, low=0.1, high=0.4)
    # 0 % agreement -> 0; 25 % -> (0.25 - 0.1) / 0.3 = 0.5; all -> 1; too little known -> 1
    np.testing.assert_allclose(w, [0.0, 0.5, 1.0, 1.0, 1.0])


def test_label_bands_widen_with_incidence() -> None:
    """A floor seen from 2 m: the band is surface_band / cos(incidence), capped."""
    eye = np.array([0.0, -2.0, 1.0])
    T = look_at(eye, np.array([0.0, 0.0, 0.0]), up=np.array([0, 0, 1.0]))
    depth = render_plane(T, np.zeros(3), np.array([0, 0, 1.0]), RAYS).astype(np.float32)
    bands = label_bands(depth, RAYS, 1, 0.05, 0.15, 0.2).reshape(depth.shape)
    # independent incidence of the centre pixel's ray: angle to the floor's normal
    v, u = 60, 80
    ray = T[:3, :3] @ RAYS[v, u].astype(float)
    cos = abs(ray[2]) / np.linalg.norm(ray)
    assert bands[v, u] == pytest.approx(min(0.05 / cos, 0.15), rel=0.02)
    # head-on: the surface band itself
    T2 = look_at(np.array([0.0, 0.0, 2.0]), np.zeros(3), up=np.array([0, 1.0, 0]))
    d2 = render_plane(T2, np.zeros(3), np.array([0, 0, 1.0]), RAYS).astype(np.float32)
    b2 = label_bands(d2, RAYS, 1, 0.05, 0.15, 0.2).reshape(d2.shape)
    assert b2[60, 80] == pytest.approx(0.05, rel=1e-3)


def _floor(cfg: MappingConfig, views) -> TsdfIntegrator:
    integ = TsdfIntegrator(cfg, IDS)
    for eye, labels_fn in views:
        T = look_at(np.asarray(eye, float), np.zeros(3), up=np.array([0, 1.0, 0]))
        depth = render_plane(T, np.zeros(3), np.array([0, 0, 1.0]), RAYS)
        integ.integrate(depth, T, rays=RAYS, labels=labels_fn(depth))
    return integ


def _centre_posterior(integ: TsdfIntegrator) -> np.ndarray:
    """Mean posterior of the labelled voxels within 0.3 m of the origin (seen by every view)."""
    g = integ.grid
    n = g.num_blocks
    c = np.concatenate([g.voxel_centers(s) for s in range(n)])
    sel = (g.label_count[:n].ravel() > 0) & (np.abs(c).max(axis=1) < 0.3)
    return g.label_prob[:n].reshape(-1, g.num_classes)[sel].mean(axis=0)


def test_a_whole_region_confusion_is_rejected_where_the_map_knows_better() -> None:
    """Four views of a floor read as class 1, then one frame reading all of it as class 2 (a
    segmenter's whole-region confusion): the region check keeps the map's belief."""
    eyes = [(0.8 * np.cos(a), 0.8 * np.sin(a), 2.0) for a in np.linspace(0, 2 * np.pi, 5, False)]

    def const(c):
        return lambda d: np.full(d.shape, c, np.uint8)

    views = [(e, const(1)) for e in eyes[:4]] + [(eyes[4], const(2))]
    on = _centre_posterior(_floor(MappingConfig(voxel_size=0.05), views))
    off = _centre_posterior(_floor(MappingConfig(voxel_size=0.05, label_region_check=False), views))
    assert on.argmax() == 0 and off.argmax() == 0
    # the confused frame adds no evidence for class 2 (it stays at class 3's level) with the
    # check, and a view's worth without it
    assert on[1] == pytest.approx(on[2], rel=1e-4)
    assert off[1] > 1.2 * off[2] and off[0] < on[0]
    # a frame labelling unseen floor is never judged: the first view is fused at full weight
    first = _centre_posterior(_floor(MappingConfig(voxel_size=0.05), [(eyes[0], const(2))]))
    first_off = _centre_posterior(
        _floor(MappingConfig(voxel_size=0.05, label_region_check=False), [(eyes[0], const(2))])
    )
    np.testing.assert_allclose(first, first_off)


def test_no_label_lands_in_front_of_a_surface_beyond_its_band() -> None:
    """Head-on floor: voxels more than label_surface_band_voxels in front get no label (a wall's
    label stays off the outline of an object standing in front of it), behind it they do."""
    cfg = MappingConfig(voxel_size=0.05)
    integ = _floor(cfg, [((0.0, 0.0, 2.0), lambda d: np.full(d.shape, 1, np.uint8))])
    g = integ.grid
    n = g.num_blocks
    z = np.concatenate([g.voxel_centers(s) for s in range(n)])[:, 2]
    count = g.label_count[:n].ravel()
    weight = g.weight[:n].ravel()
    vs = cfg.voxel_size
    front = cfg.label_surface_band_voxels * vs
    in_front = (weight > 0) & (z > front + 0.5 * vs) & (z < cfg.truncation - 0.5 * vs)
    behind = (weight > 0) & (z < -0.5 * vs) & (z > -cfg.truncation + 0.5 * vs)
    assert in_front.sum() > 100 and behind.sum() > 100
    assert np.all(count[in_front] == 0)
    assert np.mean(count[behind] > 0) > 0.95
