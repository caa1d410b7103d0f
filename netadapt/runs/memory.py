"""A long run's resident memory and its allocator: oneDNN's kernel cache bounded, glibc's heap kept for reuse
within an iteration, freed heap pages handed back to the system after it.

Two things grow the memory of a CPU run without a leak in netadapt. oneDNN, torch's CPU convolution library,
caches a compiled kernel (a "primitive") for each convolution shape and pass it meets, up to 1024 of them, and a
NetAdapt run meets new shapes at every iteration; and glibc keeps the heap pages a finished proposal freed.
`import netadapt` sets the cache's capacity to 512 unless ONEDNN_PRIMITIVE_CACHE_CAPACITY is already set, which
still holds a whole proposal's fine-tune and evaluation for every shipped model (their counts, and what the bound
costs: `benchmarks/bench_onednn_cache.py`, figures in benchmarks/README.md). The engine calls
`release_freed_memory()` after every iteration.

A training step on a CPU allocates and frees tensors of megabytes (activations, gradients). glibc serves such
blocks by mapping fresh pages, which the kernel zero-fills on first touch, and unmaps them on free: about 67,000
page faults a step of the quick config's long-term fine-tune. `import netadapt` also calls
`reuse_freed_blocks()`, which has glibc serve blocks up to 1 GiB from its heap and keep freed ones there: the
faults fall to a few hundred a step and the step runs about a sixth faster (1.17x), with the same results
(`benchmarks/bench_allocator.py`). The trim after every iteration still hands the pages back. NETADAPT_REUSE_HEAP=0
leaves glibc as it is, and so does an environment that sets MALLOC_MMAP_THRESHOLD_, MALLOC_TRIM_THRESHOLD_ or a
glibc.malloc tunable.
"""

from __future__ import annotations

import ctypes
import gc
import os
import platform
import sys
from functools import lru_cache
from typing import Callable

__all__ = ["ONEDNN_CACHE_VARIABLE", "ONEDNN_CACHE_CAPACITY", "REUSE_HEAP_VARIABLE", "HEAP_BLOCK_BYTES",
           "bound_onednn_cache", "reuse_freed_blocks", "release_freed_memory"]

ONEDNN_CACHE_VARIABLE = "ONEDNN_PRIMITIVE_CACHE_CAPACITY"
ONEDNN_CACHE_CAPACITY = 512


def bound_onednn_cache() -> str:
    """Set ONEDNN_PRIMITIVE_CACHE_CAPACITY to 512 unless the environment sets it; return the value in effect.

    oneDNN reads it once, when the process builds its first primitive: in a process that ran a convolution
    before importing netadapt, set it in the environment instead.
    """
    return os.environ.setdefault(ONEDNN_CACHE_VARIABLE, str(ONEDNN_CACHE_CAPACITY))


REUSE_HEAP_VARIABLE = "NETADAPT_REUSE_HEAP"
HEAP_BLOCK_BYTES = 2**30  # blocks up to this size come from the heap; freed ones stay until a trim
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameters (malloc.h)
_MALLOC_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")


def reuse_freed_blocks() -> bool:
    """Have glibc serve blocks up to HEAP_BLOCK_BYTES from its heap and keep freed heap at its top (mallopt);
    True where it did. Not on other C libraries or systems, nor with NETADAPT_REUSE_HEAP=0, nor where the
    environment sets glibc's malloc thresholds or tunables."""
    mallopt = _glibc("mallopt")
    if mallopt is None or os.environ.get(REUSE_HEAP_VARIABLE) == "0" \
            or any(v in os.environ for v in _MALLOC_VARIABLES) \
            or "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", ""):
        return False
    # Both thresholds: setting either turns glibc's adaptive mmap threshold off, and the trim threshold alone leaves
    # every block above 128 KiB to a fresh mapping (twice as slow a step as glibc's defaults here).
    return bool(mallopt(_M_MMAP_THRESHOLD, HEAP_BLOCK_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, HEAP_BLOCK_BYTES))


def release_freed_memory() -> None:
    """Collect garbage, then have glibc return its free heap pages to the system (elsewhere: only the collection)."""
    gc.collect()
    trim = _glibc("malloc_trim")
    if trim is not None:
        trim(0)


@lru_cache(maxsize=None)
def _glibc(name: str) -> Callable[..., int] | None:
    """A function of glibc's, on Linux with glibc; else None (musl and others have no malloc_trim or mallopt)."""
    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return None
    try:
        return getattr(ctypes.CDLL(None), name)
    except (OSError, AttributeError):
        return None
