"""Benchmark of the liveliness layer (issue 20): every target it has, measured and printed.

    .venv/bin/python bench/bench_liveliness.py [--seconds 60] [--interval 3.5] [--seeds 5]

The speech is the oracle's two 16 kHz clips, spliced (a, silence, b, silence, ...) to `--seconds` with
silences of 0.6-1.6 s and a little noise in them, so the clip has phrases and pauses. Printed:
* determinism: the same seed twice (bit-identical curves), another seed (different);
* blinks over the clip, per seed: the mean interval against the setting, the shortest blink against
  closing + opening (from the start times and from the per-frame curve), the share starting in a pause;
* lips: on the ICT rig, the largest move of any vertex of the skin in the mouth box (align/mouth.py, the
  box every training head's mouth lies in) when blinks and gaze are laid over the solved weights (here: zero weights, then jawOpen 0.5);
* head: the largest angle per axis against its cap, the clip's mean, the RMS in the pauses over that in speech;
* shells: the ICT head placed whole with its inner shells found and left out, against its skin alone;
* jaw follow through the rig: the same skin motion solved onto ICT's keys (issue 19's solve), the teeth
  placed by the solved weights times the rig's offsets, against where the rig's jawOpen puts them;
* jaw follow by fit: ICT with teeth and tongue removed from every key, jawOpen 0 -> 1 -> 0 over 60
  frames on the skin; the followed lower teeth and tongue against where the rig's jawOpen puts them
  (per-frame mean error over their mean motion), the rigidity, the angle reached; the plain rigid chin
  fit and the hinge with its pivot prior moved 1 cm, for comparison.
"""

from __future__ import annotations

import argparse
import sys
import time
import wave
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scantalk_addon.align.headfit import fit_head  # noqa: E402
from scantalk_addon.align.mouth import MOUTH_FRONT_Z_M, MOUTH_HALF_WIDTH_M, MOUTH_Y_RANGE_M  # noqa: E402
from scantalk_addon.audio.pauses import pause_runs  # noqa: E402
from scantalk_addon.live import jaw_follow  # noqa: E402
from scantalk_addon.live.blinks import BlinkSettings  # noqa: E402
from scantalk_addon.live.layer import LivelinessSettings, make_liveliness  # noqa: E402
from scantalk_addon.mesh.shells import find_shells  # noqa: E402

SHARED = REPO.parent / "shared"
FPS = 30.0


def read_wav(path: Path) -> np.ndarray:
    with wave.open(str(path), "rb") as w:
        return np.frombuffer(w.readframes(w.getnframes()), dtype=np.int16) / 32768.0


def spliced_speech(seconds: float, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    clips = [read_wav(SHARED / "oracle" / n) for n in ("speech_a_16k.wav", "speech_b_16k.wav")]
    parts, total, k = [], 0, 0
    while total < seconds * 16000:
        parts.append(clips[k % 2])
        gap = int(rng.uniform(0.6, 1.6) * 16000)
        parts.append(rng.standard_normal(gap) * 1e-3)
        total += len(clips[k % 2]) + gap
        k += 1
    return np.concatenate(parts)[: int(seconds * 16000)]


def ict_head() -> dict:
    data = np.load(SHARED / "testdata" / "ict_facekit" / "ict_face_arkit.npz")
    counts, corners = data["poly_counts"].astype(np.int64), data["poly_indices"].astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    fans = [np.stack([corners[starts[counts == n]], corners[starts[counts == n] + j],
                      corners[starts[counts == n] + j + 1]], axis=1)
            for n in np.unique(counts) for j in range(1, n - 1)]
    return {"neutral": data["neutral"].astype(np.float64), "triangles": np.concatenate(fans),
            "names": [str(n) for n in data["names"]], "deltas": data["deltas"].astype(np.float64),
            "parts": {str(n): (int(a), int(b)) for n, (a, b) in zip(data["part_names"], data["part_ranges"])}}


def curve_runs(curve: np.ndarray) -> list[tuple[int, int]]:
    return pause_runs(curve > 0)


def bench_curves(args: argparse.Namespace, speech: np.ndarray) -> None:
    n = int(args.seconds * FPS)
    blink = BlinkSettings(interval_s=args.interval)
    make = lambda seed: make_liveliness(LivelinessSettings(True, True, True, seed, blink), n, FPS, speech)  # noqa: E731
    a, b, c = make(0), make(0), make(1)
    same = all(np.array_equal(a.channels[k], b.channels[k]) for k in a.channels) and np.array_equal(a.head, b.head)
    other = any(not np.array_equal(a.channels[k], c.channels[k]) for k in a.channels) and not np.array_equal(a.head, c.head)
    print(f"determinism: seed 0 twice bit-identical: {same}; seed 1 differs: {other}")
    print(f"pauses found in the {args.seconds:g} s clip: {len(a.pauses)} ({sum(e - s for s, e in a.pauses):.1f} s)")
    print(f"blinks (interval {args.interval} s, closing+opening {blink.closing_s + blink.opening_s:.2f} s, "
          f"blink {blink.length_s:.2f} s):")
    for seed in range(args.seeds):
        live = make(seed)
        s = live.blink_starts
        in_pause = np.mean([any(p0 <= t < p1 for p0, p1 in live.pauses) for t in s])
        runs = curve_runs(live.channels["eyeBlinkLeft"])
        shortest_curve = min((e - st + 1) / FPS for st, e in runs)
        no_pause = make_liveliness(LivelinessSettings(blinks=True, seed=seed, blink=BlinkSettings(
            interval_s=args.interval, in_pauses=False)), n, FPS, speech).blink_starts
        print(f"  seed {seed}: {len(s)} blinks, mean interval {np.diff(s).mean():.3f} s "
              f"({100 * (np.diff(s).mean() / args.interval - 1):+.1f} %; without pause placement "
              f"{100 * (np.diff(no_pause).mean() / args.interval - 1):+.1f} %), shortest gap {np.diff(s).min():.2f} s, "
              f"shortest blink in the curve {shortest_curve:.3f} s, in a pause {100 * in_pause:.0f} %")
    print("head motion (caps pitch/yaw/roll " + "/".join(f"{x:g}" for x in LivelinessSettings().head.caps()) + " deg):")
    pause_frames = np.zeros(n, dtype=bool)
    for p0, p1 in a.pauses:
        pause_frames[int(np.ceil(p0 * FPS)):int(np.ceil(p1 * FPS))] = True
    for seed in range(args.seeds):
        h = make(seed).head
        rms_pause = np.sqrt((h[pause_frames] ** 2).mean(axis=0))
        rms_speech = np.sqrt((h[~pause_frames] ** 2).mean(axis=0))
        print(f"  seed {seed}: max |angle| {np.round(np.abs(h).max(axis=0), 3)}, mean {np.round(h.mean(axis=0), 6)}, "
              f"RMS pause/speech {np.round(rms_pause / rms_speech, 3)}")


def bench_lips(head: dict, speech: np.ndarray, fit_mask: np.ndarray) -> None:
    v, d, names = head["neutral"], head["deltas"], head["names"]
    net = fit_head(v, head["triangles"], fit_mask.astype(float)).transform.to_network(v)
    mouth = fit_mask & (np.abs(net[:, 0]) <= MOUTH_HALF_WIDTH_M) & (net[:, 1] >= MOUTH_Y_RANGE_M[0]) \
        & (net[:, 1] <= MOUTH_Y_RANGE_M[1]) & (net[:, 2] >= MOUTH_FRONT_Z_M)  # the skin in the mouth box
    n = int(10 * FPS)
    live = make_liveliness(LivelinessSettings(blinks=True, gaze=True, seed=0), n, FPS, speech[: 10 * 16000])
    for label, base in (("zero weights", 0.0), ("jawOpen 0.5", 0.5)):
        w0 = np.zeros((n, len(names)))
        w0[:, names.index("jawOpen")] = base
        w1 = live.onto_weights(w0, names)
        moved = np.einsum("tk,kv->tv", w1 - w0, np.linalg.norm(d[:, mouth], axis=2))  # upper bound per vertex
        exact = np.abs(np.einsum("tk,kvi->tvi", (w1 - w0)[::10], d[:, mouth])).max()
        print(f"lips ({label}): mouth-region skin vertices {int(mouth.sum())}, largest move from blinks and gaze "
              f"{exact * 10:.5f} mm (bound over every frame {moved.max() * 10:.5f} mm; ICT is in cm)")


def bench_shells(head: dict) -> np.ndarray:
    v, f = head["neutral"], head["triangles"]
    t = time.perf_counter()
    shells = find_shells(v, f)
    took = time.perf_counter() - t
    skin = np.zeros(len(v))
    skin[: head["parts"]["head_and_neck"][1]] = 1.0
    fits = {"skin alone": fit_head(v, f, skin), "whole, inner shells out": fit_head(v, f, shells.fit_mask.astype(float))}
    try:
        fits["whole, as it is"] = fit_head(v, f)
    except Exception as exc:  # noqa: BLE001 - printed: the whole head may be refused
        print(f"shells: the whole head as it is: {exc}")
    a = fits["skin alone"].transform
    pts = v[skin > 0]
    print(f"shells: found in {took:.2f} s: {shells.describe()}")
    for label, fit in fits.items():
        b = fit.transform
        off = 1000 * np.linalg.norm(a.to_network(pts) - b.to_network(pts), axis=1).mean()
        ang = np.degrees(np.arccos(np.clip((np.trace(a.rotation.T @ b.rotation) - 1) / 2, -1, 1)))
        print(f"  {label:24s} confidence {fit.confidence:.3f}, scale {b.scale:.5g}, vs skin alone: "
              f"mean face offset {off:.3f} mm, {ang:.3f} deg")
    return shells.fit_mask


def bench_jaw(head: dict, fit_mask: np.ndarray) -> None:
    v, f, d, names, parts = head["neutral"], head["triangles"], head["deltas"], head["names"], head["parts"]
    jaw = d[names.index("jawOpen")]
    inner = np.zeros(len(v), dtype=bool)
    for p in ("teeth", "gums_and_tongue"):
        inner[slice(*parts[p])] = True
    followed = np.flatnonzero(inner & (np.linalg.norm(jaw, axis=1) > 1e-3))  # lower teeth, tongue
    skin_only = np.where(inner[:, None], 0.0, jaw)
    w = np.concatenate([np.linspace(0, 1, 31), np.linspace(1, 0, 31)[1:-1]])
    frames = v[None] + w[:, None, None] * skin_only[None]
    rig = v[None, followed] + w[:, None, None] * jaw[None, followed]
    own = np.linalg.norm(rig - v[None, followed], axis=2).mean(axis=1)
    to_net = fit_head(v, f, fit_mask.astype(float)).transform
    moving = own > 0

    def report(label: str, placed: np.ndarray) -> None:
        err = np.linalg.norm(placed - rig, axis=2).mean(axis=1)
        ratio = err[moving] / own[moving]
        rot, trans = jaw_follow.chin_rigid(v[followed], placed, np.arange(len(followed)))
        rigid = np.einsum("tij,nj->tni", rot, v[followed]) + trans[:, None]
        off_rigid = np.linalg.norm(rigid - placed, axis=2).max() * 10
        turn = np.degrees(np.arccos(np.clip((np.trace(rot, axis1=1, axis2=2) - 1) / 2, -1, 1))).max()
        print(f"  {label:34s} error / own motion: mean {ratio.mean():.3f}, worst frame {ratio.max():.3f}; "
              f"from rigid {off_rigid:.2e} mm; turns {turn:.1f} deg")

    t = time.perf_counter()
    motion = jaw_follow.fit_jaw(v, frames, to_net, candidates=fit_mask)
    took = time.perf_counter() - t
    rot, _ = jaw_follow.chin_rigid(v[followed], rig, np.arange(len(followed)))
    bone = np.degrees(np.arccos(np.clip((np.trace(rot, axis1=1, axis2=2) - 1) / 2, -1, 1))).max()
    print(f"jaw follow by fit ({len(followed)} followed vertices, 60 frames, fit {1000 * took:.0f} ms; "
          f"the rig's own teeth turn {bone:.1f} deg):")
    report("hinge + slide (fit_jaw)", jaw_follow.follow(frames, v, followed, motion)[:, followed])
    net = to_net.to_network(v)
    box = fit_mask & (net[:, 1] < jaw_follow.CHIN_BELOW_Y_M) & (np.abs(net[:, 0]) < jaw_follow.CHIN_HALF_WIDTH_M) \
        & (net[:, 2] > jaw_follow.CHIN_FRONT_Z_M)
    rot, trans = jaw_follow.chin_rigid(v, frames, np.flatnonzero(box))
    report("plain rigid fit of the chin box", np.einsum("tij,nj->tni", rot, v[followed]) + trans[:, None])
    prior = jaw_follow.JAW_PIVOT_M.copy()
    for shift in ((0, 0.01, 0), (0, -0.01, 0), (0, 0, 0.01), (0, 0, -0.01)):
        jaw_follow.JAW_PIVOT_M = prior + shift
        try:
            moved = jaw_follow.follow(frames, v, followed, jaw_follow.fit_jaw(v, frames, to_net, candidates=fit_mask))
        finally:
            jaw_follow.JAW_PIVOT_M = prior
        report(f"pivot prior moved {tuple(int(100 * s) for s in shift)} cm", moved[:, followed])
    # through the rig: the skin (the network's region) solved onto ICT's own keys, the teeth by their offsets
    from scantalk_addon.solve.solver import Rig, solve

    weights = np.zeros((len(w), len(names)))
    weights[:, names.index("jawOpen")] = w
    skin = find_shells(v, f).network_weights
    t = time.perf_counter()
    solved = solve(Rig.from_arrays(v, d, names), frames, 30.0, region=skin)
    took = time.perf_counter() - t
    by_rig = jaw_follow.rig_positions(v, d, solved.weights, followed)
    err = np.linalg.norm(by_rig - rig, axis=2).mean(axis=1)
    print(f"jaw follow through the rig (the skin solved onto its keys in {took:.2f} s): teeth error / own motion "
          f"mean {(err[moving] / own[moving]).mean():.4f}, worst frame {(err[moving] / own[moving]).max():.4f}; "
          f"solved jawOpen peak {solved.weights[:, names.index('jawOpen')].max():.3f} (driven 1.0)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--interval", type=float, default=3.5)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    speech = spliced_speech(args.seconds)
    bench_curves(args, speech)
    head = ict_head()
    mask = bench_shells(head)
    bench_lips(head, speech, mask)
    bench_jaw(head, mask)


if __name__ == "__main__":
    main()
