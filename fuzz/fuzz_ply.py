"""Fuzz target: PLY meshes and clouds (chimera.io.ply.read_ply)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.io.ply import read_ply

if __name__ == "__main__":
    fuzz(read_ply, ".ply")
