"""A manifest row's liveliness cells: one column per liveliness option, as `animate` and the add-on take them.

    mesh,audio,output,blinks,blink_interval,gaze,head_motion,seed,jaw_follow,brows,brow_strength,nods,nod_strength
    anna.ply,0001.wav,anna_0001.pc2,,,,,,anna_lower_teeth.npy,,,,

Empty cells mean the default (off; seed 0; interval 3.5 s; strengths 1). Yes/no cells take 1/0, true/false,
yes/no, on/off. Each row is checked by the same engine checks as the command line's flags (live/options.py),
so a bad value is that row's error and the other rows run. The CLI batch writes vertex caches, where only the
jaw follow (a .npy of vertex indices, relative to the manifest) has something to move: blinks, gaze, head
motion, brows and nods drive a rig's own keys and the head's rotation, so a mesh row asking for them gets the
CLI's own error. A row with a rig (the `rig` column) solves onto keys, so it carries every part but the jaw
follow, and the mood columns too (as `animate --rig` does). The Blender batch (tools/batch_animate.py) hands them to the operator, which keys them on the
object (jaw_follow: the name of its vertex group).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from ..errors import ScanTalkError

#: the liveliness columns, in the order the README lists them
LIVELINESS_COLUMNS = ("blinks", "blink_interval", "gaze", "head_motion", "seed", "jaw_follow", "brows",
                      "brow_strength", "nods", "nod_strength")
_FLAGS = ("blinks", "gaze", "head_motion", "brows", "nods")
_NUMBERS = {"blink_interval": float, "brow_strength": float, "nod_strength": float, "seed": int}
_YES, _NO = ("1", "true", "yes", "on", "y"), ("0", "false", "no", "off", "n", "")
#: the mood columns, which a mesh manifest's rig rows carry here (manifest.py reads them for Blender manifests)
MOOD_COLUMNS = ("mood", "moods", "mood_transition")
#: the parts that need a rig output (everything but the jaw follow)
RIG_PARTS = ("blinks", "gaze", "head_motion", "brows", "nods")


def parse_cells(rec: dict[str, str], base: Path, source: str,
                with_moods: bool = False) -> tuple[dict[str, Any], list[str]]:
    """({option: value} for the non-empty cells, problems) of one row; values checked like the CLI's flags.
    `with_moods`: the row is a mesh manifest's rig row, whose mood cells (mood, moods, mood_transition) are
    taken as `animate --rig --mood/--moods/--mood-transition` takes them."""
    live: dict[str, Any] = {}
    problems: list[str] = []
    for col in MOOD_COLUMNS if with_moods else ():
        text = rec.get(col, "").strip()
        if not text:
            continue
        if col == "mood_transition":
            try:
                live[col] = float(text)
            except ValueError:
                problems.append(f"{col} {text!r} is not a number")
        else:
            live[col] = text if col == "mood" else str(_path(base, text))
    for col in LIVELINESS_COLUMNS:
        text = rec.get(col, "").strip()
        if not text:
            continue
        if col in _FLAGS:
            if text.lower() not in _YES + _NO:
                problems.append(f"{col} {text!r} is not yes or no (1/0, true/false)")
                continue
            live[col] = text.lower() in _YES
        elif col in _NUMBERS:
            try:
                live[col] = _NUMBERS[col](text)
            except ValueError:
                problems.append(f"{col} {text!r} is not a{' whole' if col == 'seed' else ''} number")
        else:  # jaw_follow: a .npy beside the manifest (mesh batch) or a vertex group (Blender batch)
            live[col] = text if source == "blend" else str(_path(base, text))
    if not problems and live:
        try:
            check(live)
        except ScanTalkError as exc:
            problems.append(str(exc))
    return live, problems


def _path(base: Path, text: str) -> Path:
    p = Path(os.path.expanduser(text))
    return p if p.is_absolute() else (base / p).resolve()


def namespace(live: dict[str, Any]) -> argparse.Namespace:
    """The row's cells as `animate`'s liveliness flags would parse them (defaults where empty)."""
    from ..live.blinks import BlinkSettings
    from ..live.brows import BrowSettings
    from ..live.nods import NodSettings

    return argparse.Namespace(blinks=live.get("blinks", False), gaze=live.get("gaze", False),
                              head_motion=live.get("head_motion", False), seed=live.get("seed", 0),
                              blink_interval=live.get("blink_interval", BlinkSettings().interval_s),
                              jaw_follow=live.get("jaw_follow"), brows=live.get("brows", False),
                              brow_strength=live.get("brow_strength", BrowSettings().strength),
                              nods=live.get("nods", False), nod_strength=live.get("nod_strength", NodSettings().strength),
                              mood=live.get("mood"), moods=live.get("moods"), mood_transition=live.get("mood_transition"))


def check(live: dict[str, Any]) -> None:
    """LivelinessError for values the CLI would refuse (the interval, the seed, the strengths, nods alone)."""
    from ..live.options import settings_from

    settings_from(namespace(live), rig_output=True)  # the values; whether the output can carry them is the caller's


def vertex_output_problem(live: dict[str, Any]) -> str | None:
    """Why a vertex-cache row cannot carry its liveliness (the CLI's own message), or None."""
    from ..live.options import settings_from

    try:
        settings_from(namespace(live), rig_output=False)
    except ScanTalkError as exc:
        return str(exc)
    return None
