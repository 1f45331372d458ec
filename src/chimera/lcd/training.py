"""Offline training of the shipped ORB vocabulary on synthetic imagery.

Views are rendered straight from the synthetic scenes (no dataset on disk), along patrol
trajectories of seeds that no test or benchmark uses, in both scene types, and rectified as the
detector sees them. Run ``python -m chimera.lcd.training`` to rebuild
``chimera/lcd/data/orb_vocabulary.npz``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from chimera.lcd.vocabulary import DEFAULT_VOCABULARY, Vocabulary, orb_descriptors

TRAINING_SEEDS = (9001, 9002, 9003)


def render_training_views(
    scene_name: str, seed: int, duration: float = 60.0, every_s: float = 0.5
) -> list[np.ndarray]:
    """Rectified left images along one synthetic patrol, one every ``every_s`` seconds."""
    from chimera.datasets import EUROC_CAM0, EUROC_CAM1, make_scene, make_trajectory, render
    from chimera.vio.camera import StereoRig

    scene = make_scene(scene_name, seed)
    traj = make_trajectory(scene, duration, seed)
    rig = StereoRig.from_calibration(EUROC_CAM0, EUROC_CAM1)
    poses = traj.state(np.arange(0.0, duration, every_s)).poses
    images = []
    for T_world_body in poses:
        gray, _, _ = render(scene, EUROC_CAM0, T_world_body @ EUROC_CAM0.T_BS, noise_sigma=1.0)
        images.append(rig.rectify_left(gray))
    return images


def train_default(
    seeds: tuple[int, ...] = TRAINING_SEEDS, branching: int = 10, depth: int = 4
) -> Vocabulary:
    descriptors: list[np.ndarray] = []
    for scene_name in ("room", "warehouse"):
        for seed in seeds:
            descriptors += orb_descriptors(render_training_views(scene_name, seed))
    return Vocabulary.train(descriptors, branching=branching, depth=depth, seed=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output", type=Path, default=DEFAULT_VOCABULARY)
    parser.add_argument("--branching", type=int, default=10)
    parser.add_argument("--depth", type=int, default=4)
    args = parser.parse_args()
    t0 = time.perf_counter()
    voc = train_default(branching=args.branching, depth=args.depth)
    voc.save(args.output)
    print(f"{voc.num_words} words -> {args.output} in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
