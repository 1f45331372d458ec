"""Fuzz target: configuration files (chimera.system.config.load_config).

Only the YAML and validation layers are instrumented: instrumenting the numba-compiled solver
modules that the root configuration imports would break their compilation.
"""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera.config", "chimera.io"]):
    import chimera.config  # noqa: F401

from chimera.system.config import load_config

if __name__ == "__main__":
    fuzz(load_config, ".yaml")
