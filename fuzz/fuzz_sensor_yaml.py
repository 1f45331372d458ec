"""Fuzz target: EuRoC sensor.yaml (chimera.io.sensor_yaml)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.io.sensor_yaml import read_camera_yaml

if __name__ == "__main__":
    fuzz(read_camera_yaml, ".yaml")
