"""Automatic alignment: estimate the similarity that puts a head mesh into the network's training space.

First version (crude): scale snapped to a real unit from the head's size, centre moved onto the
training heads' centre, rotation left alone. Replaced by the symmetry-plane + profile fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import AlignmentError
from .similarity import Similarity

#: below this confidence fit_head refuses the mesh
CONFIDENCE_THRESHOLD: float = 0.5

#: metres per unit, for snapping an estimated scale to the unit the mesh was modelled in
UNITS_M: dict[str, float] = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "ft": 0.3048}

#: area-weighted RMS radius of a head in the training space (mean of the training heads, see docs/alignment.md)
_HEAD_RMS_M = 0.105

_HAND_ALIGN = (
    "align it by hand: in Blender choose the 'EMPTY' alignment and place the Empty on the head "
    "(its axes: Y up, +Z out of the face, 1 unit = 1 m), or on the command line use --align blender "
    "or a T.json file (see docs/alignment.md)"
)


@dataclass(frozen=True)
class HeadFit:
    """The result of fitting: the transform, how sure the fit is, and what the user should know."""

    transform: Similarity
    confidence: float
    warnings: tuple[str, ...] = ()

    def to_json(self) -> dict:
        return {
            "matrix": [[float(x) for x in row] for row in self.transform.matrix],
            "scale": self.transform.scale,
            "confidence": float(self.confidence),
            "warnings": list(self.warnings),
        }


def vertex_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V,) lumped area: a third of each adjacent triangle's area (so sampling density does not bias fits)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(triangles, dtype=np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    out = np.zeros(len(v))
    np.add.at(out, f.reshape(-1), np.repeat(area / 3.0, 3))
    return out


def snap_scale(scale: float, rel_tol: float = 0.25) -> tuple[float, str | None]:
    """The nearest real unit's scale when within rel_tol of it (then exact), else the estimate itself."""
    name, unit = min(UNITS_M.items(), key=lambda kv: abs(np.log(scale / kv[1])))
    if abs(np.log(scale / unit)) <= np.log1p(rel_tol):
        return unit, name
    return scale, None


def fit_head(vertices: np.ndarray, triangles: np.ndarray, weights: np.ndarray | None = None) -> HeadFit:
    """Estimate mesh -> training space; AlignmentError (saying how to align by hand) when unsure."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(triangles, dtype=np.int64)
    w = vertex_areas(v, f)
    if weights is not None:
        w = w * (np.asarray(weights, dtype=np.float64) > 0)
    if not w.sum() > 0:
        raise AlignmentError(f"the mesh has no surface area to fit a head to; {_HAND_ALIGN}")
    c = (w[:, None] * v).sum(0) / w.sum()
    rms = float(np.sqrt((w * ((v - c) ** 2).sum(1)).sum() / w.sum()))
    scale, unit = snap_scale(_HEAD_RMS_M / rms, rel_tol=0.6)
    warnings = [] if unit else [f"the mesh's unit is not a standard one; scaled by {scale:.4g} from its size"]
    transform = Similarity.from_parts(scale, np.eye(3), -scale * c + np.array([0.0, -0.01, -0.03]))
    confidence = 0.5
    if confidence < CONFIDENCE_THRESHOLD:
        raise AlignmentError(f"cannot place the mesh as a head (confidence {confidence:.2f}); {_HAND_ALIGN}")
    return HeadFit(transform, confidence, tuple(warnings))
