"""Benchmark of the prosody layer (issue 26): pitch, accents, brow raises and nods, every target measured.

    .venv/bin/python bench/bench_prosody.py [--seconds 60] [--seeds 5] [--trackers] [--repeat 3]

Two clips, each `--seconds` long:
* synthetic: audio/voice_synth.placed_voice, a source-filter voice whose F0 track and accents (2-6 semitones,
  0.6-1.4 s apart, on syllable nuclei) we placed ourselves, in phrases of 2-4 s with pauses;
* sample speech: the espeak-ng sample clips (shared/assets/*.wav, read at 16 kHz), spliced with pauses of
  0.6-1.6 s (a little noise in them), as bench_liveliness.py splices the oracle's.
Printed per clip and seed:
* accents: found, and on the synthetic voice how many of the placed ones are found within 50 ms;
* timing: share of brow-raise peaks (local maxima of the browInnerUp curve) within -300...+150 ms of a
  detected accent's F0 peak; density: raises per accent; rho: Spearman of the raise's height against
  the nearest accent's F0 excursion; silence: share of raise peaks in a speech pause (audio/pauses.py);
* nods: the HeadPitch column with nods minus the same seed without them (the head motion's own noise is a
  separate stream), its peaks, and the share within +-300 ms of an accent;
* determinism: the same seed twice, bit-identical; another seed, different;
* cost: CPU seconds (process time) of make_liveliness(brows + nods + head motion) per 60 s, pitch tracking
  included, median of `--repeat`.
With --trackers also the pitch tracker comparison (audio/prosody.track_pitch, which is Praat read onto our
frames with our energy gate, against Praat's own frames through praat-parselmouth, WORLD's Harvest and DIO
through pyworld and librosa's pYIN, each where importable; our former numpy YIN's figures are in
docs/liveliness.md):
cost per 60 s and, on the synthetic voice, the gross error rate (> 50 cents off the true F0 on frames both
call voiced), the median error in cents, voicing recall and false voicing; on the sample speech the gross
disagreement with Praat.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scantalk_addon.audio.pauses import find_speech  # noqa: E402
from scantalk_addon.audio.prosody import track_pitch  # noqa: E402
from scantalk_addon.audio.voice_synth import placed_voice  # noqa: E402
from scantalk_addon.audio.waveform import load_audio  # noqa: E402
from scantalk_addon.live.layer import LivelinessSettings, make_liveliness  # noqa: E402

SHARED = REPO.parent / "shared"
FPS = 30.0
RATE = 16_000
WINDOW = (-0.300, 0.150)


def sample_speech(seconds: float, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    clips = [load_audio(p).astype(np.float64) for p in sorted((SHARED / "assets").glob("*.wav"))]
    parts, total, k = [], 0, 0
    while total < seconds * RATE:
        parts.append(clips[k % len(clips)])
        gap = int(rng.uniform(0.6, 1.6) * RATE)
        parts.append(rng.standard_normal(gap) * 1e-3)
        total += len(clips[k % len(clips)]) + gap
        k += 1
    return np.concatenate(parts)[: int(seconds * RATE)]


def curve_peaks(curve: np.ndarray, floor: float = 0.02) -> np.ndarray:
    """Frames of the local maxima of a curve above `floor` (first frame of a flat top)."""
    c = np.asarray(curve)
    left = np.concatenate([[-np.inf], c[:-1]])
    right = np.concatenate([c[1:], [-np.inf]])
    return np.flatnonzero((c > floor) & (c > left) & (c >= right))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) < 3:
        return float("nan")
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def settings(seed: int, nods: bool = True) -> LivelinessSettings:
    return LivelinessSettings(head_motion=True, brows=True, nods=nods, seed=seed)


def bench_clip(label: str, samples: np.ndarray, seeds: int, repeat: int, placed=None) -> None:
    n = int(len(samples) / RATE * FPS)
    speech = find_speech(samples, FPS, n)
    print(f"--- {label}: {len(samples) / RATE:.1f} s, {int(speech.pause.sum())} of {n} frames in pauses")
    for seed in range(seeds):
        live = make_liveliness(settings(seed), n, FPS, samples)
        plain = make_liveliness(settings(seed, nods=False), n, FPS, samples)
        acc = live.accents
        peaks = curve_peaks(live.channels["browInnerUp"])
        t_peaks = peaks / FPS
        rel = np.array([(t_peaks[i] - acc.times)[np.argmin(np.abs(t_peaks[i] - acc.times))] for i in range(len(peaks))])
        nearest = np.array([np.argmin(np.abs(t - acc.times)) for t in t_peaks], dtype=np.int64)
        in_window = np.mean((rel >= WINDOW[0]) & (rel <= WINDOW[1])) if len(rel) else float("nan")
        rho = spearman(live.channels["browInnerUp"][peaks], acc.excursion_st[nearest]) if len(peaks) else float("nan")
        silent = np.mean(speech.pause[peaks]) if len(peaks) else float("nan")
        nod = live.head[:, 0] - plain.head[:, 0]
        nod_frames = curve_peaks(nod, floor=0.05)
        nod_rel = np.array([np.min(np.abs(f / FPS - acc.times)) for f in nod_frames])
        nods_near = np.mean(nod_rel <= 0.300) if len(nod_rel) else float("nan")
        found = ""
        if placed is not None:
            d = np.abs(acc.times[:, None] - placed.accent_times[None]).min(axis=0) if len(acc) else np.full(
                len(placed.accent_times), np.inf)
            d2 = np.abs(acc.times[:, None] - placed.accent_times[None]).min(axis=1) if len(acc) else np.zeros(0)
            found = (f" (placed {len(placed.accent_times)}: {100 * np.mean(d <= 0.05):.0f} % found within 50 ms; "
                     f"{100 * np.mean(d2 <= 0.05):.0f} % of those found are placed ones)")
        print(f"  seed {seed}: accents {len(acc)}{found}")
        print(f"    brows: {len(peaks)} raises, timing {100 * in_window:.0f} % within -300..+150 ms (target >= 70), "
              f"lead median {1000 * np.median(rel):.0f} ms, density {len(peaks) / max(len(acc), 1):.2f} raises per "
              f"accent (target <= 0.40), rho {rho:.2f} (target >= 0.3), in silence {100 * silent:.0f} % (target <= 10)")
        print(f"    nods: {len(nod_frames)}, {100 * nods_near:.0f} % within +-300 ms of an accent (target >= 70), "
              f"deepest {nod.max():.2f} deg")
    a, b, c = (make_liveliness(settings(s), n, FPS, samples) for s in (0, 0, 1))
    same = all(np.array_equal(a.channels[k], b.channels[k]) for k in a.channels) and np.array_equal(a.head, b.head)
    other = not np.array_equal(a.channels["browInnerUp"], c.channels["browInnerUp"])
    print(f"  determinism: seed 0 twice bit-identical: {same}; seed 1 differs: {other}")
    costs = []
    for _ in range(repeat):
        t = time.process_time()
        make_liveliness(settings(0), n, FPS, samples)
        costs.append(time.process_time() - t)
    t = time.process_time()
    track_pitch(samples, RATE)
    pitch_only = time.process_time() - t
    scale = 60.0 / (len(samples) / RATE)
    print(f"  cost: {statistics.median(costs) * scale:.3f} s CPU per 60 s (brows + nods + head motion, pitch "
          f"included; median of {repeat}; target <= 2), of which pitch tracking {pitch_only * scale:.3f} s; "
          f"load {Path('/proc/loadavg').read_text().split()[:3]}")


# ----------------------------------------------------------------------------- the pitch trackers


def _ours(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = track_pitch(x, RATE)
    return p.times, p.f0_hz


def _praat(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import parselmouth

    pitch = parselmouth.Sound(x, sampling_frequency=RATE).to_pitch_ac(time_step=0.01, pitch_floor=60.0,
                                                                       pitch_ceiling=500.0)
    return pitch.xs(), np.nan_to_num(pitch.selected_array["frequency"])


def _pyin(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import librosa

    f0, voiced, _ = librosa.pyin(x.astype(np.float32), fmin=60.0, fmax=500.0, sr=RATE, frame_length=1024,
                                 hop_length=160)
    return np.arange(len(f0)) * 0.01, np.where(voiced, np.nan_to_num(f0), 0.0)


def _harvest(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import pyworld

    f0, t = pyworld.harvest(x.astype(np.float64), RATE, f0_floor=60.0, f0_ceil=500.0, frame_period=10.0)
    return t, f0


def _dio(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import pyworld

    f0, t = pyworld.dio(x.astype(np.float64), RATE, f0_floor=60.0, f0_ceil=500.0, frame_period=10.0)
    return t, pyworld.stonemask(x.astype(np.float64), f0, t, RATE)


TRACKERS = {"track_pitch (Praat ac, our frames)": _ours, "Praat ac (parselmouth)": _praat,
            "WORLD Harvest (pyworld)": _harvest, "WORLD DIO+StoneMask (pyworld)": _dio, "librosa pYIN": _pyin}


def bench_trackers(seconds: float, repeat: int) -> None:
    voice = placed_voice(seconds, seed=3)
    speech = sample_speech(seconds)
    print(f"--- pitch trackers ({seconds:g} s clips, 10 ms frames, 60-500 Hz; cost per 60 s, CPU s, median of {repeat})")
    print("| tracker | cost / 60 s | gross > 50 c | median error | voicing recall | false voicing | "
          "sample speech: gross vs Praat |")
    print("|---|---|---|---|---|---|---|")
    reference = None
    try:
        reference = _praat(speech)
    except ImportError:
        pass
    for name, fn in TRACKERS.items():
        try:
            fn(voice.samples[:RATE])
        except ImportError as exc:
            print(f"| {name} | not installed ({exc.name}) | | | | | |")
            continue
        costs = []
        for _ in range(repeat):
            t0 = time.process_time()
            times, f0 = fn(voice.samples)
            costs.append(time.process_time() - t0)
        true = voice.f0_at(times)
        both = (true > 0) & (f0 > 0)
        err = np.abs(1200 * np.log2(f0[both] / true[both]))
        recall = both.sum() / max((true > 0).sum(), 1)
        false = ((true == 0) & (f0 > 0)).sum() / max((f0 > 0).sum(), 1)
        vs = ""
        if reference is not None:
            t_s, f_s = fn(speech)
            ref = np.interp(t_s, reference[0], reference[1])
            ok = (ref > 0) & (f_s > 0) & (np.interp(t_s, reference[0], (reference[1] > 0).astype(float)) == 1)
            vs = f"{100 * np.mean(np.abs(1200 * np.log2(f_s[ok] / ref[ok])) > 50):.1f} %"
        print(f"| {name} | {statistics.median(costs) * 60 / seconds:.3f} s | {100 * np.mean(err > 50):.2f} % | "
              f"{np.median(err):.1f} c | {100 * recall:.1f} % | {100 * false:.1f} % | {vs} |")
    print(f"load {Path('/proc/loadavg').read_text().split()[:3]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--trackers", action="store_true", help="compare the pitch trackers too")
    args = ap.parse_args()
    voice = placed_voice(args.seconds, seed=1)
    bench_clip("synthetic voice, accents placed", voice.samples, args.seeds, args.repeat, placed=voice)
    bench_clip("sample speech (espeak-ng, shared/assets)", sample_speech(args.seconds), args.seeds, args.repeat)
    if args.trackers:
        bench_trackers(args.seconds, args.repeat)


if __name__ == "__main__":
    main()
