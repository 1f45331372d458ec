"""glibc heap tuning for a long multi-threaded run: fewer arenas, free pages handed back.

glibc gives each thread that allocates its own heap arena (up to 8 per core) and returns an
arena's free pages to the system only at its top. The stage threads allocate and free images,
point clouds and meshes all run long, so with one arena each the resident memory creeps up by
fragmentation alone (a 5-minute room run: +90 MB after warm-up with the default, +50 MB with two
arenas and flat over its last minute). Elsewhere than glibc these calls are skipped.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
from collections.abc import Callable

M_ARENA_MAX = -8  # mallopt parameter (malloc.h)


@functools.cache
def _glibc() -> tuple[Callable[..., int], Callable[..., int]] | None:
    """(mallopt, malloc_trim), or None where the C library has no such calls."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc.mallopt, libc.malloc_trim
    except (OSError, AttributeError):
        return None


def limit_arenas(n: int) -> bool:
    """Cap the arenas of threads started from now on (0 leaves glibc's default)."""
    calls = _glibc()
    return bool(n > 0 and calls is not None and calls[0](M_ARENA_MAX, n) == 1)


def release_free_memory() -> None:
    """Hand the heaps' free pages back to the system (a few milliseconds)."""
    calls = _glibc()
    if calls is not None:
        calls[1](0)
