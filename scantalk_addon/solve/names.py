"""ARKit-52 shape names across the conventions rigs use, and what a rig's key names say about each key.

Why: an artist's rig names its keys after whichever tool made it: `eyeBlinkLeft` (Apple's ARKit docs),
`EyeBlinkLeft` (Live Link Face, Audio2Face), `eyeBlink_L` / `eyeBlink.L` / `eyeBlink_l` (Meta, Faceit, the
ICT Face Model), with prefixes (`blendShape1.eyeBlinkLeft`, `AK_12_EyeBlinkLeft`), in any case. The solver
needs three things from those names: which ARKit channel a key feeds (for the exports), which keys are left
and right mirrors of one another (the symmetry term) and which keys never fire together (jawLeft and
jawRight). Pure stdlib: operators/ and ui/ import this module inside Blender.

Public API (stable; issue 20's liveliness layer finds blink keys through it):

- `ARKIT_NAMES`: the 52 ARKit names (`eyeBlinkLeft` ... `tongueOut`) in ARKit's / Live Link Face's order.
- `LIVE_LINK_NAMES`: the same in Live Link's spelling (`EyeBlinkLeft` ...), same order.
- `HEAD_AND_EYE_COLUMNS`: the 9 head and eye columns a Live Link Face CSV carries after the 52.
- `arkit_name(key_name) -> str | None`: the ARKit channel a key feeds, or None. A key that is one half of an
  unsided ARKit shape (`browInnerUp_L`, `cheekPuff_R`) feeds that shape (`browInnerUp`).
- `key_side(key_name) -> "L" | "R" | None`: the side a name says (`_L`, `.R`, `Left`, ...).
- `match_rig(names, mapping=None) -> RigMatch`: per key its ARKit name (or None) and side, the left/right
  mirror pairs (also between keys with no ARKit name: `smirk_L`/`smirk_R`) and the exclusive pairs.
  `mapping` ({key name: ARKit name in any convention, or None for "no ARKit name"}) overrides or completes
  what the names say; a mapping naming a key the rig lacks, or a value that is no ARKit name, is refused.
- `load_mapping(path) -> dict`: a mapping from a JSON file (`{"Key name": "jawOpen", "Other": null}`).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import RigError

ARKIT_NAMES: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose",
    "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
    "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut",
)
LIVE_LINK_NAMES: tuple[str, ...] = tuple(n[0].upper() + n[1:] for n in ARKIT_NAMES)
HEAD_AND_EYE_COLUMNS: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)

# jawLeft/jawRight and mouthLeft/mouthRight are directions, not sides: mirror images of each other that never
# fire together, so they are exclusive rather than symmetric. The same holds for one eye looking in and out,
# or up and down.
_EXCLUSIVE_ARKIT: tuple[tuple[str, str], ...] = (
    ("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"),
    ("eyeLookInLeft", "eyeLookOutLeft"), ("eyeLookInRight", "eyeLookOutRight"),
    ("eyeLookUpLeft", "eyeLookDownLeft"), ("eyeLookUpRight", "eyeLookDownRight"),
)
_DIRECTIONS = {name for pair in _EXCLUSIVE_ARKIT[:2] for name in pair}

_BY_LOWER = {n.lower(): n for n in ARKIT_NAMES}
# The longest names first, so `mouthSmileLeft` is tried before any shorter name it might end with.
_LOWER_LONGEST_FIRST = sorted(_BY_LOWER, key=len, reverse=True)
_SIDE_WORDS = {"l": "L", "left": "L", "r": "R", "right": "R"}
_SEPARATED_SIDE = re.compile(r"^(.*?)[\s._\-]+(l|r|left|right)$", re.IGNORECASE)
_CAMEL_SIDE = re.compile(r"^(.*[a-z0-9])(L|R|Left|Right|LEFT|RIGHT)$")


@dataclass(frozen=True)
class _Words:
    """A name folded to lower-case letters and digits, with where each word of the original began."""

    text: str
    starts: frozenset[int]


def _fold(name: str) -> _Words:
    """Fold `name` so conventions compare equal; word starts come from separators, case and digits."""
    text: list[str] = []
    starts = {0}
    previous = ""
    for ch in name:
        if not ch.isalnum():
            starts.add(len(text))
        else:
            if previous and ((previous.islower() and ch.isupper()) or (previous.isdigit() != ch.isdigit())):
                starts.add(len(text))
            text.append(ch.lower())
        previous = ch if ch.isalnum() else ""
    return _Words("".join(text), frozenset(starts))


def _ends_with_arkit(words: _Words, end: int) -> str | None:
    """The ARKit name that `words.text[:end]` ends with at a word start, or None."""
    head = words.text[:end]
    for lower in _LOWER_LONGEST_FIRST:
        if head.endswith(lower) and (end - len(lower)) in words.starts:
            return _BY_LOWER[lower]
    return None


def key_side(key_name: str) -> str | None:
    """"L", "R" or None: the side a key's name says, whatever the convention (`_L`, `.r`, `Left`, `L`)."""
    match = _SEPARATED_SIDE.match(key_name) or _CAMEL_SIDE.match(key_name)
    return _SIDE_WORDS[match.group(2).lower()] if match and match.group(1) else None


def _stem(key_name: str) -> str:
    """The name without its side, folded: what a left key and its right mirror share."""
    match = _SEPARATED_SIDE.match(key_name) or _CAMEL_SIDE.match(key_name)
    return _fold(match.group(1) if match and match.group(1) else key_name).text


def _parse(key_name: str) -> tuple[str | None, str | None]:
    """(ARKit name or None, side or None) that a key's name says."""
    words = _fold(key_name)
    whole = _ends_with_arkit(words, len(words.text))
    if whole is not None:
        side = None if whole in _DIRECTIONS else key_side(whole)
        return whole, side
    side = key_side(key_name)
    if side is None:
        return None, None
    match = _SEPARATED_SIDE.match(key_name) or _CAMEL_SIDE.match(key_name)
    stem = _fold(match.group(1))
    side_word = "left" if side == "L" else "right"
    sided = _Words(stem.text + side_word, stem.starts)
    found = _ends_with_arkit(sided, len(sided.text))
    if found is not None and found not in _DIRECTIONS:
        return found, side
    # One half of a shape ARKit has unsided: browInnerUp_L, cheekPuff_R.
    found = _ends_with_arkit(stem, len(stem.text))
    if found is not None and key_side(found) is None and found not in _DIRECTIONS:
        return found, side
    return None, side


def arkit_name(key_name: str) -> str | None:
    """The ARKit channel (`eyeBlinkLeft` ...) a key named `key_name` feeds, or None when its name is no ARKit name."""
    return _parse(key_name)[0]


@dataclass(frozen=True)
class RigMatch:
    """What a rig's key names say, per key in the rig's order.

    names:     the keys' own names.
    arkit:     per key its ARKit name or None.
    sides:     per key "L", "R" or None.
    pairs:     (left key index, right key index): mirror pairs the symmetry term ties together.
    exclusive: (i, j) key indices that never both fire (jawLeft/jawRight, one eye's lookIn/lookOut, ...).
    """

    names: tuple[str, ...]
    arkit: tuple[str | None, ...]
    sides: tuple[str | None, ...]
    pairs: tuple[tuple[int, int], ...]
    exclusive: tuple[tuple[int, int], ...]

    @property
    def without_arkit(self) -> tuple[str, ...]:
        """Keys with no ARKit name: still solved, but no ARKit column in the exports."""
        return tuple(n for n, a in zip(self.names, self.arkit) if a is None)

    def channel_keys(self) -> dict[str, tuple[int, ...]]:
        """ARKit name -> the key indices that feed it (two for a split browInnerUp_L/_R), ARKit order."""
        out: dict[str, tuple[int, ...]] = {}
        for name in ARKIT_NAMES:
            keys = tuple(i for i, a in enumerate(self.arkit) if a == name)
            if keys:
                out[name] = keys
        return out


def _mapped(value: str | None, key: str) -> tuple[str | None, str | None]:
    """(ARKit name, side) a mapping entry gives `key`; None/"" means "no ARKit name"."""
    if value is None or value == "":
        return None, key_side(key)
    found, side = _parse(value) if isinstance(value, str) else (None, None)
    if found is None:
        raise RigError(f"the shape-key mapping maps {key!r} to {value!r}, which is no ARKit name; "
                       "use one of the 52 ARKit names (e.g. 'jawOpen', 'EyeBlinkLeft') or null for none")
    if side is None and found not in _DIRECTIONS and key_side(found) is None:
        side = key_side(key)  # one half of an unsided shape: "Brows_Up_L": "browInnerUp"
    return found, side


def match_rig(names: list[str] | tuple[str, ...], mapping: dict[str, str | None] | None = None) -> RigMatch:
    """Read a rig's key names: ARKit name and side per key, mirror pairs and exclusive pairs (see RigMatch).

    `mapping` overrides what the names say, key by key; it may only name keys the rig has.
    """
    names = tuple(names)
    mapping = dict(mapping or {})
    unknown = sorted(set(mapping) - set(names))
    if unknown:
        raise RigError(f"the shape-key mapping names keys this rig does not have: {', '.join(unknown)}; "
                       "fix the names in the mapping or leave them out")
    arkit: list[str | None] = []
    sides: list[str | None] = []
    for name in names:
        found, side = _mapped(mapping[name], name) if name in mapping else _parse(name)
        arkit.append(found)
        sides.append(side)

    pairs: list[tuple[int, int]] = []
    paired: set[int] = set()
    for i, (name, side) in enumerate(zip(names, sides)):
        if side != "L" or i in paired:
            continue
        for j, (other, other_side) in enumerate(zip(names, sides)):
            if other_side != "R" or j in paired:
                continue
            same_arkit = arkit[i] is not None and _mirror(arkit[i]) == arkit[j]
            same_stem = arkit[i] is None and arkit[j] is None and _stem(name) == _stem(other)
            if same_arkit or same_stem:
                pairs.append((i, j))
                paired |= {i, j}
                break

    exclusive = [(i, j) for a, b in _EXCLUSIVE_ARKIT for i, x in enumerate(arkit) if x == a
                 for j, y in enumerate(arkit) if y == b]
    return RigMatch(names, tuple(arkit), tuple(sides), tuple(pairs), tuple(exclusive))


def _mirror(arkit: str) -> str:
    """The ARKit name of the other side: eyeBlinkLeft -> eyeBlinkRight; an unsided name is its own mirror."""
    if arkit.endswith("Left"):
        return arkit[:-4] + "Right"
    if arkit.endswith("Right"):
        return arkit[:-5] + "Left"
    return arkit


def load_mapping(path: str | Path) -> dict[str, str | None]:
    """A key-name mapping from a JSON object file ({"key name": "ARKit name" or null})."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RigError(f"shape-key mapping {path} not found; check the path given to --map") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RigError(f"shape-key mapping {path} is not readable JSON ({exc}); "
                       'write it as {"key name": "jawOpen", "other key": null}') from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and (v is None or isinstance(v, str))
                                             for k, v in data.items()):
        raise RigError(f"shape-key mapping {path} must be one JSON object of key name -> ARKit name or null, "
                       'e.g. {"Jaw_Open": "jawOpen", "Extra": null}')
    return data
