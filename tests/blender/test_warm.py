"""The warm worker inside Blender: a second click reuses the worker; the tab starts one ahead of the first
click; unregister and Blender's end stop it."""

import time
from pathlib import Path


def _running(pid: int) -> bool:
    """`pid` is a live process (a zombie waiting for its new parent to reap it is not)."""
    try:
        return not Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1].startswith("Z")
    except (FileNotFoundError, IndexError):
        return False


def test_second_click_reuses_the_worker_and_unregister_stops_it(blender, params):
    info = blender.run("warm_worker", **params)
    first, second = info["clicks"]
    assert second["pid"] == first["pid"], info
    # The checkpoint was read by the first click and held for the second: the worker kept its torch model.
    # (load is exactly 0.0 when the process already held it: pipeline.py; no time is compared with a bound.)
    assert first["timings"]["load"] > 0.0 == second["timings"]["load"], info
    assert info["gone_after_disable"] and not info["warm_left"] and not info["timer_left"], info
    pre = info["prewarmed_timings"]  # the tab started the worker and loaded the checkpoint before the click
    assert pre["load"] == 0.0, pre
    # The scenario's process ended without atexit (os._exit): the worker saw its stdin close and left.
    pid = info["left_running"]
    deadline = time.monotonic() + 15
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _running(pid), f"the warm worker {pid} outlived Blender"
    print(f"\n[scantalk] warm worker: first click {first['s']:.2f} s, second click {second['s']:.2f} s "
          f"(0.7 s clip, FLAME)")
