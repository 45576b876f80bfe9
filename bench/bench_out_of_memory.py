"""How soon a job that cannot get memory ends, at several address-space limits (issue 24: within seconds of
the failed allocation, never a hang).

Run (from the repository root; one benchmark at a time):
    flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_out_of_memory.py [--repeat 3] [--spare 50 200 500]

Each run is `animate` on FLAME_sample with 6 minutes of the oracle speech, in a fresh process whose address
space is limited (RLIMIT_AS) to what it has mapped after the imports plus SPARE MB (the set-up of
tests/engine/test_long_audio.py), once to a compact .npz (the whole (T, V, 3) array: 650 MB) and once to a
streamed .pc2. Printed per limit and output: the median seconds from the limit to the process's end, the
exit status and the last stderr line, with the load average. The tests check the outcome (exit 2, one error
line, nothing written); the time is this benchmark's to report, never a test's to assert.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.io import wavfile

REPO = Path(__file__).resolve().parents[1]
ORACLE = Path(os.environ.get("SCANTALK_SHARED_DIR", REPO.parent / "shared")) / "oracle"
LIMITED = """
import importlib, resource, sys, time
import scantalk_addon.pipeline, scantalk_addon.mesh.geometry, scipy.sparse.linalg
main = importlib.import_module("scantalk_addon.cli").main
vm = [int(line.split()[1]) * 1024 for line in open("/proc/self/status") if line.startswith("VmSize")][0]
resource.setrlimit(resource.RLIMIT_AS, (vm + int(sys.argv[1]) * 2**20,) * 2)
print(f"limit-at {time.time()}", file=sys.stderr, flush=True)
sys.exit(main(sys.argv[2:]))
"""


def _speech(folder: Path) -> Path:
    parts = [wavfile.read(ORACLE / n)[1] for n in ("speech_a_16k.wav", "speech_b_16k.wav")]
    speech = np.concatenate(parts)
    n = 16000 * 360
    path = folder / "six_minutes.wav"
    wavfile.write(path, 16000, np.tile(speech, n // len(speech) + 1)[:n])
    return path


def _one(spare: int, audio: Path, out: Path) -> tuple[float, int, str]:
    args = ["animate", "--mesh", str(ORACLE / "FLAME_sample.ply"), "--audio", str(audio),
            "--checkpoint", str(ORACLE / "scantalk_random.pth.tar"), "-o", str(out), "--no-cache"]
    proc = subprocess.run([sys.executable, "-c", LIMITED, str(spare), *args], capture_output=True, text=True,
                          cwd=REPO, timeout=1800, env={**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "2"})
    end = time.time()
    lines = proc.stderr.strip().splitlines()
    start = next(float(line.split()[1]) for line in lines if line.startswith("limit-at "))
    for p in out.parent.iterdir():
        p.unlink()
    return end - start, proc.returncode, lines[-1][:160]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--spare", type=int, nargs="+", default=[50, 200, 500])
    opts = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        audio = _speech(folder)
        (folder / "out").mkdir()
        for spare in opts.spare:
            for suffix in (".npz", ".pc2"):
                runs = [_one(spare, audio, folder / "out" / f"anim{suffix}") for _ in range(opts.repeat)]
                load = open("/proc/loadavg").read().split()[:3]
                print(f"{spare:5d} MB spare {suffix}: median {statistics.median(r[0] for r in runs):6.1f} s from the "
                      f"limit to the end (runs {', '.join(f'{r[0]:.1f}' for r in runs)}); exit {runs[-1][1]}; "
                      f"load {' '.join(load)}; {runs[-1][2]}")


if __name__ == "__main__":
    main()
