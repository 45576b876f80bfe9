"""The ICT template the rig is made from (tools/make_autorig_template.py writes it; its docstring says what
each array is). Loaded once per process: 2 MB, read-only."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ScanTalkError

TEMPLATE_PATH = Path(__file__).resolve().parent / "data" / "ict_template.npz"

#: template parts (`part` values)
FACE, HEAD_AND_NECK, MOUTH_SOCKET, EYE_SOCKET_LEFT, EYE_SOCKET_RIGHT = range(5)


@dataclass(frozen=True)
class Template:
    vertices: np.ndarray  # (N, 3) float64, metres, network space
    triangles: np.ndarray  # (F, 3) int64
    part: np.ndarray  # (N,) int8
    names: tuple[str, ...]  # (K,) ARKit names of the skin keys
    deltas: np.ndarray  # (K, N, 3) float32, metres, network frame
    eye_centre: np.ndarray  # (2, 3): left, right
    jaw_rotation: np.ndarray  # (K, 3, 3)
    jaw_translation: np.ndarray  # (K, 3)
    inner_points: np.ndarray  # (M, 3) the kit's teeth, gums and tongue
    inner_lower: np.ndarray  # (M,) bool: moves with the jaw
    lid_loops: tuple[np.ndarray, np.ndarray]  # left, right: vertex indices of the lid margins


@functools.lru_cache(maxsize=1)
def load_template(path: Path = TEMPLATE_PATH) -> Template:
    """The template, or ScanTalkError when the extension's data file is missing (a broken install)."""
    try:
        z = np.load(path, allow_pickle=False)
    except OSError as exc:
        raise ScanTalkError(f"the auto-rig's template {path} cannot be read ({exc}); reinstall the extension") from None
    with z:
        deltas = z["deltas_mm"].astype(np.float32) * np.float32(1e-3)
        return Template(
            vertices=z["vertices"].astype(np.float64), triangles=z["triangles"].astype(np.int64), part=z["part"],
            names=tuple(str(n) for n in z["names"]), deltas=deltas, eye_centre=z["eye_centre"].astype(np.float64),
            jaw_rotation=z["jaw_rotation"].astype(np.float64), jaw_translation=z["jaw_translation"].astype(np.float64),
            inner_points=z["inner_points"].astype(np.float64), inner_lower=z["inner_lower"].astype(bool),
            lid_loops=(z["lid_loop_left"].astype(np.int64), z["lid_loop_right"].astype(np.int64)),
        )
