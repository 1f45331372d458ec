"""How ``loop_closure.max_candidates`` was chosen: candidates above the score threshold per
query, verifications and loops found, with and without the top-k cap, in one run (a fresh room
patrol, seed 1641, half-size images, 45 s, a keyframe every 0.4 s). Usage::

    .venv/bin/python benchmarks/lcd_budget.py [--seed 1641] [--caps 1000000 30 10]
"""

from __future__ import annotations

import argparse

import numpy as np

from tables import print_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seed", type=int, default=1641)
    ap.add_argument("--caps", nargs="+", type=int, default=[1_000_000, 30, 10])
    args = ap.parse_args()

    from chimera.datasets import EUROC_CAM0, EUROC_CAM1, make_scene, make_trajectory, render
    from chimera.lcd import LoopClosureConfig, LoopClosureDetector
    from chimera.vio.camera import StereoRig

    cam0, cam1 = EUROC_CAM0.scaled(0.5), EUROC_CAM1.scaled(0.5)
    scene = make_scene("room", args.seed)
    traj = make_trajectory(scene, 45.0, args.seed)
    stamps = np.arange(1.0, 45.0, 0.4)
    rig = StereoRig.from_calibration(cam0, cam1)
    views = []
    for T in traj.state(stamps).poses:
        left, _, _ = render(scene, cam0, T @ cam0.T_BS, noise_sigma=1.0)
        right, _, _ = render(scene, cam1, T @ cam1.T_BS, noise_sigma=1.0)
        views.append((rig.rectify_left(left), rig.rectify_right(right)))
    rows = []
    reference: list[tuple[int, int]] | None = None
    for cap in args.caps:
        det = LoopClosureDetector(
            rig, config=LoopClosureConfig(orb_features=500, max_candidates=cap)
        )
        pairs = []
        for k, (left, right) in enumerate(views):
            lp = det.add_keyframe(k, float(stamps[k]), left, right)
            if lp is not None:
                pairs.append((lp.query_id, lp.match_id))
        reference = pairs if reference is None else reference
        st = det.stats
        rows.append({
            "max_candidates": str(cap), "loops": str(len(pairs)),
            "same loops as the first": str(pairs == reference),
            "candidates max": str(st.candidates_max), "verifications": str(st.verifications),
            "places": str(st.places),
        })  # fmt: skip
    print_table(f"Top-k cap of the loop-closure query (room seed {args.seed})", rows)


if __name__ == "__main__":
    main()
