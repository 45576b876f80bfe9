"""User-facing errors of the engine.

Every problem a user can fix (a bad file, a missing checkpoint) raises a subclass of
`ScanTalkError` whose message names the problem *and* the fix. The CLI turns these into
`error: ...` with exit code 2; the Blender operators turn them into `self.report({'ERROR'})`.
Anything else is a bug and is allowed to propagate with its traceback, except a failed allocation:
`user_error` turns that into `OutOfMemoryError` wherever it happened.
"""

import contextlib
import errno
import re
from collections.abc import Callable, Iterator


class ScanTalkError(Exception):
    """A problem with the user's input or setup, with a message that says how to fix it."""


class MeshError(ScanTalkError):
    """The mesh cannot be read or cannot be animated as it is."""


class AudioError(ScanTalkError):
    """The audio file cannot be read or is unusable (e.g. too short)."""


class CheckpointError(ScanTalkError):
    """The checkpoint file is missing, unreadable, unsafe or not a ScanTalk checkpoint."""


class WeightsNotFoundError(CheckpointError):
    """No checkpoint was given and none is installed in the user cache."""


class OutputError(ScanTalkError):
    """The output cannot be written where the user asked."""


class CancelledError(ScanTalkError):
    """The user cancelled the run; nothing was written."""


class RegionError(ScanTalkError):
    """The region (a vertex group, a --region file) or the strength is unusable."""


class AlignmentError(ScanTalkError):
    """The mesh cannot be placed in the network's space as a head, or a manual alignment is invalid."""


class OutOfMemoryError(ScanTalkError):
    """The job could not get the memory it needed: a library's failed allocation (`out_of_memory`) or a
    stage that checked what it needs against what the process can still get (mesh/headroom.py)."""


#: What every entry point says after how much was needed: what to change.
OUT_OF_MEMORY_HINT = ("close other programs, or use a shorter clip or a lighter mesh (train: a smaller --chunk "
                      "or --batch); nothing was written")

# How each library words a failed allocation (lower case). A RuntimeError that says none of these is
# not an allocation failure: it stays a bug with its traceback.
_OOM_WORDS = (
    "can't allocate memory",  # torch's DefaultCPUAllocator: "... you tried to allocate N bytes"
    "cannot allocate memory",  # strerror(ENOMEM), in MKL's and glibc's words
    "out of memory",  # torch.OutOfMemoryError (accelerators), SuperLU, oneDNN's status name
    "could not create a primitive",  # oneDNN (torch's conv): its JIT kernel or scratchpad could not be mapped
    "could not create a memory",  # oneDNN: a memory object
    "insufficient memory", "not enough memory", "memory allocation failed",  # MKL, LAPACK
    "malloc fails",  # SciPy's SuperLU: "SUPERLU_MALLOC fails for buf in intCalloc() ..." (a RuntimeError)
    "failed to allocate", "bad_alloc",  # C++ libraries (std::bad_alloc)
    "argument -1011",  # MKL LAPACK's info -1011: its workspace could not be allocated (torch.linalg)
)
# oneDNN's "could not create a primitive descriptor ..." is an unsupported shape, not memory.
_NOT_OOM_WORDS = ("primitive descriptor",)
_UNITS = {"b": 1, "bytes": 1, "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40, "pib": 2**50, "eib": 2**60,
          "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12}
_REQUEST = re.compile(r"allocate (?P<n>[0-9]+(?:\.[0-9]*)?) ?(?P<unit>bytes|[kmgtpe]i?b|b)\b", re.IGNORECASE)


def _mb(n: int) -> str:
    return f"{n / 2**20:,.0f} MB"


def out_of_memory_error(needed: int | None = None, available: int | None = None, what: str = "") -> OutOfMemoryError:
    """The one out-of-memory error: "out of memory: WHAT needed N MB more[, with M MB left to this process];
    what to change". `what` names the stage or the arrays (default "the job")."""
    what = what or "the job"
    if needed is not None:
        how = f"{what} needed {_mb(needed)} more"
        how += f", with {_mb(max(0, available))} left to this process" if available is not None else ""
    else:
        how = f"a library could not get the memory it asked for in {what}"
    return OutOfMemoryError(f"out of memory: {how}; {OUT_OF_MEMORY_HINT}")


def _chain(exc: BaseException) -> list[BaseException]:
    """exc, then what it was raised from or while handling (even `from None`: a reader that words any
    failure as bad input must not hide a failed allocation), once each."""
    out: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and all(e is not seen for seen in out):
        out.append(e)
        e = e.__cause__ or e.__context__
    return out


def _is_allocation_failure(exc: BaseException) -> bool:
    if isinstance(exc, MemoryError):  # Python, NumPy ("Unable to allocate ..."), SciPy, SuperLU, f2py's LAPACK
        return True
    if not isinstance(exc, (RuntimeError, OSError, ValueError)):
        return False
    text = str(exc).lower()
    if isinstance(exc, OSError) and getattr(exc, "errno", None) == errno.ENOMEM:
        return True
    return any(w in text for w in _OOM_WORDS) and not any(w in text for w in _NOT_OOM_WORDS)


def requested_bytes(exc: BaseException) -> int | None:
    """The size of the failed request where the library names it (NumPy: "Unable to allocate 650. MiB";
    torch: "you tried to allocate 681984000 bytes"), else None."""
    m = _REQUEST.search(str(exc))
    if m is None:
        return None
    return int(float(m.group("n")) * _UNITS[m.group("unit").lower()])


def out_of_memory(exc: BaseException, needed: int | None = None, what: str = "") -> OutOfMemoryError | None:
    """The engine's OutOfMemoryError for an allocation failure anywhere in `exc`'s chain, else None.

    The one classifier every entry point uses (cli, the worker's child, a batch row, train and evaluate
    through the cli), so an allocation that fails in NumPy, torch, oneDNN, MKL, LAPACK or SuperLU — on
    the main thread or re-raised from a pool thread by `Future.result()` — ends as the same error.
    `needed`: what the failed stage (`what`) needs, used when the library does not say what it asked for.
    """
    for e in _chain(exc):
        if isinstance(e, OutOfMemoryError):
            return e
        if _is_allocation_failure(e):
            return out_of_memory_error(requested_bytes(e) or needed, None, what)
    return None


def user_error(exc: BaseException) -> ScanTalkError | None:
    """What an entry point shows for `exc`: the OutOfMemoryError for a failed allocation anywhere in its
    chain, the ScanTalkError itself for a user error, None for a bug (keep its traceback)."""
    oom = out_of_memory(exc)
    if oom is not None:
        return oom
    return exc if isinstance(exc, ScanTalkError) else None


def is_out_of_memory(exc: BaseException) -> bool:
    """True for an allocation failure anywhere in exc's chain (`out_of_memory`)."""
    return out_of_memory(exc) is not None


class MotionError(ScanTalkError):
    """A motion control (smoothing, offset, blend frames) or a compact-output setting is unusable."""


class RigError(ScanTalkError):
    """The character's shape keys cannot be solved onto as they are (no keys, absolute keys, a key set that
    cannot move the region, a motion on another vertex count, a bad mapping)."""


class DataError(ScanTalkError):
    """Training or evaluation data is missing, malformed or inconsistent (the file is named)."""


class LivelinessError(ScanTalkError):
    """A liveliness setting (blinks, gaze, head motion, jaw follow) is unusable, or the object has no keys for it."""


@contextlib.contextmanager
def allocation_failures(needed: int | None = None, what: Callable[[], str] | str = "") -> Iterator[None]:
    """Inside, a failed allocation (`out_of_memory`) leaves as the engine's OutOfMemoryError, naming
    `needed` bytes where the library does not say what it asked for, and `what` (a stage) needed them."""
    try:
        yield
    except OutOfMemoryError:
        raise
    except Exception as exc:
        oom = out_of_memory(exc, needed, what() if callable(what) else what)
        if oom is None:
            raise
        raise oom from exc
