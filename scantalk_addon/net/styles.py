"""Speaking styles: the training datasets ScanTalk imitates, and the frame rate of each.

The style only sets the output frame rate in the reference (the audio features are interpolated
to it before the transformer). A light module, so the CLI can check `--style` before importing
torch.
"""

from __future__ import annotations

STYLE_FPS: dict[str, int] = {"vocaset": 30, "multiface": 30, "BIWI": 25}


def canonical_style(style: str) -> str:
    """'vocaset' | 'multiface' | 'BIWI' from any capitalisation; ValueError naming the choices."""
    lowered = style.strip().lower()
    for name in STYLE_FPS:
        if name.lower() == lowered:
            return name
    raise ValueError(f"unknown style {style!r}; choose one of: vocaset, multiface, BIWI")


def style_fps(style: str) -> int:
    """Frames per second the network produces for a style (its dataset's rate)."""
    return STYLE_FPS[canonical_style(style)]
