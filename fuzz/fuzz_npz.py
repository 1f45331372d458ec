"""Fuzz target: gt_labeled_points.npz (chimera.io.gt_points.read_gt_points)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.io.gt_points import read_gt_points

if __name__ == "__main__":
    fuzz(read_gt_points, ".npz")
