"""Fuzz target: TUM trajectories (chimera.io.tum.read_tum)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.io.tum import read_tum

if __name__ == "__main__":
    fuzz(read_tum, ".tum")
