"""How ``loop_closure.max_candidates`` was chosen: candidates above the score threshold per
query, verifications and loops found, with and without the top-k cap, in one run (a fresh room
patrol, seed 1641, half-size images, 45 s, a keyframe every 0.4 s); and how
``system.loop_closure_every_keyframes`` was: querying every n-th keyframe, the detector's thread
CPU per keyframe of the sequence, loops found, wrong ones (off the true relative pose by more
than 0.3 m or 5 degrees) and the seconds of the sequence with a loop (``--every``). Usage::

    .venv/bin/python benchmarks/lcd_budget.py [--seed 1641] [--caps 1000000 30 10]
        [--every 1 2 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tables import print_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seed", type=int, default=1641)
    ap.add_argument("--caps", nargs="+", type=int, default=[1_000_000, 30, 10])
    ap.add_argument("--every", nargs="+", type=int, default=[1, 2, 3])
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
    body = traj.state(stamps).poses
    for T in body:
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
    print_table(
        f"Querying every n-th keyframe (room seed {args.seed}, default budgets)",
        [every_row(rig, views, stamps, body, n) for n in args.every],
    )


def every_row(rig, views, stamps: np.ndarray, body: np.ndarray, every: int) -> dict[str, str]:
    """One detector fed every ``every``-th keyframe: its CPU, loops, wrong loops, coverage."""
    from chimera.core.geometry import invert_pose, rotation_angle
    from chimera.lcd import LoopClosureConfig, LoopClosureDetector

    det = LoopClosureDetector(rig, config=LoopClosureConfig(orb_features=500))
    loops = []
    c0 = time.thread_time()
    for k in range(0, len(views), every):
        lp = det.add_keyframe(k, float(stamps[k]), *views[k])
        if lp is not None:
            loops.append(lp)
    cpu = time.thread_time() - c0
    wrong = 0
    for lp in loops:
        T = invert_pose(body[lp.match_id]) @ body[lp.query_id]
        dt = np.linalg.norm(T[:3, 3] - lp.T_match_query[:3, 3])
        dr = np.degrees(rotation_angle(T[:3, :3].T @ lp.T_match_query[:3, :3]))
        wrong += not (dt < 0.3 and dr < 5.0)
    seconds = {int(lp.query_stamp) for lp in loops}
    return {
        "every n-th keyframe": str(every), "loops": str(len(loops)), "wrong": str(wrong),
        "seconds with a loop": str(len(seconds)), "verifications": str(det.stats.verifications),
        "CPU ms per keyframe": f"{1e3 * cpu / len(views):.1f}",
    }  # fmt: skip


if __name__ == "__main__":
    main()
