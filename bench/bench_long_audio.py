"""Long clips: wall time and peak RSS of a 10-minute and a 60-minute clip, full HuBERT-base, FLAME.

Run:  flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_long_audio.py [--cases 10min 60min]
      [--stage full|audio|read] [--source 22k-mono|48k-stereo]

Each case runs in a fresh child process, timed from outside (wall clock) with its own peak RSS
(`os.wait4`'s rusage of that child):
- `--stage full` (default): the CLI, `python -m scantalk_addon animate` on FLAME (the oracle
  mesh, 5,023 vertices) with the full-size random checkpoint that bench_engine.py writes, to a
  .npy in the bench folder; then the output is read back (memory-mapped) and its frame-to-frame
  motion (RMS over vertices of x[t+1] - x[t]) is compared inside the windows' cross-fades and
  elsewhere — the "no visible seam" figure;
- `--stage audio`: only the audio path (read the WAV, HuBERT, audio embedding, BiLSTM →
  per-frame latents), the part whose memory the windows bound. The CLI streams the decoder's
  frames into the .npy (formats.FrameStream), so the full job holds no (frames, vertices, 3) array;
- `--stage read`: only `audio.load_audio` (WAV → 16 kHz mono normalised float32).
`--source 48k-stereo` uses a 48 kHz stereo 16-bit WAV of the same speech (resampled; the second
channel quieter and 10 ms late) instead of the 22 kHz mono one.
The long WAVs are the two 22 kHz speech clips of ../shared/assets, back to back, repeated.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_engine import ORACLE, REPO, SHARED, WORK, full_size_checkpoint  # noqa: E402

MINUTES = {"10min": 10, "60min": 60}

_READ_ONLY = """
import json, sys, time
from scantalk_addon.audio.waveform import load_audio
t0 = time.perf_counter()
wave = load_audio(sys.argv[1])
print(json.dumps({"audio": time.perf_counter() - t0, "samples": int(wave.shape[0])}))
"""

_AUDIO_ONLY = """
import json, sys, time, torch
from scantalk_addon.audio.waveform import load_audio
from scantalk_addon.pipeline import _single_threaded_torch, load_model
t0 = time.perf_counter()
wave = load_audio(sys.argv[1])
t1 = time.perf_counter()
model = load_model(sys.argv[2])
t2 = time.perf_counter()
with _single_threaded_torch():
    latent = model.audio_latent(torch.from_numpy(wave), 30)
t3 = time.perf_counter()
print(json.dumps({"audio": t1 - t0, "load": t2 - t1, "latent": t3 - t2, "frames": int(latent.shape[0])}))
"""


def long_speech(minutes: int, source: str = "22k-mono") -> Path:
    """`minutes` of speech, 16-bit: the asset clips back to back, repeated; 22,050 Hz mono, or
    resampled to 48 kHz stereo (the second channel 0.6 × the first, 10 ms late)."""
    path = WORK / (f"speech_{minutes}min_22k.wav" if source == "22k-mono" else f"speech_{minutes}min_48k_stereo.wav")
    if not path.exists():
        from scipy.io import wavfile

        parts = []
        for name in ("speech_a_22k.wav", "speech_b_22k.wav"):
            rate, data = wavfile.read(SHARED / "assets" / name)
            parts.append(data if data.ndim == 1 else data.mean(axis=1).astype(data.dtype))
        one = np.concatenate(parts)
        if source == "48k-stereo":
            from scipy.signal import resample_poly

            mono = resample_poly(one.astype(np.float64), 48000, rate)
            rate = 48000
            one = np.clip(np.stack([mono, 0.6 * np.roll(mono, 480)], axis=1), -32768, 32767).astype(np.int16)
        n = minutes * 60 * rate
        WORK.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        reps = (n // len(one) + 1,) + (1,) * (one.ndim - 1)
        wavfile.write(tmp, rate, np.tile(one, reps)[:n])
        os.replace(tmp, path)
    return path


def run_timed(cmd: list[str]) -> tuple[int, float, float, float, str, str]:
    """Run cmd in a fresh child: (exit status, wall s, CPU s (user + system), peak RSS MB, stdout, stderr)."""
    with open(WORK / "child.out", "w+") as out, open(WORK / "child.err", "w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=REPO)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        cpu = usage.ru_utime + usage.ru_stime
        return proc.returncode, wall, cpu, usage.ru_maxrss / 1024, out.read(), err.read()


def seam_figures(frames_path: Path, fps: int) -> dict[str, float]:
    """Frame-to-frame motion inside the cross-fades (and the step into and out of each) vs elsewhere."""
    from scantalk_addon.net.hubert import window_frames, window_starts

    frames = np.load(frames_path, mmap_mode="r")
    t = frames.shape[0]
    motion = np.empty(t - 1)
    prev = np.asarray(frames[0], dtype=np.float64)
    for a in range(0, t - 1, 512):  # streamed: the file may be larger than memory
        block = np.asarray(frames[a + 1:a + 513], dtype=np.float64)
        steps = np.diff(np.concatenate([prev[None], block]), axis=0)
        motion[a:a + len(block)] = np.sqrt((steps ** 2).sum(-1).mean(-1))
        prev = block[-1]
    window, overlap = window_frames(fps)
    starts = window_starts(t, window, overlap)
    inside = np.zeros(t - 1, bool)
    for nxt, cur in zip(starts[1:], starts[:-1]):
        inside[max(0, nxt - 1):cur + window] = True
    out = {"windows": len(starts), "joins_share": float(inside.mean())}
    for label, m in (("joins", motion[inside]), ("elsewhere", motion[~inside])):
        if len(m):
            out[f"{label}_max_mm"] = float(m.max() * 1e3)
            out[f"{label}_p99_mm"] = float(np.percentile(m, 99) * 1e3)
            out[f"{label}_median_mm"] = float(np.median(m) * 1e3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="*", default=list(MINUTES), choices=list(MINUTES))
    parser.add_argument("--stage", choices=("full", "audio", "read"), default="full")
    parser.add_argument("--source", choices=("22k-mono", "48k-stereo"), default="22k-mono")
    parser.add_argument("--keep", action="store_true", help="keep the output .npy files")
    args = parser.parse_args()
    ckpt = full_size_checkpoint()
    mesh = ORACLE / "FLAME_sample.ply"
    print(f"load average at start: {os.getloadavg()[0]:.2f} (machine shared; {os.cpu_count()} CPUs)", flush=True)
    for name in args.cases:
        audio = long_speech(MINUTES[name], args.source)
        if args.stage == "read":
            cmd = [sys.executable, "-c", _READ_ONLY, str(audio)]
        elif args.stage == "audio":
            cmd = [sys.executable, "-c", _AUDIO_ONLY, str(audio), str(ckpt)]
        else:
            out_path = WORK / f"out_{name}.npy"
            cmd = [sys.executable, "-m", "scantalk_addon", "animate", "--mesh", str(mesh), "--audio", str(audio),
                   "--checkpoint", str(ckpt), "-o", str(out_path), "--timings", "--no-cache"]
        rc, wall, cpu, rss, out, err = run_timed(cmd)
        load = os.getloadavg()[0]
        if rc != 0:
            print(f"{name} ({args.stage}): exit {rc} after {wall:.1f} s, peak RSS {rss:.0f} MB\n{err[-2000:]}", flush=True)
            continue
        line = (f"{name} ({args.stage}): wall {wall:.1f} s, CPU {cpu:.1f} s, peak RSS {rss:.0f} MB, "
                f"load average at end {load:.2f}")
        if args.stage in ("audio", "read"):
            line += " | " + out.strip().splitlines()[-1]
        else:
            line += " | stages " + err.strip().splitlines()[-1]
            line += " | seam " + json.dumps({k: round(v, 4) for k, v in seam_figures(out_path, 30).items()})
            if not args.keep:
                out_path.unlink()
        print(line, flush=True)


if __name__ == "__main__":
    main()
