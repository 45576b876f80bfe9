"""The option types and option groups that more than one command takes (argparse `type=` callables).

Each type turns a bad value into argparse's own error, which `cli._Parser` prints as the one `error:` line.
The ranges and names come from the rooms that own them (styles, strength, proxy, alignment modes), imported
when a value is parsed so that `--help` stays instant.
"""

from __future__ import annotations

import argparse


def style(value: str) -> str:
    """A speaking style, case-insensitive, as the pipeline's canonical name."""
    from ..net.styles import canonical_style

    try:
        return canonical_style(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def strength(value: str) -> float:
    """--strength: a float in the region's STRENGTH_RANGE."""
    from ..mesh.region import STRENGTH_RANGE

    lo, hi = STRENGTH_RANGE
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {value!r}") from None
    if not lo <= x <= hi:
        raise argparse.ArgumentTypeError(f"{value} is outside {lo:g}..{hi:g} (1 = the network's own motion)")
    return x


def proxy(value: str) -> int:
    """--proxy auto|off|N, as mesh/proxy.py reads it."""
    from ..errors import MeshError
    from ..mesh.proxy import parse_setting

    try:
        return parse_setting(value)
    except MeshError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def align(value: str) -> str:
    """An --align value: a mode name (case-insensitive) or the path of a .json alignment."""
    from ..align.alignment import ALIGN_MODES

    if value.lower() in ALIGN_MODES:
        return value.lower()
    if value.lower().endswith(".json"):
        return value
    raise argparse.ArgumentTypeError(f"invalid choice: {value!r} (choose from {', '.join(ALIGN_MODES)} "
                                     "or the path of a .json alignment written by `align`)")


def add_rig_options(parser: argparse.ArgumentParser) -> None:
    """The options of a solve onto a rig's keys, which `solve` and `animate --rig` share."""
    parser.add_argument("--region", metavar="FILE", default=None,
                        help="weigh the fit per vertex: a .npy of vertex indices or weights (default: every vertex)")
    parser.add_argument("--keys", metavar="NAME,NAME,...", default=None,
                        help="solve onto these keys only (default: every key)")
    parser.add_argument("--map", metavar="MAP.json", default=None,
                        help='key name -> ARKit name (or null), overriding what the names say: {"Jaw_Down": "jawOpen"}')
    parser.add_argument("--solve-smoothing", type=float, default=None, metavar="L",
                        help="temporal smoothing of the weights (second differences, unit-free; default 0.6, "
                             "0 = off: the exact fit of every frame; frames the keys reproduce exactly are not "
                             "smoothed; docs/rig-solve.md)")
    parser.add_argument("--solve-symmetry", type=float, default=None, metavar="L",
                        help="tie left/right key pairs together (unit-free; default 0.001)")
