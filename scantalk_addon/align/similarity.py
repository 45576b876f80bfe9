"""A similarity transform (uniform scale, rotation, translation) between a mesh's space and the network's.

Kept apart from the fitting code so that everything that only *applies* an alignment (the
pipeline, the worker, a T.json written by hand) needs nothing but numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AlignmentError

#: relative tolerance for "the upper 3x3 is s times a rotation" (a matrix typed with 6–7 digits passes)
_ORTHO_RTOL = 1e-5


@dataclass(frozen=True)
class Similarity:
    """[x', 1] = matrix @ [x, 1]: mesh coordinates -> training space; upper 3x3 = s R, last row 0 0 0 1."""

    matrix: np.ndarray  # (4, 4) float64

    @classmethod
    def from_matrix(cls, m: object) -> Similarity:
        """Validate a 4x4 matrix as a similarity (uniform scale > 0, proper rotation, finite)."""
        try:
            arr = np.array(m, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise AlignmentError(f"the alignment matrix is not numeric ({exc}); give 4 rows of 4 numbers") from None
        if arr.shape != (4, 4):
            raise AlignmentError(f"the alignment matrix must be 4x4 (4 rows of 4 numbers), got shape {arr.shape}")
        if not np.isfinite(arr).all():
            raise AlignmentError("the alignment matrix has non-finite entries (NaN or infinity); fix the numbers")
        if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-9):
            raise AlignmentError(f"the alignment matrix's last row must be 0 0 0 1 (no projection), got {arr[3].tolist()}")
        arr[3] = (0.0, 0.0, 0.0, 1.0)
        a = arr[:3, :3]
        det = float(np.linalg.det(a))
        if not det > 0.0:
            raise AlignmentError(
                "the alignment matrix mirrors or flattens the mesh (determinant <= 0); "
                "use a rotation with a positive uniform scale"
            )
        s2 = det ** (2.0 / 3.0)
        if not np.allclose(a.T @ a, s2 * np.eye(3), rtol=0.0, atol=_ORTHO_RTOL * s2):
            raise AlignmentError(
                "the alignment matrix's upper 3x3 is not a uniform scale times a rotation "
                "(it shears or scales the axes differently); ScanTalk needs a similarity transform"
            )
        arr.setflags(write=False)
        return cls(arr)

    @classmethod
    def identity(cls) -> Similarity:
        return cls.from_matrix(np.eye(4))

    @classmethod
    def from_parts(cls, scale: float, rotation: np.ndarray, translation: np.ndarray) -> Similarity:
        """x' = scale * rotation @ x + translation."""
        m = np.eye(4)
        m[:3, :3] = float(scale) * np.asarray(rotation, dtype=np.float64)
        m[:3, 3] = np.asarray(translation, dtype=np.float64)
        return cls.from_matrix(m)

    @property
    def scale(self) -> float:
        return float(np.linalg.det(self.matrix[:3, :3]) ** (1.0 / 3.0))

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) proper rotation R of matrix = [s R | t]."""
        return self.matrix[:3, :3] / self.scale

    @property
    def translation(self) -> np.ndarray:
        return self.matrix[:3, 3].copy()

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self.matrix, np.eye(4)))

    def compose(self, other: Similarity) -> Similarity:
        """self after other: x -> self(other(x))."""
        return Similarity.from_matrix(self.matrix @ other.matrix)

    def inverse(self) -> Similarity:
        s, r, t = self.scale, self.rotation, self.translation
        m = np.eye(4)
        m[:3, :3] = r.T / s
        m[:3, 3] = -(r.T @ t) / s
        return Similarity.from_matrix(m)

    def to_network(self, x: np.ndarray) -> np.ndarray:
        """(..., 3) mesh coordinates -> training space; a new array, floating dtype kept."""
        arr = _points(x)
        if self.is_identity:
            return arr.copy()
        out = arr.astype(np.float64) @ self.matrix[:3, :3].T + self.matrix[:3, 3]
        return out.astype(arr.dtype, copy=False)

    def from_network(self, x: np.ndarray) -> np.ndarray:
        """(..., 3) training space -> mesh coordinates; the inverse of `to_network` (exact for identity)."""
        arr = _points(x)
        if self.is_identity:
            return arr.copy()
        a = self.matrix[:3, :3]
        inv = a.T / (self.scale**2)  # (sR)^-1 = R^T / s
        shifted = arr.astype(np.float64) - self.matrix[:3, 3]
        return (shifted @ inv.T).astype(arr.dtype, copy=False)


def _points(x: np.ndarray) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim < 1 or arr.shape[-1] != 3:
        raise AlignmentError(f"alignment expects (..., 3) coordinates, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        arr = arr.astype(np.float64)
    return arr
