"""How the engine's own threads run torch: one torch (and MKL) thread each.

The engine parallelises over chunks on its own threads (decoder chunks, HuBERT windows) and runs
every torch op single-threaded, which degrades gracefully when the machine is busy. Setting
`torch.set_num_threads(1)` on the calling thread does not reach MKL in threads started later: there
MKL split its products over both cores, and the split varied with the machine's load, so two runs of
one clip differed in the last bits of a few decoder chunks (seen at load 4, never on an idle machine;
tests/engine/formats/test_streaming.py compares two runs bit for bit). Every pool that runs torch
ops is made with these arguments, so each of its threads sets its own count when it starts.
"""

from __future__ import annotations

import torch

#: ThreadPoolExecutor(**ONE_TORCH_THREAD_EACH, max_workers=...): each thread sets one torch thread.
ONE_TORCH_THREAD_EACH = {"initializer": torch.set_num_threads, "initargs": (1,)}
