"""Fuzz target: depth/label/camera PNG frames (chimera.io.euroc image loaders)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.io.euroc import load_depth_image, load_gray_image


def read_png(path):
    """A 4x3 frame as the dataset would load it: grey, then as 16-bit depth."""
    load_gray_image(path, (4, 3))
    load_depth_image(path, (4, 3))


if __name__ == "__main__":
    fuzz(read_png, ".png")
