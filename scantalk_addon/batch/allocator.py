"""Undo Dask's allocator setting in its worker processes, so the network's buffers are reused.

Dask's nanny starts every worker with MALLOC_TRIM_THRESHOLD_=65536 (config
`distributed.nanny.pre-spawn-environ`) so that freed memory goes back to the OS. Setting any
malloc threshold by hand also switches off glibc's dynamic mmap threshold: every block above
128 KiB is then its own mmap, unmapped on free, and page-faulted (zero-filled by the kernel)
again on the next allocation. The decoder allocates megabyte-sized activations hundreds of
times per clip, so a worker spent more time in the kernel than in the network (measured: one
4 s FLAME row, 0.47 s → 1.84 s of system time, network 2.7 → 5.1 s).

`keep_freed_memory()` sets fixed thresholds large enough for those blocks to come from the heap
and stay there; it works on a worker we did not start (a cluster's `dask worker`), where the
environment is not ours to choose.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: glibc caps the mmap threshold at HEAP_MAX_SIZE / 2 = 32 MiB on 64-bit systems.
MMAP_THRESHOLD = 32 << 20
#: keep up to this much freed memory at the top of the heap instead of returning it.
TRIM_THRESHOLD = 256 << 20


@functools.cache
def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (once per process); False where there is no glibc."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (macOS, Windows, musl without mallopt)
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
