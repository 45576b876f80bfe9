"""Moods on the ICT rig: the lip gap under every mood while speaking, the largest per-frame step in transitions,
and whether the 13 presets are told apart by the upper face of the rig output.

    .venv/bin/python bench/bench_moods.py [--seconds 20]

The speech is the oracle's two clips spliced with pauses (bench_liveliness.spliced_speech); the speech solve
is a stand-in (live/mood_measures.syllable_weights: the jaw opening per syllable, a bilabial closure every
0.75 s), since the checks have no trained network. Everything goes through what the CLI runs: make_liveliness
(mood, blinks, gaze) and Liveliness.onto_weights on the ICT rig's own 53 key names.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_liveliness import spliced_speech  # noqa: E402

from scantalk_addon.audio.pauses import find_speech  # noqa: E402
from scantalk_addon.live.layer import LivelinessSettings, make_liveliness  # noqa: E402
from scantalk_addon.live.mood_measures import lip_gap, lip_pair, nearest_centroid, syllable_weights  # noqa: E402
from scantalk_addon.live.mood_timeline import MoodChange, MoodSettings, largest_step  # noqa: E402
from scantalk_addon.live.moods import MOOD_NAMES, is_upper_face  # noqa: E402
from scantalk_addon.solve.names import arkit_name  # noqa: E402

FPS = 30.0
ICT = REPO.parent / "shared" / "testdata" / "ict_facekit" / "ict_face_arkit.npz"


def load_ict() -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    d = np.load(ICT)
    face = np.arange(*[int(x) for x in d["part_ranges"][list(d["part_names"]).index("face")]])
    return d["neutral"].astype(np.float64), d["deltas"].astype(np.float64), [str(n) for n in d["names"]], face


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    neutral, deltas, names, face = load_ict()
    audio = spliced_speech(args.seconds)
    n = int(args.seconds * FPS)
    speech = find_speech(audio, FPS, n)
    talk = ~speech.pause
    solved = syllable_weights(talk, FPS, names)
    pair = lip_pair(neutral, deltas, names, face)
    rest = float(lip_gap(neutral, deltas, np.zeros((1, len(names))), pair)[0])
    g0 = lip_gap(neutral, deltas, solved, pair)
    closed, opened = talk & (g0 <= rest + 0.01), talk & (g0 >= 5 * rest)
    print(f"ICT rig, {args.seconds:g} s of spliced speech at {FPS:g} fps: {talk.mean():.0%} speaking, "
          f"{closed.sum()} frames with closed lips, {opened.sum()} open; rest lip gap {rest * 10:.2f} mm "
          f"({len(pair[0])} upper / {len(pair[1])} lower midline vertices)")
    print("\nlip gap with the mood at intensity 1 / without it")
    print(f"{'mood':13s} {'closed (max)':>12s} {'open (min)':>10s} {'silence (mean)':>14s} {'step':>7s}")
    upper_cols = [i for i, nm in enumerate(names) if arkit_name(nm) and is_upper_face(arkit_name(nm))]
    train, test, worst_closed = {}, {}, 0.0
    t0 = time.perf_counter()
    for mood in MOOD_NAMES:
        mood_settings = MoodSettings((MoodChange(0.0, mood, 1.0),))
        live = make_liveliness(LivelinessSettings(mood=mood_settings), n, FPS, audio)
        g = lip_gap(neutral, deltas, live.onto_weights(solved, names), pair)
        worst_closed = max(worst_closed, float(np.max(g[closed] / g0[closed])))
        print(f"{mood:13s} {np.max(g[closed] / g0[closed]):12.3f} {np.min(g[opened] / g0[opened]):10.3f} "
              f"{np.mean(g[~talk] / g0[~talk]):14.3f} {largest_step(live.added):7.4f}")
        for seed, into in ((0, train), (1, test)):
            full = make_liveliness(LivelinessSettings(blinks=True, gaze=True, seed=seed, mood=mood_settings), n, FPS,
                                   audio)
            into[mood] = full.onto_weights(solved, names)[:, upper_cols]
    t_moods = time.perf_counter() - t0
    print(f"worst closed-lip ratio {worst_closed:.3f} (target <= 1.10)")

    # transitions: every pair of moods, intensities 0.5 / 1 / 1.5, transitions 0.1 / 0.5 / 2 s, in speech and not
    worst, worst_case = 0.0, None
    for transition in (0.1, 0.5, 2.0):
        for level in (0.5, 1.0, 1.5):
            changes = tuple(MoodChange(1.2 * i, m, level) for i, m in enumerate(MOOD_NAMES + MOOD_NAMES[::-1]))
            for speaking in (None, talk[:n]):
                frames = int(1.2 * len(changes) * FPS) + 60
                mask = None if speaking is None else np.resize(speaking, frames)
                from scantalk_addon.live.mood_timeline import mood_layer

                step = largest_step(mood_layer(MoodSettings(changes, transition), frames, FPS, mask))
                if step > worst:
                    worst, worst_case = step, (transition, level, "speech" if speaking is not None else "silence")
    print(f"\nlargest per-frame step over 26 changes x transitions 0.1/0.5/2 s x intensities 0.5/1/1.5, in "
          f"speech and silence: {worst:.4f} at 30 fps (target <= 0.05; at transition {worst_case[0]:g} s, "
          f"intensity {worst_case[1]:g}, {worst_case[2]})")

    # separability: centroids of the upper-face weights from seed 0's clip, seed 1's frames classified
    picked = nearest_centroid(train, test)
    frame_acc = np.mean([np.mean(picked[m] == m) for m in MOOD_NAMES])
    means = nearest_centroid(train, {m: test[m].mean(axis=0, keepdims=True) for m in MOOD_NAMES})
    own = sum(means[m][0] == m for m in MOOD_NAMES)
    cents = np.stack([train[m].mean(0) for m in MOOD_NAMES])
    dist = np.linalg.norm(cents[:, None] - cents[None], axis=2)
    np.fill_diagonal(dist, np.inf)
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    print(f"\nseparability (upper-face weights of the rig output, {len(upper_cols)} keys, blinks and gaze on, "
          f"seed 0 centroids, seed 1 frames): clip means nearest their own centroid {own}/13; frames "
          f"{frame_acc:.1%}; closest pair {MOOD_NAMES[i]} / {MOOD_NAMES[j]} at {dist[i, j]:.3f}")
    for m in MOOD_NAMES:
        wrong = picked[m][picked[m] != m]
        if len(wrong):
            labels, counts = np.unique(wrong, return_counts=True)
            print(f"  {m}: {len(wrong)} frames read as " + ", ".join(f"{lab} ({c})" for lab, c in zip(labels, counts)))
    print(f"\nmood layers for 13 moods x 3 clips: {t_moods:.2f} s; load {open('/proc/loadavg').read().split()[:3]}")


if __name__ == "__main__":
    main()
