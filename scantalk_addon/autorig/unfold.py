"""A key never folds a face over: faces a key turns past their limit are hinged back, the least change.

Why: the transfer copies the template's offsets at each vertex's own closest point. Where the mesh has slivers
(a remeshed lip line and mouth corner: faces 0.1-1 mm high) a 0.1 mm disagreement between its corners' copies
turns the sliver over, although ICT's own key turns it 20-60°. Smoothing or filling the offsets flattens the open
lid and lip edges, and a per-face fix pushes the fold onto the neighbour (docs/auto-rig.md, the table of
post-passes). So each turned face gets a target that keeps its longest edge where the key put it and swings
its third corner about that edge, at its height, back toward the rest face's side (a hinge: the long edge,
what a sliver's neighbours share, stays); the other faces keep their edges as the key made them; the offsets of
the turned faces' corners and RINGS rings round them are the least-squares compromise (edge vectors; a face
that stays turned weighs HINGE_WEIGHT times more each round), repeated while any face is past its limit; a
key the hinges leave with more folds than it had, or that they would change by more than MAX_CHANGE of its
largest offset, is kept as made.

Which faces, and how far: `TemplateGate` gives each face its limit from the template's own key: where ICT's
key turns the skin far itself (the lips rolling in, the lip line closing), the turn is the key's and is left.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from ..mesh.geometry import face_normals

#: a face a key turns past this (degrees) is folded over; it is hinged back to LIMIT_DEG - SWING_BACK_DEG
LIMIT_DEG = 90.0
SWING_BACK_DEG = 15.0
#: a face is hinged only where the template's own key turns the triangles under CALM_CORNERS of its corners
#: less than GATE_DEG (one corner was too few on coarse meshes: a 5k head's face spans several template
#: triangles, and hinging faces ICT's mouthClose turns far took c4's mouthClose from 4.3 to 14.0 % error; with
#: two, 5.8 %, still no fold at weight 1)
GATE_DEG = 60.0
CALM_CORNERS = 2
#: rings of vertices round the turned faces' corners that may move too (2 moved 1,230 lid vertices of c5 for
#: its right blink, whose error went from 14.5 to 16.1 %; 1: 15.4 %, with as few folds left)
RINGS = 1
HINGE_WEIGHT = 10.0
MAX_WEIGHT = 1e6
ROUNDS = 12
#: a key whose hinges move a vertex by more than this share of the key's largest offset is kept as made: on
#: coarse scans the rounds' growing weights dragged whole lips (multiface: 1.65x mouthShrugLower's largest
#: offset, thanos's jawOpen 0.57x, torn in its contact sheet); on the eight characters no key needed over 0.34x
MAX_CHANGE = 0.5
#: a little pull to where the corners are: a free part with no fixed corner (a small shell inside the rings)
#: has no position from its edges alone
ANCHOR = 1e-6
NEVER_DEG = 180.0


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-300)


class Unfold:
    """The mesh's rest geometry, prepared once for every key (any frame and units: angles and the
    least-squares fit do not depend on them)."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, movable: np.ndarray | None = None) -> None:
        """`movable` (V,) bool: the vertices a hinge may move (None: all); outside a region, keys stay zero."""
        self.v = np.asarray(vertices, np.float64)
        self.movable = np.ones(len(self.v), dtype=bool) if movable is None else np.asarray(movable, dtype=bool)
        self.f = np.asarray(triangles, np.int64)
        self.n0, a0 = face_normals(self.v, self.f)
        self.live = a0 > max(float(np.median(a0)) * 1e-6, 1e-300)  # faces of no area at rest have no normal
        self.cos_limit = np.cos(np.radians(LIMIT_DEG))
        #: over every key so far: faces hinged back, faces left past the limit where the template's own key turns
        #: them (never hinged), faces the hinges could not settle, keys kept as made (see __call__)
        self.stats = {"hinged": 0, "left_as_the_template_turns_them": 0, "left_folded": 0, "keys_left_as_made": 0}
        n = len(self.v)
        e = np.concatenate([self.f[:, [0, 1]], self.f[:, [1, 2]], self.f[:, [2, 0]]])
        adj = scipy.sparse.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        self.adj = ((adj + adj.T) > 0).astype(np.float64).tocsr()
        self.vertex_faces = scipy.sparse.coo_matrix(
            (np.ones(3 * len(self.f)), (self.f.reshape(-1), np.repeat(np.arange(len(self.f)), 3))),
            shape=(n, len(self.f))).tocsr()

    def _cos(self, d: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(len(faces),) cosine of how far the offsets d (V, 3) turn each face (-2: collapsed; 1: no area at
        rest, so never turned)."""
        tri = self.f[faces]
        corners = self.v[tri] + d[tri]  # (m, 3, 3): only these faces' corners (a 1M-vertex scan: no full copy)
        n1 = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        a1 = np.linalg.norm(n1, axis=1)
        cos = (n1 * self.n0[faces]).sum(axis=1) / np.maximum(a1, 1e-300)
        cos[a1 <= 1e-300] = -2.0
        cos[~self.live[faces]] = 1.0
        return cos

    def _targets(self, d: np.ndarray, faces: np.ndarray, hinge: np.ndarray, target_deg: np.ndarray) -> np.ndarray:
        """(len(faces), 3, 3) target edge vectors (edge k: corner k -> corner k+1) of each face: the deformed
        edges, and for the hinged ones the third corner swung about the longest edge, at its height, until the
        face is turned target_deg from its rest normal (or as near as the edge allows)."""
        tri = self.f[faces]
        corners = self.v[tri] + d[tri]  # (m, 3, 3)
        edges = np.roll(corners, -1, axis=1) - corners
        h = np.flatnonzero(hinge)
        if not len(h):
            return edges
        c = corners[h]
        # the longest edge whose opposite corner (the apex, k + 2) may move: corner k -> k + 1
        length2 = (edges[h] ** 2).sum(axis=2)
        apex_movable = self.movable[np.roll(tri[h], -2, axis=1)]
        k = np.argmax(np.where(apex_movable, length2, -1.0), axis=1)
        rows = np.arange(len(h))
        a, b, apex = c[rows, k], c[rows, (k + 1) % 3], c[rows, (k + 2) % 3]
        u = _unit(b - a)
        foot = a + ((apex - a) * u).sum(axis=1, keepdims=True) * u
        height = np.linalg.norm(apex - foot, axis=1, keepdims=True)
        n_rest = self.n0[faces[h]]
        across = n_rest - (n_rest * u).sum(axis=1, keepdims=True) * u  # the nearest normal a hinge reaches
        reach = np.linalg.norm(across, axis=1, keepdims=True)
        ideal = across / np.maximum(reach, 1e-300)
        now = _unit(np.cross(u, apex - foot))
        # swing from the ideal toward the present normal by psi, where cos(turn) = cos(psi) * reach
        cos_psi = np.clip(np.cos(np.radians(target_deg[h]))[:, None] / np.maximum(reach, 1e-300), -1.0, 1.0)
        psi = np.arccos(cos_psi)
        toward = _unit(now - (now * ideal).sum(axis=1, keepdims=True) * ideal)
        normal = np.cos(psi) * ideal + np.sin(psi) * toward
        new = c.copy()
        new[rows, (k + 2) % 3] = foot + height * np.cross(normal, u)
        edges[h] = np.roll(new, -1, axis=1) - new
        return edges

    def __call__(self, d: np.ndarray, limit_of: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """`d` (V, 3) offsets with the faces turned past their limit hinged back (a new array; `d` itself when
        none is). `limit_of(faces)`: the limits (degrees, at most LIMIT_DEG; NEVER_DEG: never hinged) of the
        faces turned past LIMIT_DEG, asked only for those; None: LIMIT_DEG everywhere."""
        cos = np.ones(len(self.f))
        active = np.flatnonzero((np.abs(d).max(axis=1) > 0)[self.f].any(axis=1))  # faces the key moves
        cos[active] = self._cos(d, active)
        cos_limit = np.full(len(self.f), np.nan)  # known where a face has been past LIMIT_DEG
        target = np.zeros(len(self.f))

        def past(faces: np.ndarray) -> np.ndarray:
            """The faces (of these) past their limit, the limits of the new ones asked first."""
            over = faces[cos[faces] < self.cos_limit]
            new = over[np.isnan(cos_limit[over])]
            if len(new):
                limit = np.full(len(new), LIMIT_DEG) if limit_of is None else np.asarray(limit_of(new), np.float64)
                cos_limit[new] = np.where(limit >= NEVER_DEG, -3.0, np.cos(np.radians(limit)))
                target[new] = np.maximum(limit - SWING_BACK_DEG, 0.0)
            return over[cos[over] < cos_limit[over]]

        bad_faces = past(active)
        if not len(bad_faces):
            self.stats["left_as_the_template_turns_them"] += int((cos_limit < -2.5).sum())
            return d
        given, folded_given = d, len(bad_faces)
        d = d.copy()
        bad = bad_faces
        moved = np.zeros(0, dtype=np.int64)
        face_weight = np.ones(len(self.f))
        for _ in range(ROUNDS):
            if not len(bad):
                break
            free = np.unique(self.f[bad])
            for _ in range(RINGS):
                free = np.union1d(free, self.adj[free].indices)
            free = np.union1d(free, moved)  # what an earlier round moved stays free (not grown again)
            free = free[self.movable[free]]
            moved = free
            if not len(free):
                break
            faces = np.unique(self.vertex_faces[free].indices)
            face_weight[bad] = np.minimum(face_weight[bad] * HINGE_WEIGHT, MAX_WEIGHT)  # harder each round
            hinge = np.zeros(len(faces), dtype=bool)
            at = np.minimum(np.searchsorted(faces, bad), len(faces) - 1)
            hinge[at[faces[at] == bad]] = True  # (a turned face with no corner free is not among them)
            self._solve(d, free, faces, self._targets(d, faces, hinge, target), face_weight)
            cos[faces] = self._cos(d, faces)  # only the faces round the free corners changed
            bad = past(faces)
        # never worse than the key as made: where the hinges could not settle (a band of small faces between a
        # moving and a still part) and left more faces folded than they found, or had to move a vertex by more
        # than MAX_CHANGE of the key's largest offset (no longer a sliver's hinge but a tear), the key stays as
        # it was
        self.stats["left_as_the_template_turns_them"] += int((cos_limit < -2.5).sum())
        largest = float(np.linalg.norm(given, axis=1).max())
        moved_most = float(np.linalg.norm(d[moved] - given[moved], axis=1).max(initial=0.0))
        if len(bad) > folded_given or moved_most > MAX_CHANGE * largest:
            self.stats["keys_left_as_made"] += 1
            self.stats["left_folded"] += folded_given
            return given
        self.stats["hinged"] += folded_given - len(bad)
        self.stats["left_folded"] += len(bad)
        return d

    def _solve(self, d: np.ndarray, free: np.ndarray, faces: np.ndarray, targets: np.ndarray,
               face_weight: np.ndarray) -> None:
        """`d` of the free corners (sorted indices) set, in place, so that the faces' edges are nearest the
        targets (weighted least squares)."""
        tri = self.f[faces]
        i, j = tri.reshape(-1), np.roll(tri, -1, axis=1).reshape(-1)
        w = np.repeat(face_weight[faces], 3)
        col_i = np.minimum(np.searchsorted(free, i), len(free) - 1)
        col_j = np.minimum(np.searchsorted(free, j), len(free) - 1)
        free_i, free_j = free[col_i] == i, free[col_j] == j
        rows = np.arange(len(i))
        # residual per edge: p_j - p_i - t; free corners are unknowns, fixed ones go to the right side
        rhs = targets.reshape(-1, 3).copy()
        rhs[~free_j] -= self.v[j[~free_j]] + d[j[~free_j]]
        rhs[~free_i] += self.v[i[~free_i]] + d[i[~free_i]]
        a = scipy.sparse.csr_matrix(
            (np.concatenate([np.ones(int(free_j.sum())), -np.ones(int(free_i.sum()))]),
             (np.concatenate([rows[free_j], rows[free_i]]), np.concatenate([col_j[free_j], col_i[free_i]]))),
            shape=(len(i), len(free)))
        aw = a.T.multiply(w[None, :]).tocsr()
        normal = (aw @ a).tocsc() + ANCHOR * scipy.sparse.eye(len(free), format="csc")
        now = self.v[free] + d[free]
        solved = scipy.sparse.linalg.splu(normal).solve(np.ascontiguousarray(aw @ rhs + ANCHOR * now))
        d[free] = solved - self.v[free]


class TemplateGate:
    """Each face's limit for one key, from the template's own key under it (the triangles the transfer carried
    the face's corners from). Where ICT's key turns the triangles under most of a face's corners past GATE_DEG
    (the lips rolling in), the turn is the key's: never hinged. Elsewhere the limit is LIMIT_DEG. Faces with a
    corner the skin keys do not carry (inner shells) have no template face under them and may always be hinged:
    where the jaw moves a lower gum and leaves the upper one, the faces between fold (on c2, 36 at weight 1;
    hinged, 2: docs/auto-rig.md)."""

    def __init__(self, triangles: np.ndarray, source: np.ndarray, template_vertices: np.ndarray,
                 template_triangles: np.ndarray) -> None:
        self.tf = np.asarray(template_triangles, np.int64)
        self.tv = np.asarray(template_vertices, np.float64)
        self.tn0, _ = face_normals(self.tv, self.tf)
        self.under = source[np.asarray(triangles, np.int64)]  # (F, 3): -1 where a corner is not carried
        self.skin = (self.under >= 0).all(axis=1)
        self.cos_gate = np.cos(np.radians(GATE_DEG))

    def limits(self, template_delta: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(len(faces),) limits in degrees of these faces for one key's template offsets (N, 3)."""
        under = self.under[faces]
        tris = np.unique(under[under >= 0])
        cos = np.ones(len(self.tf))
        n1, _ = face_normals(self.tv + template_delta, self.tf[tris])
        cos[tris] = (n1 * self.tn0[tris]).sum(axis=1)
        calm = (cos[np.maximum(under, 0)] > self.cos_gate).sum(axis=1) >= CALM_CORNERS
        return np.where(self.skin[faces] & ~calm, NEVER_DEG, LIMIT_DEG)
