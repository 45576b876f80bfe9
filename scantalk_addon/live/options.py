"""The liveliness options of the command line (`animate --blinks --gaze --head-motion --jaw-follow FILE --seed N
--brows --nods`).

Kept here, beside what they drive, so cli.py only hooks them in. All are off by default. Blinks and gaze
drive a rig's own keys and head motion is the head's rotation, not its vertices, so they need a rig
output (`--rig RIG` with a .json/.csv/.glb output, issue 19's solve): there they become more weights and
the Live Link head and eye columns. On a vertex output (.npy, .pc2, a folder, compact) there are no keys
to drive and baking a rotation into the vertices would move the lips, so they are refused with a line
saying so, before any compute. `--jaw-follow FILE` (a .npy of vertex indices: lower teeth, tongue) works
on every output: those vertices follow the jaw fitted from the result's chin (live/jaw_follow.py).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from ..errors import LivelinessError
from ..mesh.region import read_vertex_file
from .blinks import BlinkSettings
from ..solve.names import match_rig
from .brows import BrowSettings
from .jaw_follow import fit_jaw, follow
from .layer import Liveliness, LivelinessSettings, keys_for, make_liveliness
from .mood_timeline import TRANSITION_DEFAULT_S, TRANSITION_RANGE, MoodSettings, check_transition, combine, load_moods, \
    parse_mood
from .moods import MOOD_NAMES, signature
from .nods import NodSettings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The liveliness flags, in their own group of `animate`'s help."""
    g = parser.add_argument_group("liveliness (off by default; blinks, gaze and head motion need --rig)")
    g.add_argument("--blinks", action="store_true",
                   help="blink on the rig's eyeBlink keys, seeded, placed in the speech pauses")
    g.add_argument("--blink-interval", type=float, default=BlinkSettings().interval_s, metavar="S",
                   help=f"mean seconds between blinks (default: {BlinkSettings().interval_s:g})")
    g.add_argument("--gaze", action="store_true", help="small eye saccades on the rig's eyeLook keys")
    g.add_argument("--head-motion", action="store_true",
                   help="head pitch, yaw and roll that follow the voice (the Live Link head columns)")
    g.add_argument("--jaw-follow", metavar="FILE", default=None,
                   help="a .npy of vertex indices (lower teeth, tongue) that follow the jaw, rigidly")
    g.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the blinks, gaze and head motion: the same seed, the same curves (default: 0)")
    add_mood_arguments(g)
    add_prosody_arguments(g)
    parser.add_argument("--keep-inner-shells", action="store_true",
                        help="animate every shell: by default the ones an outside viewer never sees (teeth, tongue, "
                             "sockets, lashes, tear strips) are left out of --align auto, and out of the network "
                             "on a production head (separate teeth, tongue, gums); other meshes run whole, as "
                             "the official code does")


# --- moods (issue 26): --mood NAME[:INTENSITY], --moods FILE.json, --mood-transition S -------------------------
def add_mood_arguments(g) -> None:
    """The mood flags (live/moods.py presets, live/mood_timeline.py over time)."""
    g.add_argument("--mood", metavar="NAME[:I]", default=None,
                   help=f"the clip's mood from the start, intensity I in 0-1.5 (default 1): {', '.join(MOOD_NAMES)}")
    g.add_argument("--moods", metavar="FILE", default=None,
                   help='timed mood changes: a JSON list of {"time": s, "mood": name, "intensity": 0-1.5}, in time order')
    g.add_argument("--mood-transition", type=float, default=None, metavar="S",
                   help=f"seconds a change of mood takes, {TRANSITION_RANGE[0]:g}-{TRANSITION_RANGE[1]:g} "
                        f"(default: {TRANSITION_DEFAULT_S:g}; stretched where a change is too large for it)")


def mood_from(args: argparse.Namespace) -> MoodSettings | None:
    """The moods the flags ask for, checked (LivelinessError), or None."""
    mood, moods, transition = getattr(args, "mood", None), getattr(args, "moods", None), getattr(args, "mood_transition", None)
    if transition is not None:
        check_transition(transition)
    if mood is None and moods is None:
        return None
    changes = combine(None if mood is None else parse_mood(mood), () if moods is None else load_moods(moods))
    return MoodSettings(changes, TRANSITION_DEFAULT_S if transition is None else float(transition)).checked()
# --- prosody (issue 26): --brows [--brow-strength S], --nods [--nod-strength S] (nods need --head-motion) -------
def add_prosody_arguments(g) -> None:
    """The flags of the brow raises and nods that follow the voice's pitch accents (live/brows.py, live/nods.py)."""
    g.add_argument("--brows", action="store_true",
                   help="raise the brows (browInnerUp, browOuterUp) just before some pitch accents, seeded")
    g.add_argument("--brow-strength", type=float, default=BrowSettings().strength, metavar="S",
                   help=f"height of the brow raises, 0-2 (default: {BrowSettings().strength:g})")
    g.add_argument("--nods", action="store_true",
                   help="small head nods on pitch accents, in the head's pitch (needs --head-motion)")
    g.add_argument("--nod-strength", type=float, default=NodSettings().strength, metavar="S",
                   help=f"depth of the nods, 0-2 (default: {NodSettings().strength:g})")


def prosody_from(args: argparse.Namespace) -> dict:
    """The LivelinessSettings fields of the prosody flags, checked (LivelinessError, before any compute)."""
    brows, nods = bool(getattr(args, "brows", False)), bool(getattr(args, "nods", False))
    brow = BrowSettings(strength=getattr(args, "brow_strength", BrowSettings().strength))
    nod = NodSettings(strength=getattr(args, "nod_strength", NodSettings().strength))
    try:
        brow.checked()
    except LivelinessError:
        raise LivelinessError(f"--brow-strength must be from 0 to 2, got {brow.strength:g}") from None
    try:
        nod.checked()
    except LivelinessError:
        raise LivelinessError(f"--nod-strength must be from 0 to 2, got {nod.strength:g}") from None
    if nods and not getattr(args, "head_motion", False):
        raise LivelinessError("--nods go on the head motion's pitch: add --head-motion")
    return {"brows": brows, "nods": nods, "brow": brow, "nod": nod}


def settings_from(args: argparse.Namespace, rig_output: bool) -> LivelinessSettings:
    """The settings the flags ask for, checked; LivelinessError when they need a rig output and there is none."""
    settings = LivelinessSettings(blinks=args.blinks, gaze=args.gaze, head_motion=args.head_motion, seed=args.seed,
                                  blink=BlinkSettings(interval_s=args.blink_interval), mood=mood_from(args),
                                  **prosody_from(args))
    if settings.blinks:
        settings.blink.checked()
    if args.seed < 0:
        raise LivelinessError(f"--seed must be 0 or more, got {args.seed}")
    asked = [flag for flag, on in (("--blinks", args.blinks), ("--gaze", args.gaze),
                                   ("--head-motion", args.head_motion),
                                   ("--mood/--moods", settings.mood is not None), ("--brows", settings.brows),
                                   ("--nods", settings.nods)) if on]
    if asked and not rig_output:
        raise LivelinessError(f"{', '.join(asked)} drive a rig's own keys and the head's rotation, not vertices: "
                              "animate with --rig RIG (shape keys named eyeBlink..., eyeLook...) and a .json, .csv "
                              "or .glb output; for a vertex cache, key them in Blender (the Liveliness box)")
    return settings


def check_rig_keys(settings: LivelinessSettings, key_names: list[str] | tuple[str, ...],
                   mapping: dict[str, str | None] | None = None) -> None:
    """LivelinessError when blinks or gaze are asked for and the rig lacks their keys (before any compute)."""
    found = keys_for(key_names, mapping)
    if settings.blinks and not found["blinks"]:
        raise LivelinessError("--blinks: the rig has no eyeBlink keys for both eyes (eyeBlinkLeft/Right, "
                              "eyeBlink_L/_R, ...); name them so or give a --map, or leave --blinks out")
    if settings.gaze and not found["gaze"]:
        raise LivelinessError("--gaze: the rig has no eyeLook keys (eyeLookInLeft, eyeLookUp_L, ...); "
                              "name them so or give a --map, or leave --gaze out")
    if settings.mood is not None:
        found = match_rig(list(key_names), mapping).channel_keys()
        wanted = {k for c in settings.mood.changes for k in signature(c.mood, 1.0)}
        if wanted and not wanted & set(found):
            raise LivelinessError("--mood: the rig has none of the moods' keys (browInnerUp, mouthSmileLeft, "
                                  "cheekSquint_L, ...); name them after ARKit or give a --map, or leave the mood out")
    if settings.brows and not found["brows"]:
        raise LivelinessError("--brows: the rig has no brow keys (browInnerUp, browOuterUpLeft, browInnerUp_L, ...); "
                              "name them so or give a --map, or leave --brows out")


def for_rig(settings: LivelinessSettings, key_names: list[str] | tuple[str, ...], n_frames: int, fps: float,
            samples: np.ndarray | None, mapping: dict[str, str | None] | None = None) -> Liveliness | None:
    """The curves for a rig output, or None when nothing is asked; LivelinessError when the rig lacks the keys."""
    if not settings.anything:
        return None
    check_rig_keys(settings, key_names, mapping)
    return make_liveliness(settings, n_frames, fps, samples)


def load_followed(path: str | os.PathLike[str], n_vertices: int) -> np.ndarray:
    """The --jaw-follow file as vertex indices (a .npy of indices or a per-vertex bool mask), read by the same
    checked loader as --region (mesh/region.read_vertex_file)."""
    arr = read_vertex_file(path, n_vertices, "--jaw-follow", "vertex group", LivelinessError)
    if arr.dtype.kind == "f":
        raise LivelinessError(f"--jaw-follow {path}: the followed vertices move rigidly, so give vertex indices "
                              f"(integers) or a bool mask, not {arr.dtype} weights")
    if arr.dtype == bool:
        arr = np.flatnonzero(arr)
        if len(arr) == 0:
            raise LivelinessError(f"--jaw-follow {path}: the mask selects no vertex; mark the lower teeth and tongue")
    return np.unique(arr.astype(np.int64))


def jaw_followed(frames: np.ndarray, rest: np.ndarray, followed: np.ndarray, to_network) -> np.ndarray:
    """`frames` with the followed vertices carried by the jaw fitted from the rest of the result."""
    candidates = np.ones(len(rest), dtype=bool)
    candidates[followed] = False
    return follow(frames, rest, followed, fit_jaw(rest, frames, to_network, candidates=candidates))
