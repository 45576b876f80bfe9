"""User-facing errors of the engine.

Every problem a user can fix (a bad file, a missing checkpoint) raises a subclass of
`ScanTalkError` whose message names the problem *and* the fix. The CLI turns these into
`error: ...` with exit code 2; the Blender operators turn them into `self.report({'ERROR'})`.
Anything else is a bug and is allowed to propagate with its traceback.
"""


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


#: What the CLI and the worker say when memory runs out, after "out of memory".
OUT_OF_MEMORY_HINT = ("the clip is too long or the mesh too large for the memory free now; close other programs, "
                      "or use a shorter clip or a lighter mesh (nothing was written)")

# How torch words a failed allocation: its CPU allocator ("DefaultCPUAllocator: can't allocate
# memory: you tried to allocate N bytes"), and torch.OutOfMemoryError for an accelerator.
_OOM_WORDS = ("can't allocate memory", "cannot allocate memory", "out of memory")


def is_out_of_memory(exc: BaseException) -> bool:
    """True for an allocation failure: MemoryError (Python, NumPy, SciPy) or torch's RuntimeError."""
    if isinstance(exc, MemoryError):
        return True
    return isinstance(exc, RuntimeError) and any(w in str(exc).lower() for w in _OOM_WORDS)


class MotionError(ScanTalkError):
    """A motion control (smoothing, offset, blend frames) or a compact-output setting is unusable."""


class RigError(ScanTalkError):
    """The character's shape keys cannot be solved onto as they are (no keys, absolute keys, a key set that
    cannot move the region, a motion on another vertex count, a bad mapping)."""


class DataError(ScanTalkError):
    """Training or evaluation data is missing, malformed or inconsistent (the file is named)."""


class LivelinessError(ScanTalkError):
    """A liveliness setting (blinks, gaze, head motion, jaw follow) is unusable, or the object has no keys for it."""
