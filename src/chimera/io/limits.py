"""Input limits, checked before anything is allocated: a hostile file costs one error line.

Defaults are generous for real data (a 10 000-pose g2o file is ~3 MB, a 30-minute EuRoC IMU
CSV ~4 MB, a 4K depth frame 8.3 Mpixel). Each can be raised for one process with an environment
variable ``CHIMERA_<NAME>`` (e.g. ``CHIMERA_MAX_TEXT_BYTES=1e9``); the README lists them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields

from chimera.errors import ConfigError


@dataclass(frozen=True)
class Limits:
    """Hard caps on what one input file may make a reader allocate."""

    #: Text inputs (g2o, TUM, CSV, YAML, ascii PLY): memory is ~15x the file size once parsed.
    max_text_bytes: int = 64 << 20
    #: One line of a text input; longer lines are refused (and never echoed whole).
    max_line_chars: int = 1 << 16
    #: Binary PLY files (meshes, point clouds).
    max_binary_bytes: int = 1 << 30
    #: Width x height of one image, from its PNG header (and of sensor.yaml's ``resolution``).
    max_image_pixels: int = 40_000_000
    #: Uncompressed bytes of one npz member (zip bombs), read from its header before decoding.
    max_npz_member_bytes: int = 512 << 20
    #: Elements (vertices, faces) one PLY header may declare.
    max_ply_elements: int = 100_000_000
    #: Characters of a name (label, element, property); longer ones are refused.
    max_name_chars: int = 255


#: Largest magnitude accepted for a coordinate, a measurement or an information entry: squares of
#: larger values overflow float64 sums (1e300 gives ATE = inf, NaN solver steps).
MAX_ABS_VALUE = 1e15


def _from_env() -> Limits:
    values: dict[str, int] = {}
    for f in fields(Limits):
        raw = os.environ.get(f"CHIMERA_{f.name.upper()}")
        if raw is None:
            continue
        try:
            value = int(float(raw))
        except ValueError:
            raise ConfigError(f"CHIMERA_{f.name.upper()}={raw!r}: not a number") from None
        if value <= 0:
            raise ConfigError(f"CHIMERA_{f.name.upper()}={raw!r}: must be positive")
        values[f.name] = value
    return Limits(**values)


LIMITS = _from_env()


def shorten(text: str, limit: int = 40) -> str:
    """``text`` cut to ``limit`` characters for an error message (a 200 MB token is not echoed)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"
