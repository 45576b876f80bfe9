"""Mood presets: each a signature of ARKit weights written as the FACS action units of the expression.

Why action units: the basic emotions have published prototypes in FACS (Ekman & Friesen's EMFACS; the FACS
Investigator's Guide, Ekman, Friesen & Hager 2002), and ARKit's 52 shapes are close to single action units,
so a preset is written once as AUs with FACS intensities (A trace ... E maximum) and turned into weights by
one table (`AU_KEYS`). The non-basic moods follow the source named in their entry (docs/liveliness.md has
the whole table). A unilateral AU is written with its side: "12R" is the character's right lip corner.

Every preset has an upper-face part (brows, lids, cheeks): while speaking the mouth belongs to the speech
(mood_timeline.py caps the mood's mouth keys), so the upper face is what tells the moods apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LivelinessError

#: FACS intensity letters as ARKit weights (A trace, B slight, C marked, D severe, E extreme)
INTENSITY = {"A": 0.2, "B": 0.35, "C": 0.5, "D": 0.7, "E": 0.9}
#: how far a preset can be scaled (1 = the preset as written)
INTENSITY_RANGE = (0.0, 1.5)

#: action unit -> the ARKit keys it moves: (left, right) for a bilateral AU, (key,) for a midline one
AU_KEYS: dict[int, tuple[str, ...]] = {
    1: ("browInnerUp",),  # inner brow raiser
    2: ("browOuterUpLeft", "browOuterUpRight"),  # outer brow raiser
    4: ("browDownLeft", "browDownRight"),  # brow lowerer
    5: ("eyeWideLeft", "eyeWideRight"),  # upper lid raiser
    6: ("cheekSquintLeft", "cheekSquintRight"),  # cheek raiser
    7: ("eyeSquintLeft", "eyeSquintRight"),  # lid tightener
    9: ("noseSneerLeft", "noseSneerRight"),  # nose wrinkler
    12: ("mouthSmileLeft", "mouthSmileRight"),  # lip corner puller
    14: ("mouthDimpleLeft", "mouthDimpleRight"),  # dimpler
    15: ("mouthFrownLeft", "mouthFrownRight"),  # lip corner depressor
    16: ("mouthLowerDownLeft", "mouthLowerDownRight"),  # lower lip depressor
    17: ("mouthShrugLower",),  # chin raiser
    20: ("mouthStretchLeft", "mouthStretchRight"),  # lip stretcher
    23: ("mouthPressLeft", "mouthPressRight"),  # lip tightener
    26: ("jawOpen",),  # jaw drop
    43: ("eyeBlinkLeft", "eyeBlinkRight"),  # lid droop / eyes closing (partial: a drooping lid)
}


@dataclass(frozen=True)
class Preset:
    """A mood: its action units ({"12": "D", "14R": "C"}) and the source they follow."""

    name: str
    units: tuple[tuple[str, str], ...]
    source: str

    def weights(self) -> dict[str, float]:
        """ARKit name -> weight at intensity 1 (overlapping units add, capped at 1)."""
        out: dict[str, float] = {}
        for unit, letter in self.units:
            side = unit[-1] if unit[-1] in "LR" else None
            keys = AU_KEYS[int(unit.rstrip("LR"))]
            if side is not None and len(keys) == 2:
                keys = (keys[0],) if side == "L" else (keys[1],)
            for key in keys:
                out[key] = min(1.0, out.get(key, 0.0) + INTENSITY[letter])
        return out


EMFACS = "EMFACS prototype (Ekman & Friesen; FACS Investigator's Guide 2002)"
PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("neutral", (), "no action unit"),
    Preset("happy", (("6", "C"), ("12", "D")), f"{EMFACS}: happiness 6+12"),
    Preset("sad", (("1", "D"), ("4", "B"), ("15", "C"), ("17", "B")), f"{EMFACS}: sadness 1+4+15 (+17)"),
    Preset("angry", (("4", "D"), ("5", "B"), ("7", "C"), ("23", "C")), f"{EMFACS}: anger 4+5+7+23"),
    Preset("disgusted", (("9", "C"), ("15", "B"), ("16", "B"), ("4", "B"), ("6", "B")),
           f"{EMFACS}: disgust 9+15+16; AU9 also pulls the inner brows down and lifts the cheeks (FACS), which "
           "ARKit's noseSneer leaves out, so those are written as 4B + 6B"),
    Preset("afraid", (("1", "D"), ("2", "C"), ("4", "B"), ("5", "C"), ("7", "B"), ("20", "C"), ("26", "B")),
           f"{EMFACS}: fear 1+2+4+5+7+20+26"),
    Preset("surprised", (("1", "D"), ("2", "D"), ("5", "B"), ("26", "B")), f"{EMFACS}: surprise 1+2+5B+26"),
    Preset("contemptuous", (("12R", "A"), ("14R", "C"), ("2R", "B"), ("7R", "B")),
           f"{EMFACS}: contempt 12+14 unilateral (R); the prototype has no upper-face unit, so ours adds the "
           "same side's 2B + 7B (one raised brow over a narrowed eye) for the upper face to tell it apart"),
    Preset("confident", (("12", "B"), ("6", "A"), ("7", "A")),
           "pride (Tracy & Robins 2004, 2007): a small smile (AU12) with the head up; the head is not a key, "
           "so ours adds a trace of 6 and 7 (the steady, slightly narrowed look)"),
    Preset("excited", (("1", "C"), ("2", "C"), ("5", "A"), ("6", "C"), ("12", "D"), ("26", "A")),
           "'happily surprised' (Du, Tao & Martinez 2014, compound expressions: 1+2+12+25/26) with AU6, the "
           "mark of felt joy, and a trace of 5"),
    Preset("bored", (("43", "B"), ("15", "A"), ("17", "A")),
           "no agreed FACS prototype; ours: low arousal, drooping lids (AU43 partial = eyeBlink 0.35) and "
           "slack lip corners (15A + 17A)"),
    Preset("playful", (("2L", "C"), ("6", "B"), ("12", "C"), ("12L", "A")),
           "amusement's 6+12 (Keltner 1995; Shiota, Campos & Keltner 2003) made one-sided, ours: the left "
           "brow up (2L) and the left corner higher (12L) - a teasing look"),
    Preset("confused", (("4", "C"), ("7", "B"), ("14L", "A")),
           "confusion in the learning-affect FACS studies (McDaniel et al. 2007; Craig et al. 2008): 4+7, "
           "with a one-sided dimpler (14L, ours)"),
)}
MOOD_NAMES: tuple[str, ...] = tuple(PRESETS)

#: keys a mood leaves at full strength while speaking: the upper face (brows, lids, cheeks)
UPPER_FACE_PREFIXES = ("brow", "eye", "cheekSquint")


def is_upper_face(arkit: str) -> bool:
    return arkit.startswith(UPPER_FACE_PREFIXES)


def check_mood(name: object) -> str:
    """The preset's name (lower case), or LivelinessError naming the moods there are."""
    key = str(name).strip().lower()
    if key not in PRESETS:
        raise LivelinessError(f"unknown mood {name!r}; choose one of {', '.join(MOOD_NAMES)}")
    return key


def check_intensity(value: object, what: str = "mood intensity") -> float:
    lo, hi = INTENSITY_RANGE
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise LivelinessError(f"{what} must be a number from {lo:g} to {hi:g}, got {value!r}") from None
    if isinstance(value, bool) or not (np.isfinite(x) and lo <= x <= hi):
        raise LivelinessError(f"{what} must be from {lo:g} (none) to {hi:g} (1 = the preset as written), "
                              f"got {value!r}")
    return x


def signature(mood: str, intensity: float = 1.0) -> dict[str, float]:
    """ARKit name -> weight of `mood` at `intensity`, each weight clipped to [0, 1]."""
    preset = PRESETS[check_mood(mood)]
    scale = check_intensity(intensity)
    return {k: float(min(1.0, w * scale)) for k, w in preset.weights().items() if w * scale > 0}
