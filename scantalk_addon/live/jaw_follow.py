"""Teeth and tongue that follow the jaw: the bone's rigid motion read from the chin of the result (numpy only).

The network runs on the skin only (mesh/shells.py), so the lower teeth and the tongue need a motion of
their own: the jaw bone's. A plain rigid (Kabsch) fit of the chin skin does not reach the bone: skin
stretches towards the throat and the cheeks, so the best rigid motion of a chin region is mostly a
translation with a fraction of the turn (ICT's jawOpen: the skin below the mouth turns 9 degrees where
the bone turns 25). The bone is a hinge, so this fits a hinge (`fit_jaw`):

* the axis is the head's left-right axis and the pivot a prior in the network's space, JAW_PIVOT_M:
  where the jaw joint (the condyle, just in front of the ear) sits in FLAME's space, 11 cm behind the
  nose tip and 3 cm below the ear's outer rim; the alignment (mesh -> network) carries both to the mesh;
* the angle per frame is the closed-form least-squares turn about that hinge of the chin's most moving
  points (the CHIN_SHARE of the chin box's vertices that move most over the clip: the skin over the bony
  chin, carried by it), so it is set by how far the chin travels round the pivot, not by how the skin
  bends; the skin there lags the bone a little, so the angle is divided by SKIN_TO_BONE;
* a translation then puts the turned chin points' centre where the chin's own centre went (its travel
  also divided by SKIN_TO_BONE): a real jaw slides forward as it opens wide (the condyle leaves its
  socket), and a rig's linear jawOpen key moves the teeth along the chord of their turn, not round it;
  a fixed pivot follows neither (ICT jawOpen: 21 % off at the first frames, 9.5 % with the slide).

`follow` applies the fitted rotation to the followed vertices (a vertex group: lower teeth, tongue) exactly
rigidly; `chin_rigid` is the plain Kabsch fit, kept for the artist's own chin group and for comparison.
With a rig (the rig-solve output) no fit is needed: the rig's own keys move the teeth (`rig_positions`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..align.similarity import Similarity
from ..errors import LivelinessError

#: the jaw's hinge point in the network's space (metres, FLAME: Y up, facing +Z): where the ICT Face
#: Model's jaw bone turns once the head is placed (its ear and nose land within 2 mm of FLAME's there)
JAW_PIVOT_M = np.array([0.0, -0.0204, -0.0371])
#: the chin box in the network's space: below the mouth, in front of the neck
CHIN_BELOW_Y_M = -0.06
CHIN_HALF_WIDTH_M = 0.035
CHIN_FRONT_Z_M = 0.0
#: the share of the chin box's vertices (those that move most) the angle is read from
CHIN_SHARE = 0.05
#: how far the skin over the chin turns for a turn of the bone (measured on ICT's jawOpen: 22.2 / 25.3 = 0.88;
#: orthognathic studies put soft-tissue to bony chin movement at about 0.9)
SKIN_TO_BONE = 0.88


@dataclass(frozen=True)
class JawMotion:
    """A hinge in the mesh's space and its angle per frame (radians)."""

    pivot: np.ndarray  # (3,)
    axis: np.ndarray  # (3,) unit
    angles: np.ndarray  # (T,)
    slide: np.ndarray  # (T, 3) translation after the turn

    def rotations(self) -> np.ndarray:
        """(T, 3, 3) rotation matrices about `axis` (Rodrigues)."""
        k = self.axis
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        s, c = np.sin(self.angles)[:, None, None], np.cos(self.angles)[:, None, None]
        return np.eye(3) + s * kx + (1 - c) * (kx @ kx)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(T, N, 3): `points` (N, 3) turned about the hinge at every frame."""
        p = np.asarray(points, dtype=np.float64) - self.pivot
        return np.einsum("tij,nj->tni", self.rotations(), p) + (self.pivot + self.slide)[:, None]


def chin_vertices(rest: np.ndarray, frames: np.ndarray, to_network: Similarity,
                  candidates: np.ndarray | None = None) -> np.ndarray:
    """Indices of the chin points the angle is read from: in the chin box, the CHIN_SHARE that move most."""
    net = to_network.to_network(np.asarray(rest, dtype=np.float64))
    box = (net[:, 1] < CHIN_BELOW_Y_M) & (np.abs(net[:, 0]) < CHIN_HALF_WIDTH_M) & (net[:, 2] > CHIN_FRONT_Z_M)
    if candidates is not None:
        box &= np.asarray(candidates, dtype=bool)
    idx = np.flatnonzero(box)
    if len(idx) < 3:
        raise LivelinessError("no chin found below the mouth to follow the jaw from (the alignment may be wrong); "
                              "name the chin's vertex group for Jaw Follow, or check the alignment")
    motion = np.sqrt(((np.asarray(frames)[:, idx] - np.asarray(rest)[idx]) ** 2).sum(axis=2).mean(axis=0))
    keep = max(3, int(np.ceil(CHIN_SHARE * len(idx))))
    return idx[np.argsort(-motion, kind="stable")[:keep]]


def fit_jaw(rest: np.ndarray, frames: np.ndarray, to_network: Similarity, chin: np.ndarray | None = None,
            candidates: np.ndarray | None = None) -> JawMotion:
    """The jaw's hinge motion (module docstring) from the result `frames` (T, V, 3) on the mesh `rest` (V, 3).

    `to_network` is the alignment (mesh -> network); `chin` optional indices of the chin points (else found),
    `candidates` an optional (V,) mask the chin is looked for in (the skin)."""
    v, x = _checked(rest, frames)
    pivot = to_network.from_network(JAW_PIVOT_M[None])[0]
    axis = to_network.rotation.T @ np.array([1.0, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    idx = chin_vertices(v, x, to_network, candidates) if chin is None else np.asarray(chin, dtype=np.int64)
    r = _in_plane(v[idx] - pivot, axis)  # (N, 3)
    q = _in_plane(x[:, idx] - pivot, axis)  # (T, N, 3)
    sin = np.einsum("tni,i->t", np.cross(r[None], q), axis)
    cos = np.einsum("ni,tni->t", r, q)
    turned = JawMotion(pivot=pivot, axis=axis, angles=np.arctan2(sin, cos) / SKIN_TO_BONE, slide=np.zeros((len(x), 3)))
    centre = v[idx].mean(axis=0)
    went = centre + (x[:, idx] - v[idx]).mean(axis=1) / SKIN_TO_BONE
    return JawMotion(pivot=pivot, axis=axis, angles=turned.angles, slide=went - turned.apply(centre[None])[:, 0])


def _in_plane(p: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return p - (p @ axis)[..., None] * axis


def chin_rigid(rest: np.ndarray, frames: np.ndarray, chin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plain rigid (Kabsch) fit of the chin points per frame: (T, 3, 3) rotations and (T, 3) translations."""
    v, x = _checked(rest, frames)
    idx = np.asarray(chin, dtype=np.int64)
    p = v[idx]
    pc = p.mean(axis=0)
    qc = x[:, idx].mean(axis=1)
    h = np.einsum("ni,tnj->tij", p - pc, x[:, idx] - qc[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("tji,tkj->tik", vt, u)))
    fix = np.ones((len(x), 3))
    fix[:, 2] = d
    rot = np.einsum("tji,tj,tkj->tik", vt, fix, u)
    return rot, qc - np.einsum("tij,j->ti", rot, pc)


def follow(frames: np.ndarray, rest: np.ndarray, followed: np.ndarray, jaw: JawMotion) -> np.ndarray:
    """A copy of `frames` (T, V, 3) with the `followed` vertices (indices) moved by the jaw, rigidly."""
    v, x = _checked(rest, frames)
    idx = np.asarray(followed, dtype=np.int64)
    if idx.ndim != 1 or len(idx) == 0 or idx.min() < 0 or idx.max() >= len(v):
        raise LivelinessError(f"the jaw-follow vertices must be indices 0..{len(v) - 1} of the mesh; "
                              "the group or file was made for another mesh")
    out = np.array(x, copy=True)
    out[:, idx] = jaw.apply(v[idx]).astype(out.dtype)
    return out


def rig_positions(rest: np.ndarray, deltas: np.ndarray, weights: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(T, N, 3) where a rig's own keys put vertices `idx`: rest + weights (T, K) @ deltas (K, V, 3)."""
    d = np.asarray(deltas, dtype=np.float64)[:, idx]
    return np.asarray(rest, dtype=np.float64)[idx][None] + np.einsum("tk,kni->tni", np.asarray(weights), d)


def _checked(rest: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(rest, dtype=np.float64)
    x = np.asarray(frames)
    if v.ndim != 2 or v.shape[1] != 3 or x.ndim != 3 or x.shape[1:] != v.shape:
        raise LivelinessError(f"jaw follow needs the rest mesh (V, 3) and frames (T, V, 3) on it, got {v.shape} "
                              f"and {x.shape}")
    return v, x
