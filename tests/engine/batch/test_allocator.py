"""allocator.keep_freed_memory: under Dask's MALLOC_TRIM_THRESHOLD_, freed buffers are reused, not re-faulted.

Dask starts its workers with MALLOC_TRIM_THRESHOLD_=65536, which turns every freed block above
128 KiB back into fresh pages (one page fault per 4 KiB on the next use). The check counts the
minor page faults of allocating, filling and freeing a decoder-sized (8 MB) buffer 20 times in a
child process started with that variable, with and without the call.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]

CHILD = """
import resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from scantalk_addon.batch.allocator import keep_freed_memory
    assert keep_freed_memory()
for _ in range(2):  # warm up
    np.ones(2 << 20, dtype=np.float32)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    np.ones(2 << 20, dtype=np.float32)  # 8 MB, filled, freed
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    env = dict(os.environ, MALLOC_TRIM_THRESHOLD_="65536", PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", CHILD, mode], env=env, capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_freed_buffers_are_reused_under_dasks_trim_threshold():
    plain, kept = _faults("plain"), _faults("keep")
    # numpy asks for huge pages on big arrays, so "plain" is ~10k faults rather than 40,960 4 KiB pages
    assert plain > 1000, f"expected the trim threshold to re-fault freed buffers, got only {plain} faults"
    assert kept * 50 < plain, f"{kept} page faults for 20 reused 8 MB buffers ({plain} without the call)"
