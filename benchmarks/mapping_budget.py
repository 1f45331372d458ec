"""How the mapping budgets were chosen: blocks updated per frame (projective integration; rays
cast with ``raycast`` as the second argument) and blocks re-meshed per extraction, depth0 at
ground-truth poses, every 2nd frame, extraction every 4th. Usage::

    chimera synth /tmp/room1631 --scene room --seed 1631 --duration 2
    .venv/bin/python benchmarks/mapping_budget.py /tmp/room1631 [raycast]
"""

import sys

import numpy as np

from chimera.io.euroc import EurocDataset
from chimera.semantics.config import MappingConfig
from chimera.semantics.integrator import TsdfIntegrator
from chimera.semantics.marching_cubes import MeshExtractor
from chimera.system.depth import make_depth_source

ds = EurocDataset.open(sys.argv[1])
mode = sys.argv[2] if len(sys.argv) > 2 else "projective"
# measure without the budgets
cfg = MappingConfig(
    max_rays_per_frame=0, max_blocks_per_frame=0, mesh_max_blocks=0, integration=mode
)
src = make_depth_source(ds, "depth0", cfg)
gt = ds.ground_truth.trajectory()
integ = TsdfIntegrator(cfg, ds.labels.ids if ds.labels is not None else None)
ex = MeshExtractor(cfg.mesh_min_weight)
T_BS = ds.cam0.T_BS
rays, rem = [], []
for k in range(0, len(ds), 2):
    f = ds.frame(k)
    i = int(np.argmin(np.abs(gt.stamps - f.t)))
    df = src(f, True)
    st = integ.integrate(df.depth, gt.poses[i] @ T_BS, rays=df.rays, labels=df.labels)
    rays.append(st.rays + st.clearing_rays if mode == "raycast" else st.blocks_updated)
    if k % 4 == 0:
        ex.extract(integ.grid, integ.class_ids)
        rem.append(ex.remeshed)
    print(
        f"frame {k}: rays {st.rays} clearing {st.clearing_rays} blocks updated "
        f"{st.blocks_updated} voxels updated {st.voxels_updated} blocks {integ.grid.num_blocks}"
    )
work = "rays" if mode == "raycast" else "blocks updated"
print(
    f"{work} a frame: median {np.median(rays):.0f}, max {max(rays)}; blocks re-meshed an "
    "extraction "
    f"(after the first): median {np.median(rem[1:]):.0f}, max {max(rem[1:])}; "
    f"{integ.grid.num_blocks} blocks"
)
