"""The training space as an object in a scene (numpy only: Blender's process uses it).

An Empty marks the network's space: its local axes and unit size are the network's metres, Y up,
+Z forward. A mesh object's local coordinates map to that space by E⁻¹ · O (E, O: the Empty's and
the object's world matrices), and an automatic fit M (object-local → training space) is shown by
an Empty at O · M⁻¹. Both directions live here so that the add-on does no matrix maths itself.
"""

from __future__ import annotations

import numpy as np

from ..errors import AlignmentError
from .similarity import Similarity

#: How far apart an Empty's three axis scales may be and still count as uniform.
UNIFORM_RTOL = 1e-4


def _matrix(m: object, what: str) -> np.ndarray:
    arr = np.array(m, dtype=np.float64)
    if arr.shape != (4, 4) or not np.isfinite(arr).all():
        raise AlignmentError(f"{what} has no usable 4x4 world matrix (shape {arr.shape}, or NaN/infinite entries)")
    return arr


def axis_scales(world: np.ndarray) -> np.ndarray:
    """The (3,) singular values of a world matrix's upper 3x3: equal for a uniformly scaled object."""
    return np.linalg.svd(np.asarray(world, dtype=np.float64)[:3, :3], compute_uv=False)


def from_empty(empty_world: object, object_world: object, empty_name: str = "the Empty",
               object_name: str = "the object") -> Similarity:
    """Object-local → training space for the training space marked by an Empty: E⁻¹ · O.

    Raises AlignmentError naming the fix when the Empty (or the object) is scaled unevenly,
    mirrored or flattened, since the network's space is reached by a similarity only.
    """
    e = _matrix(empty_world, f"the Empty '{empty_name}'")
    o = _matrix(object_world, f"'{object_name}'")
    for m, name, fix in ((e, f"the Empty '{empty_name}'", "give it the same scale on all three axes"),
                         (o, f"'{object_name}'", "apply its scale (Object > Apply > Scale) or scale it evenly")):
        s = axis_scales(m)
        if s[-1] <= 0 or np.linalg.det(m[:3, :3]) <= 0:
            raise AlignmentError(f"{name} is mirrored or flattened (a negative or zero scale); {fix}")
        if s[0] - s[-1] > UNIFORM_RTOL * s[0]:
            scales = ", ".join(f"{x:.4g}" for x in np.linalg.norm(m[:3, :3], axis=0))
            raise AlignmentError(f"{name} is scaled unevenly (axis scales {scales}); {fix}: ScanTalk's space "
                                 "can only be reached by a uniform scale, a rotation and a move")
    return Similarity.from_matrix(np.linalg.solve(e, o))


def empty_for_fit(fit: Similarity, object_world: object, object_name: str = "the object") -> np.ndarray:
    """World matrix (4, 4) of an Empty that marks where `fit` (object-local → training) puts the training space."""
    o = _matrix(object_world, f"'{object_name}'")
    return o @ fit.inverse().matrix
