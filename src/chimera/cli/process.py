"""Process-wide settings for the commands that run the system (``vio``, ``map``, ``run``,
``demo``), made here and never by the library: glibc heap tuning and the BLAS thread pool.

glibc heap tuning for a long multi-threaded run: fewer arenas, large blocks mapped, free pages
handed back.

glibc serves each allocating thread from its own heap arena (up to 8 per core) and returns an
arena's free memory to the system only at its top. Worse, its mmap threshold adapts upwards:
once a large block (an image, a point cloud, a mesh) is freed, later blocks of that size come
from the heaps instead of their own mappings, and freeing them leaves holes. With the stage
threads allocating such blocks all run long, resident memory creeps up by fragmentation alone
while the memory in use stays flat. A fixed threshold keeps large blocks in mappings that are
unmapped on free; fewer arenas keep the holes few. Elsewhere than glibc these calls are skipped.

Measured on a 5-minute room (half-size images), median RSS of the second and the last quarter
of the run: glibc defaults 697 → 748 MB (peak 782); two arenas and a 256 KiB threshold 608 → 626
MB (peak 700), while the memory in use grew 4 MB (place database and trajectories). The
threshold is 2 MiB since (2026-12-17, held-out 40 s full-size room, quiet machine): at 256 KiB
every 752x480 image and pyramid level had its own mapping, zeroed on each fault, and `chimera
vio` spent 5.6 s of system time (20.2 s wall); at 2 MiB 2.0 s (15.4 s), `chimera run` 12.7 → 3.2
s system, 37.1 → 30.6 s wall, peak RSS 654 → 648 MB.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
from collections.abc import Callable

from chimera.system.config import SystemConfig

M_MMAP_THRESHOLD = -3  # mallopt parameters (malloc.h)
M_ARENA_MAX = -8


@functools.cache
def _glibc() -> tuple[Callable[..., int], Callable[..., int]] | None:
    """(mallopt, malloc_trim), or None where the C library has no such calls."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc.mallopt, libc.malloc_trim
    except (OSError, AttributeError):
        return None


def tune_heap(arenas: int, mmap_threshold_kb: int) -> bool:
    """Cap the arenas of threads started from now on and fix the mmap threshold (a value of 0
    leaves glibc's default). True when the C library took every setting asked for."""
    calls = _glibc()
    if calls is None:
        return False
    mallopt = calls[0]
    ok = True
    if arenas > 0:
        ok &= mallopt(M_ARENA_MAX, arenas) == 1
    if mmap_threshold_kb > 0:
        ok &= mallopt(M_MMAP_THRESHOLD, mmap_threshold_kb * 1024) == 1
    return bool(ok and (arenas > 0 or mmap_threshold_kb > 0))


def release_free_memory() -> None:
    """Hand the heaps' free pages back to the system (a few milliseconds)."""
    calls = _glibc()
    if calls is not None:
        calls[1](0)


def configure_process(config: SystemConfig) -> None:
    """Heap tuning (``malloc_arenas``, ``malloc_mmap_threshold_kb``), one BLAS thread (the
    stage threads already keep the cores busy, and the stages' small matrices gain nothing from
    a BLAS pool but contention), and the objects made so far (the imported modules' ~10^5)
    moved out of the garbage collector's reach: they live as long as the process, and every
    full collection of the run would scan them all again."""
    import numpy  # noqa: F401  (loads the BLAS the limit applies to)
    from threadpoolctl import threadpool_limits

    tune_heap(config.malloc_arenas, config.malloc_mmap_threshold_kb)
    threadpool_limits(limits=1, user_api="blas")
    gc.freeze()
