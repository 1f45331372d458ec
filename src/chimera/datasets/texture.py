"""Procedural, non-repeating surface textures evaluated per pixel inside the ray caster.

Feature trackers and bag-of-words place recognition run on the synthetic images, so every patch
of every surface must look different and carry many corners at any distance. A texture here is a
stack of hashed layers in the surface's own metric (u, v) coordinates:

* low-frequency value noise (brightness variation over metres),
* several layers of random rectangles and discs, one shape per grid cell, at scales from metres
  down to centimetres, each layer rotated and shifted per surface,
* a fine value-noise grain for close-up views.

Nothing is stored: a hit point's value is a pure function of (surface seed, u, v). Each layer is
band-limited by the pixel footprint ``fw`` (metres covered by one pixel at the hit): shape edges
are smoothed over one footprint and layers finer than a few pixels fade into their mean effect,
which is the prefiltering (like a mip-map) that keeps distant surfaces free of aliasing. Layers
fade between 1 and 3 pixels per cell: a quarter-size render then matches a box-filtered
full-size one with about half the error of point sampling.

Note: numba caches the render kernel keyed on ``renderer.py`` only; after editing this module
delete ``src/chimera/datasets/__pycache__/*.nb[ic]`` or the old texture code keeps running.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

N_LAYERS = 4
# Per layer: cell size [m], cos, sin of its rotation, u and v offsets (in cells).
LAYER_FIELDS = 5
# Per surface: gain (albedo x shading), contrast.
SURFACE_FIELDS = 2
# Mean coverage of one shape layer (measured by Monte Carlo over 4M points): a layer too fine to
# resolve is replaced by its average effect, so brightness does not change with distance.
LAYER_COVERAGE = 0.157

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_CELL_OFFSET = 1 << 24  # keeps hashed cell indices non-negative
_INV53 = 1.0 / 9007199254740992.0
_LOW16 = np.uint64(0xFFFF)


@njit(cache=True, inline="always")
def mix64(x: np.uint64) -> np.uint64:
    """SplitMix64 finalizer: a fast, well-distributed 64-bit integer hash."""
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    return x ^ (x >> _S31)


@njit(cache=True, inline="always")
def noise_key(seed: np.uint64) -> np.uint64:
    """Per-frame key of :func:`pixel_noise` from the frame's noise seed."""
    return mix64(seed ^ _GOLDEN)


@njit(cache=True, inline="always")
def pixel_noise(key: np.uint64, index: int, sigma: float) -> float:
    """``sigma`` x hashed zero-mean, unit-variance noise (Irwin-Hall of four 16-bit uniforms) of
    pixel ``index``: a pure function of (key, pixel), so frames are reproducible."""
    x = mix64(key + np.uint64(index) * _GOLDEN)
    u = (
        float(x & _LOW16)
        + float((x >> np.uint64(16)) & _LOW16)
        + float((x >> np.uint64(32)) & _LOW16)
        + float(x >> np.uint64(48))
    )
    return sigma * (u / 65536.0 - 2.0) * 1.7320508075688772


@njit(cache=True, inline="always")
def hash_cell(seed: np.uint64, i: np.int64, j: np.int64) -> np.uint64:
    return mix64(
        seed ^ (np.uint64(i + _CELL_OFFSET) * _GOLDEN) ^ (np.uint64(j + _CELL_OFFSET) * _M2)
    )


@njit(cache=True, inline="always")
def unit(h: np.uint64) -> float:
    """Hash → float in [0, 1)."""
    return float(h >> _S11) * _INV53


@njit(cache=True, inline="always")
def value_noise(seed: np.uint64, x: float, y: float) -> float:
    """Smoothly interpolated lattice noise in [0, 1] (lattice spacing 1)."""
    fx = math.floor(x)
    fy = math.floor(y)
    i = np.int64(fx)
    j = np.int64(fy)
    tx = x - fx
    ty = y - fy
    sx = tx * tx * (3.0 - 2.0 * tx)
    sy = ty * ty * (3.0 - 2.0 * ty)
    a = unit(hash_cell(seed, i, j))
    b = unit(hash_cell(seed, i + 1, j))
    c = unit(hash_cell(seed, i, j + 1))
    d = unit(hash_cell(seed, i + 1, j + 1))
    top = a + (b - a) * sx
    bottom = c + (d - c) * sx
    return top + (bottom - top) * sy


@njit(cache=True, inline="always")
def _shape_layer(
    seed: np.uint64, x: float, y: float, scale: float, fw: float, val: float, fade: float
) -> float:
    """Blend the one shape of cell floor(x, y) (cell units) over ``val``, edge-smoothed by fw."""
    fx = math.floor(x)
    fy = math.floor(y)
    h = hash_cell(seed, np.int64(fx), np.int64(fy))
    kind = unit(h)
    if kind < 0.2:  # empty cell: the layers below show through
        return val
    h = mix64(h + _GOLDEN)
    cx = 0.2 + 0.6 * unit(h)
    h = mix64(h + _GOLDEN)
    cy = 0.2 + 0.6 * unit(h)
    h = mix64(h + _GOLDEN)
    sa = 0.35 + 0.65 * unit(h)
    h = mix64(h + _GOLDEN)
    sb = 0.35 + 0.65 * unit(h)
    h = mix64(h + _GOLDEN)
    level = unit(h)
    lx = x - fx - cx
    ly = y - fy - cy
    room_x = min(cx, 1.0 - cx)
    room_y = min(cy, 1.0 - cy)
    if kind < 0.75:  # axis-aligned rectangle (in the layer's rotated frame): four corners
        sd = max(abs(lx) - sa * room_x, abs(ly) - sb * room_y)
    elif kind < 0.92:  # disc: a blob
        sd = math.sqrt(lx * lx + ly * ly) - sa * min(room_x, room_y)
    else:  # ring: two concentric edges
        r = sa * min(room_x, room_y)
        sd = abs(math.sqrt(lx * lx + ly * ly) - 0.7 * r) - 0.3 * r
    coverage = min(max(0.5 - sd * scale / fw, 0.0), 1.0)
    # Push intensities towards black and white: high contrast for corner detectors.
    target = 0.5 + 0.5 * math.copysign(math.sqrt(abs(2.0 * level - 1.0)), level - 0.5)
    return val + (target - val) * coverage * fade


@njit(cache=True, inline="always")
def surface_value(seed: np.uint64, layers: np.ndarray, u: float, v: float, fw: float) -> float:
    """Texture value in about [0, 1] at surface coordinates (u, v) metres, footprint fw metres."""
    val = 0.3 + 0.4 * value_noise(seed ^ _M1, u * 0.8, v * 0.8)
    for k in range(N_LAYERS):
        scale = layers[k, 0]
        fade = (scale / fw - 1.0) / 2.0
        # What the layer does on average (the mip-map limit): pull towards mid grey.
        mean = val + LAYER_COVERAGE * (0.5 - val)
        if fade <= 0.0:
            val = mean
            continue
        c = layers[k, 1]
        s = layers[k, 2]
        x = (c * u - s * v) / scale + layers[k, 3]
        y = (s * u + c * v) / scale + layers[k, 4]
        shaped = _shape_layer(seed + np.uint64(k + 1) * _GOLDEN, x, y, scale, fw, val, 1.0)
        val = shaped if fade >= 1.0 else mean + fade * (shaped - mean)
    grain = 0.012
    fade = (grain / fw - 1.0) / 2.0
    if fade > 0.0:
        val += 0.14 * min(fade, 1.0) * (value_noise(seed ^ _M2, u / grain, v / grain) - 0.5)
    return val
