"""Offline training of the shipped ORB vocabulary on dead-leaves images, not on any test world.

A vocabulary trained on the generator that renders the evaluation sequences scores them
in-distribution. The training images here come from a different generator altogether:
the *dead-leaves* model (occluding shapes with power-law sizes, ``p(r) ~ r^-3``), the classical
model of natural-image statistics (scale invariance, occlusion edges, T-junctions), drawn in 2D
with OpenCV: discs, ellipses, rotated rectangles and polygons, smooth shading, then a random
perspective warp, blur, gain and sensor noise. It imports nothing from ``chimera.datasets``,
so no room, warehouse, semi-real render or real 7-Scenes frame is in the training data; its
seeds (:data:`TRAINING_SEEDS`) are also disjoint from every seed the tests, the benchmarks and
the README use (``tests/test_lcd_vocabulary.py`` checks both). Run
``python -m chimera.lcd.training`` to rebuild ``chimera/lcd/data/orb_vocabulary.npz``
byte for byte.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from chimera.lcd.vocabulary import DEFAULT_VOCABULARY, Vocabulary, orb_descriptors

#: One image per seed; far above any seed an evaluation uses (those are < 10 000).
TRAINING_SEEDS = range(70_000, 70_400)
IMAGE_SIZE = (480, 752)  # rows, columns: the EuRoC / synthetic camera's size


def dead_leaves_image(seed: int, size: tuple[int, int] = IMAGE_SIZE) -> np.ndarray:
    """One grayscale uint8 dead-leaves image, a pure function of ``seed``."""
    import cv2

    rng = np.random.default_rng(seed)
    h, w = size
    # drawn 25 % larger, then warped into the frame: the border shows no empty margin
    H, W = int(h * 1.25), int(w * 1.25)
    yy, xx = np.mgrid[0:H, 0:W] / max(H, W)
    img = np.full((H, W), rng.uniform(60, 190))
    img += rng.uniform(-40, 40) * xx + rng.uniform(-40, 40) * yy
    r_min, r_max = 3.0, rng.uniform(80, 200)
    n_shapes = int(rng.integers(6000, 9000))  # enough to cover the plane
    # inverse-CDF samples of p(r) ~ r^-3 on [r_min, r_max]
    u = rng.uniform(size=n_shapes)
    radii = 1.0 / np.sqrt(r_min**-2 - u * (r_min**-2 - r_max**-2))
    radii = np.sort(radii)[::-1]  # big leaves fall first, small ones land on top
    canvas = np.ascontiguousarray(img, dtype=np.float32)
    for r in radii:
        cx, cy = rng.uniform(-r, W + r), rng.uniform(-r, H + r)
        value = float(rng.uniform(0, 255))
        kind = rng.integers(4)
        if kind == 0:
            cv2.circle(canvas, (int(cx), int(cy)), max(int(r), 1), value, -1, cv2.LINE_AA)
        elif kind == 1:
            axes = (max(int(r), 1), max(int(r * rng.uniform(0.3, 1.0)), 1))
            angle = float(rng.uniform(0, 180))
            cv2.ellipse(canvas, (int(cx), int(cy)), axes, angle, 0, 360, value, -1, cv2.LINE_AA)
        else:
            n_vertices = 4 if kind == 2 else int(rng.integers(3, 7))
            if kind == 2:
                a = rng.uniform(0, np.pi)
                aspect = rng.uniform(0.3, 1.0)
                corners = np.array([[1, aspect], [-1, aspect], [-1, -aspect], [1, -aspect]])
                rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
                pts = corners @ rot.T * r
            else:
                ang = np.sort(rng.uniform(0, 2 * np.pi, n_vertices))
                rad = r * rng.uniform(0.5, 1.0, n_vertices)
                pts = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
            poly = np.rint(pts + np.array([cx, cy])).astype(np.int32).reshape(-1, 1, 2)
            cv2.fillPoly(canvas, [poly], value, cv2.LINE_AA)
    # smooth shading over the whole picture (lighting), then a view of it at an oblique angle
    coarse = rng.uniform(0.6, 1.4, (4, 6)).astype(np.float32)
    shade = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_LINEAR)
    canvas *= shade
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
    src = corners + np.array([(W - w) / 2, (H - h) / 2])
    dst = corners + rng.uniform(-0.12, 0.12, (4, 2)) * [w, h]
    M = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
    view = cv2.warpPerspective(
        canvas, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
    )
    sigma = rng.uniform(0.3, 1.5)
    view = cv2.GaussianBlur(view, (0, 0), sigma)
    view = view * rng.uniform(0.6, 1.3) + rng.normal(0, rng.uniform(1.0, 4.0), view.shape)
    return np.clip(np.rint(view), 0, 255).astype(np.uint8)


def train_default(seeds: range = TRAINING_SEEDS, branching: int = 10, depth: int = 4) -> Vocabulary:
    """The shipped vocabulary: ORB descriptors of one dead-leaves image per seed."""
    descriptors = orb_descriptors([dead_leaves_image(s) for s in seeds])
    return Vocabulary.train(descriptors, branching=branching, depth=depth, seed=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
