"""A long run's resident memory: oneDNN's kernel cache bounded, freed heap pages handed back to the system.

Two things grow the memory of a CPU run without a leak in netadapt. oneDNN, torch's CPU convolution library,
caches a compiled kernel (a "primitive") for each convolution shape and pass it meets, up to 1024 of them, and a
NetAdapt run meets new shapes at every iteration; and glibc keeps the heap pages a finished proposal freed.
`import netadapt` sets the cache's capacity to 512 unless ONEDNN_PRIMITIVE_CACHE_CAPACITY is already set, which
still holds a whole proposal's fine-tune and evaluation for every shipped model (their counts, and what the bound
costs: `benchmarks/bench_onednn_cache.py`, figures in benchmarks/README.md). The engine calls
`release_freed_memory()` after every iteration.
"""

from __future__ import annotations

import ctypes
import gc
import os
import sys
from functools import lru_cache
from typing import Callable

__all__ = ["ONEDNN_CACHE_VARIABLE", "ONEDNN_CACHE_CAPACITY", "bound_onednn_cache", "release_freed_memory"]

ONEDNN_CACHE_VARIABLE = "ONEDNN_PRIMITIVE_CACHE_CAPACITY"
ONEDNN_CACHE_CAPACITY = 512


def bound_onednn_cache() -> str:
    """Set ONEDNN_PRIMITIVE_CACHE_CAPACITY to 512 unless the environment sets it; return the value in effect.

    oneDNN reads it once, when the process builds its first primitive: in a process that ran a convolution
    before importing netadapt, set it in the environment instead.
    """
    return os.environ.setdefault(ONEDNN_CACHE_VARIABLE, str(ONEDNN_CACHE_CAPACITY))


def release_freed_memory() -> None:
    """Collect garbage, then have glibc return its free heap pages to the system (elsewhere: only the collection)."""
    gc.collect()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@lru_cache(maxsize=1)
def _malloc_trim() -> Callable[[int], int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None).malloc_trim  # glibc; musl and others have none
    except (OSError, AttributeError):
        return None
