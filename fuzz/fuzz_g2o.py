"""Fuzz target: g2o pose graphs (chimera.io.g2o.read_g2o)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.io.g2o import read_g2o

if __name__ == "__main__":
    fuzz(read_g2o, ".g2o")
