"""What memory this process can still get, checked before the stages that need it, and OpenBLAS's
buffers taken while there is room for them.

Why: OpenBLAS (NumPy's and SciPy's copies) takes a 32-128 MB work buffer the first time a thread calls
it while no free one is in its table, and when the mapping fails it does not fail: `blas_memory_alloc`
retries every allocator in a loop until one succeeds (driver/others/memory.c). Under an address-space
limit (RLIMIT_AS, `ulimit -v`) or a full commit charge (Windows) that is a hang for ever — seen as
SuperLU's `dtrsv` spinning in `mmap` with 200 MB left after the imports. Its table keeps a buffer once
taken and hands it to any later call, so `take_blas_buffers` makes the calls the engine makes (one
thread and two, level 2 and 3, both copies) once per process, after checking the room they need; no
later call maps a new one unless two threads call the same copy at once (the engine does not).

`check_room` is the same check for a stage's own arrays: a job whose output alone cannot fit fails at
once with how much it needed, instead of wherever the first allocation happens to fail.
"""

from __future__ import annotations

import ctypes
import sys
import threading

from ..errors import out_of_memory_error

#: Room the first OpenBLAS calls need: a buffer for the caller in each copy and what the calls themselves
#: allocate (measured: 65 MB mapped, two 32 MB buffers, on a Haswell-class CPU; AVX-512 builds use larger ones).
BLAS_BUFFERS_BYTES = 160 << 20

_taken = False
_lock = threading.Lock()


def _vm_size() -> int | None:
    """Bytes of address space mapped now (Linux /proc), None elsewhere."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _meminfo() -> int | None:
    """MemAvailable + SwapFree (Linux): past this the kernel kills the process instead of failing a call."""
    try:
        with open("/proc/meminfo") as fh:
            fields = {k: int(v.split()[0]) * 1024 for k, v in (line.split(":", 1) for line in fh)
                      if k in ("MemAvailable", "SwapFree")}
    except (OSError, ValueError):
        return None
    return sum(fields.values()) if "MemAvailable" in fields else None


def _windows_commit_left() -> int | None:
    """Windows: the commit charge still available (where VirtualAlloc starts to fail)."""
    class _Status(ctypes.Structure):
        _fields_ = [("dwLength", ctypes.c_ulong), ("dwMemoryLoad", ctypes.c_ulong),
                    ("ullTotalPhys", ctypes.c_ulonglong), ("ullAvailPhys", ctypes.c_ulonglong),
                    ("ullTotalPageFile", ctypes.c_ulonglong), ("ullAvailPageFile", ctypes.c_ulonglong),
                    ("ullTotalVirtual", ctypes.c_ulonglong), ("ullAvailVirtual", ctypes.c_ulonglong),
                    ("ullAvailExtendedVirtual", ctypes.c_ulonglong)]

    status = _Status()
    status.dwLength = ctypes.sizeof(_Status)
    if not ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(status)):  # type: ignore[attr-defined]
        return None
    return int(status.ullAvailPageFile)


def room() -> int | None:
    """Bytes this process can still get: the least of its address-space limit less what it has mapped,
    and (Linux) the memory and swap available; None where none of these can be read."""
    if sys.platform.startswith("win"):
        try:
            return _windows_commit_left()
        except (AttributeError, OSError):
            return None
    import resource  # POSIX only

    bounds = []
    soft, _hard = resource.getrlimit(resource.RLIMIT_AS)
    mapped = _vm_size()
    if soft != resource.RLIM_INFINITY and mapped is not None:
        bounds.append(soft - mapped)
    available = _meminfo()
    if available is not None:
        bounds.append(available)
    return min(bounds) if bounds else None


def check_room(needed: int, what: str) -> None:
    """Raise the engine's OutOfMemoryError now when `needed` bytes (for `what`) cannot fit in what is left."""
    left = room()
    if left is not None and needed > left:
        raise out_of_memory_error(needed, left, what)


def take_blas_buffers() -> None:
    """Make OpenBLAS take the buffers the engine's calls use, once per process, while they fit.

    Raises OutOfMemoryError (never hangs) when the room for them is not there."""
    global _taken
    with _lock:
        if _taken:
            return
        check_room(BLAS_BUFFERS_BYTES, "OpenBLAS's work buffers")
        import numpy as np
        import scipy.linalg
        import scipy.sparse
        import scipy.sparse.linalg

        from .geometry import _single_threaded_blas

        a = np.ones((256, 256))
        n = 700
        lap = (scipy.sparse.diags([-1.0, 2.5, -1.0], [-1, 0, 1], shape=(n, n))).tocsc()
        for _ in range(2):  # twice: a thread-count change moves buffers between table slots
            a @ a, a.astype(np.float32) @ a.astype(np.float32), a @ a[0]  # NumPy's copy: level 3 and 2
            scipy.linalg.blas.dgemm(1.0, a, a)  # SciPy's copy, on its threads
            with _single_threaded_blas():  # as the eigensolve: one thread, SuperLU's level-2 calls
                scipy.sparse.linalg.splu(lap).solve(np.ones(n))
                scipy.linalg.blas.dgemv(1.0, a, a[0])
        _taken = True


__all__ = ["BLAS_BUFFERS_BYTES", "check_room", "room", "take_blas_buffers"]
