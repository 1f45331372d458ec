"""Fuzz target: configuration files (chimera.system.config.load_config)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.system.config import load_config

if __name__ == "__main__":
    fuzz(load_config, ".yaml")
