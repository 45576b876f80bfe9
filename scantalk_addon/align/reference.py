"""The face references the head fit matches: 51 front-most surface points per training dataset (FLAME,
BIWI, Multiface) and of one sculpted character, measured in the training space (tools/measure_face_points.py),
with the normals, weights and depth map derived from them.

Numbers, not meshes: nothing of the datasets' heads ships. Kept apart from the search (headfit.py) because
they are data, measured once, and read by the measuring tool and the benchmarks too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: FLAME's reference: the front-most surface point at 51 (x, y) positions of the face in the training
#: space, metres: the midline profile from chin to forehead (every 5 mm), two cheek/eye columns, two
#: temple columns. Measured by tools/measure_face_points.py as the mean over the FLAME sample and a
#: VOCASET identity (left and right averaged). Numbers, not a mesh: nothing else of FLAME ships.
FACE_POINTS_M: np.ndarray = np.array([
    [+0.000, -0.090, +0.0505],
    [+0.000, -0.085, +0.0544],
    [+0.000, -0.080, +0.0561],
    [+0.000, -0.075, +0.0562],
    [+0.000, -0.070, +0.0556],
    [+0.000, -0.065, +0.0556],
    [+0.000, -0.060, +0.0568],
    [+0.000, -0.055, +0.0572],
    [+0.000, -0.050, +0.0575],
    [+0.000, -0.045, +0.0589],
    [+0.000, -0.040, +0.0614],
    [+0.000, -0.035, +0.0614],
    [+0.000, -0.030, +0.0606],
    [+0.000, -0.025, +0.0611],
    [+0.000, -0.020, +0.0647],
    [+0.000, -0.015, +0.0753],
    [+0.000, -0.010, +0.0773],
    [+0.000, -0.005, +0.0761],
    [+0.000, +0.000, +0.0721],
    [+0.000, +0.005, +0.0676],
    [+0.000, +0.010, +0.0633],
    [+0.000, +0.015, +0.0599],
    [+0.000, +0.020, +0.0566],
    [+0.000, +0.025, +0.0532],
    [+0.000, +0.030, +0.0509],
    [+0.000, +0.035, +0.0514],
    [+0.000, +0.040, +0.0523],
    [+0.000, +0.045, +0.0525],
    [+0.000, +0.050, +0.0518],
    [+0.000, +0.055, +0.0503],
    [+0.000, +0.060, +0.0483],
    [+0.000, +0.065, +0.0464],
    [+0.000, +0.070, +0.0445],
    [-0.030, -0.060, +0.0427],
    [-0.030, -0.040, +0.0462],
    [-0.030, -0.020, +0.0477],
    [-0.030, +0.000, +0.0416],
    [-0.030, +0.020, +0.0377],
    [-0.030, +0.060, +0.0410],
    [+0.030, -0.060, +0.0427],
    [+0.030, -0.040, +0.0462],
    [+0.030, -0.020, +0.0477],
    [+0.030, +0.000, +0.0416],
    [+0.030, +0.020, +0.0377],
    [+0.030, +0.060, +0.0410],
    [-0.055, -0.040, +0.0242],
    [-0.055, +0.000, +0.0260],
    [-0.055, +0.040, +0.0193],
    [+0.055, -0.040, +0.0242],
    [+0.055, +0.000, +0.0260],
    [+0.055, +0.040, +0.0193],
], dtype=np.float64)


#: The same grid measured on the BIWI mask (face only: 48 points, the rays that miss its edge and the one
#: through its open mouth left out) and on the Multiface head (50: one ray passes through the open
#: mouth). BIWI and Multiface place their heads differently from VOCASET/FLAME in the training space
#: (BIWI ~5 degrees pitched, nose ~1 cm higher; Multiface ~2 cm higher and ~10 degrees tilted): a
#: head gets the reference of the dataset whose kind its surface area says (_dataset_reference). Each is measured on
#: the one template of its dataset that ../shared holds (docs/alignment.md: what that does and does not show).
BIWI_POINTS_M: np.ndarray = np.array([
    [+0.000, -0.090, +0.0496],
    [+0.000, -0.085, +0.0524],
    [+0.000, -0.080, +0.0537],
    [+0.000, -0.075, +0.0534],
    [+0.000, -0.070, +0.0513],
    [+0.000, -0.065, +0.0502],
    [+0.000, -0.060, +0.0529],
    [+0.000, -0.055, +0.0579],
    [+0.000, -0.050, +0.0593],
    [+0.000, -0.040, +0.0619],
    [+0.000, -0.035, +0.0616],
    [+0.000, -0.030, +0.0598],
    [+0.000, -0.025, +0.0601],
    [+0.000, -0.020, +0.0621],
    [+0.000, -0.015, +0.0672],
    [+0.000, -0.010, +0.0732],
    [+0.000, -0.005, +0.0759],
    [+0.000, +0.000, +0.0770],
    [+0.000, +0.005, +0.0755],
    [+0.000, +0.010, +0.0708],
    [+0.000, +0.015, +0.0630],
    [+0.000, +0.020, +0.0565],
    [+0.000, +0.025, +0.0500],
    [+0.000, +0.030, +0.0441],
    [+0.000, +0.035, +0.0411],
    [+0.000, +0.040, +0.0398],
    [+0.000, +0.045, +0.0392],
    [+0.000, +0.050, +0.0386],
    [+0.000, +0.055, +0.0378],
    [+0.000, +0.060, +0.0367],
    [+0.000, +0.065, +0.0350],
    [+0.000, +0.070, +0.0328],
    [-0.030, -0.060, +0.0432],
    [-0.030, -0.040, +0.0472],
    [-0.030, -0.020, +0.0457],
    [-0.030, +0.000, +0.0396],
    [-0.030, +0.060, +0.0325],
    [+0.030, -0.060, +0.0432],
    [+0.030, -0.040, +0.0472],
    [+0.030, -0.020, +0.0457],
    [+0.030, +0.000, +0.0396],
    [+0.030, +0.060, +0.0325],
    [-0.055, -0.040, +0.0353],
    [-0.055, +0.000, +0.0307],
    [-0.055, +0.040, +0.0266],
    [+0.055, -0.040, +0.0353],
    [+0.055, +0.000, +0.0307],
    [+0.055, +0.040, +0.0266],
], dtype=np.float64)


MULTIFACE_POINTS_M: np.ndarray = np.array([
    [+0.000, -0.090, +0.0670],
    [+0.000, -0.085, +0.0692],
    [+0.000, -0.080, +0.0702],
    [+0.000, -0.075, +0.0701],
    [+0.000, -0.070, +0.0689],
    [+0.000, -0.065, +0.0673],
    [+0.000, -0.060, +0.0680],
    [+0.000, -0.055, +0.0695],
    [+0.000, -0.050, +0.0717],
    [+0.000, -0.045, +0.0723],
    [+0.000, -0.040, +0.0698],
    [+0.000, -0.030, +0.0721],
    [+0.000, -0.025, +0.0709],
    [+0.000, -0.020, +0.0688],
    [+0.000, -0.015, +0.0673],
    [+0.000, -0.010, +0.0650],
    [+0.000, -0.005, +0.0642],
    [+0.000, +0.000, +0.0723],
    [+0.000, +0.005, +0.0765],
    [+0.000, +0.010, +0.0775],
    [+0.000, +0.015, +0.0767],
    [+0.000, +0.020, +0.0742],
    [+0.000, +0.025, +0.0700],
    [+0.000, +0.030, +0.0649],
    [+0.000, +0.035, +0.0601],
    [+0.000, +0.040, +0.0544],
    [+0.000, +0.045, +0.0489],
    [+0.000, +0.050, +0.0443],
    [+0.000, +0.055, +0.0416],
    [+0.000, +0.060, +0.0416],
    [+0.000, +0.065, +0.0427],
    [+0.000, +0.070, +0.0432],
    [-0.030, -0.060, +0.0551],
    [-0.030, -0.040, +0.0525],
    [-0.030, -0.020, +0.0559],
    [-0.030, +0.000, +0.0450],
    [-0.030, +0.020, +0.0362],
    [-0.030, +0.060, +0.0299],
    [+0.030, -0.060, +0.0551],
    [+0.030, -0.040, +0.0525],
    [+0.030, -0.020, +0.0559],
    [+0.030, +0.000, +0.0450],
    [+0.030, +0.020, +0.0362],
    [+0.030, +0.060, +0.0299],
    [-0.055, -0.040, +0.0380],
    [-0.055, +0.000, +0.0283],
    [-0.055, +0.040, +0.0168],
    [+0.055, -0.040, +0.0380],
    [+0.055, +0.000, +0.0283],
    [+0.055, +0.040, +0.0168],
], dtype=np.float64)


#: The same grid measured on thanos, the sculpted character the official ScanTalk examples ship placed
#: in the training space (51 points). Not a dataset's placement: used only when no dataset's reference
#: places a mesh confidently (fit_head), the placement the ScanTalk authors gave a non-human head.
CHARACTER_POINTS_M: np.ndarray = np.array([
    [+0.000, -0.090, +0.0853],
    [+0.000, -0.085, +0.0831],
    [+0.000, -0.080, +0.0798],
    [+0.000, -0.075, +0.0781],
    [+0.000, -0.070, +0.0776],
    [+0.000, -0.065, +0.0776],
    [+0.000, -0.060, +0.0777],
    [+0.000, -0.055, +0.0786],
    [+0.000, -0.050, +0.0813],
    [+0.000, -0.045, +0.0809],
    [+0.000, -0.040, +0.0732],
    [+0.000, -0.035, +0.0761],
    [+0.000, -0.030, +0.0739],
    [+0.000, -0.025, +0.0719],
    [+0.000, -0.020, +0.0705],
    [+0.000, -0.015, +0.0703],
    [+0.000, -0.010, +0.0741],
    [+0.000, -0.005, +0.0829],
    [+0.000, +0.000, +0.0838],
    [+0.000, +0.005, +0.0824],
    [+0.000, +0.010, +0.0792],
    [+0.000, +0.015, +0.0765],
    [+0.000, +0.020, +0.0754],
    [+0.000, +0.025, +0.0742],
    [+0.000, +0.030, +0.0739],
    [+0.000, +0.035, +0.0737],
    [+0.000, +0.040, +0.0728],
    [+0.000, +0.045, +0.0708],
    [+0.000, +0.050, +0.0671],
    [+0.000, +0.055, +0.0648],
    [+0.000, +0.060, +0.0625],
    [+0.000, +0.065, +0.0608],
    [+0.000, +0.070, +0.0584],
    [-0.030, -0.060, +0.0632],
    [-0.030, -0.040, +0.0600],
    [-0.030, -0.020, +0.0607],
    [-0.030, +0.000, +0.0557],
    [-0.030, +0.020, +0.0437],
    [-0.030, +0.060, +0.0549],
    [+0.030, -0.060, +0.0632],
    [+0.030, -0.040, +0.0600],
    [+0.030, -0.020, +0.0607],
    [+0.030, +0.000, +0.0557],
    [+0.030, +0.020, +0.0437],
    [+0.030, +0.060, +0.0549],
    [-0.055, -0.040, +0.0442],
    [-0.055, +0.000, +0.0419],
    [-0.055, +0.040, +0.0438],
    [+0.055, -0.040, +0.0442],
    [+0.055, +0.000, +0.0419],
    [+0.055, +0.040, +0.0438],
], dtype=np.float64)


def _reference_depth(g: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """z of the reference face g (K, 3) at (x, y), interpolated between its columns (linear in y, then x)."""
    cols = np.unique(g[:, 0])
    per_col = np.stack([np.interp(y, g[g[:, 0] == cx, 1], g[g[:, 0] == cx, 2]) for cx in cols], axis=1)
    j = np.clip(np.searchsorted(cols, x) - 1, 0, len(cols) - 2)
    w = np.clip((x - cols[j]) / (cols[j + 1] - cols[j]), 0.0, 1.0)
    rows = np.arange(len(x))
    return (1 - w) * per_col[rows, j] + w * per_col[rows, j + 1]


_CELL_M = 0.01


_CELLS_X = np.arange(-0.045, 0.0451, _CELL_M)


_CELLS_Y = np.arange(-0.085, 0.0651, _CELL_M)


@dataclass(frozen=True)
class Reference:
    """One dataset's face reference: points (K, 3), their unit normals, the refinement weights and the
    reference's depth at the centres of the depth check's cells (all in the training space, metres)."""

    name: str
    points: np.ndarray
    normals: np.ndarray
    weights: np.ndarray
    cell_depth: np.ndarray

    @property
    def nose(self) -> np.ndarray:
        """The profile's most forward point."""
        return self.points[int(np.argmax(self.points[:, 2]))]

    @classmethod
    def from_points(cls, name: str, g: np.ndarray) -> Reference:
        h = 0.002
        dzdx = (_reference_depth(g, g[:, 0] + h, g[:, 1]) - _reference_depth(g, g[:, 0] - h, g[:, 1])) / (2 * h)
        dzdy = (_reference_depth(g, g[:, 0], g[:, 1] + h) - _reference_depth(g, g[:, 0], g[:, 1] - h)) / (2 * h)
        n = np.stack([-dzdx, -dzdy, np.ones(len(g))], axis=1)
        nose = g[int(np.argmax(g[:, 2]))]
        # 1 on the eye/cheek and temple columns, exp(-((y - y_nose) / 3 cm)^2) on the midline (chin and
        # forehead of the profile differ most between faces). Measured on the training heads with the
        # mirror stage and FLAME's reference alone (mean face error): midline nose-weighted at 4 cm and
        # columns alike: FLAME 2.02, VOCASET 2.28, BIWI 4.37 mm; these: FLAME 1.54, VOCASET 2.34, BIWI
        # 4.41; midline x 0.5: 1.10, 1.82, 8.7; midline x 2: 1.76, 2.66, 5.23
        w = np.where(g[:, 0] == 0.0, np.exp(-(((g[:, 1] - nose[1]) / 0.03) ** 2)), 1.0)
        cx, cy = np.meshgrid(_CELLS_X, _CELLS_Y, indexing="ij")
        return cls(name, g, n / np.linalg.norm(n, axis=1, keepdims=True), w,
                   _reference_depth(g, cx.ravel(), cy.ravel()))


#: the references fitted in competition, FLAME's first (the pose search uses it alone)
REFERENCES: tuple[Reference, ...] = (
    Reference.from_points("flame", FACE_POINTS_M),
    Reference.from_points("biwi", BIWI_POINTS_M),
    Reference.from_points("multiface", MULTIFACE_POINTS_M),
)


#: tried only when no dataset's reference places a mesh (see CHARACTER_POINTS_M)
CHARACTER = Reference.from_points("character", CHARACTER_POINTS_M)
