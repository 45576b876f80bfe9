"""Which parts of a character an outside viewer never sees: the inner shells left out of the fit and the network.

A production head is several shells: the skin, and inside it teeth, tongue and gums, a mouth bag and eye
sockets (often joined to the skin at the lips and eyelids), eyeballs, eyelashes, tear and occlusion strips.
The AUTO fit measured on the ICT head as a whole pitched it 16 degrees at confidence 0.36, its skin alone
sat upright at 0.63; and the network, trained on FLAME's skin and eyeballs, moves teeth and tongue with
its own guess. So they are found here, from the geometry alone (no part names):

* **hidden**: the head is rendered into depth buffers from `N_VIEWS` directions around it (triangles
  splatted as points finer than a pixel, the buffer closed by a 3x3 minimum so no gap lets a view
  through the skin); a face is seen when it is the nearest at its pixel, on the side that shell shows the
  outside (each shell's winding is read from which side is seen more). A separate shell seen from fewer views
  than `HIDDEN_SHELL_VIEWS` of the skin's (both averaged over their area) is inner: it shows only through an
  opening, if at all (teeth behind closed or open lips, tongue, gums). On the largest shell
  (the skin) connected patches of unseen faces of at least `HIDDEN_PATCH_AREA` of its area are inner: the
  mouth bag with the lips' inner sides, the eye sockets; a smaller unseen pocket stays.
* **strip**: an open shell whose mean width (2 area / boundary length) is under `STRIP_WIDTH` of the
  head's diagonal: lashes, tear lines, occlusion and blend strips (ICT: 0.004 to 0.017; a skin: > 1).
* **eyeball**: a closed shell close to a sphere (its mean distance off its best-fitting sphere under
  `EYEBALL_SPREAD` of the radius) stays in even where the eyelids hide most of it, as FLAME has eyeballs.

What is found is left out of two things, on two rules (issue 24):

* **the fit** (`fit_mask`) leaves out every inner part found, always: the AUTO fit only places the head,
  and an inner part can only pull it off (ICT's whole head pitched 16 degrees).
* **the network** (`network_weights`) leaves parts out only on a production head: a mesh whose separate
  hidden shells (teeth, tongue, gums as their own components) cover at least `HIDDEN_SHELLS_AREA` of the
  skin's area (`Shells.production`). There the region is 1 on what is kept, 0 on inner shells, and on an
  inner patch of the skin (mouth bag, eye sockets) it falls off over `FALLOFF` of the head's diagonal from
  the kept skin, so the lips' inner sides follow the lips instead of tearing from them. On any other mesh
  (FLAME-like heads with eyeballs, scans with holes, specks, loose pieces and lash-like strips: what the
  network was trained on) the network gets every vertex, as the reference code runs it: leaving out a
  strip or a fold of the skin changes the operators' eigenbasis and so the motion of the whole face (a
  subdivided FLAME with one strip: 8.6 mm off the reference's output). A speck inside a scan is hidden
  but far under the area it takes to make a production head.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import connected_components, dijkstra

from ..errors import MeshError
from .geometry import face_cross

#: view directions (a Fibonacci sphere) and depth-buffer pixels across the head's bounding sphere
N_VIEWS = 64
RESOLUTION = 160
#: a separate shell seen, on average over its area, from fewer views than this share of the skin's average is
#: inner: what shows only through an opening (ICT: teeth 0.000, gums and tongue 0.004 of the skin's 10.7 views;
#: teeth behind FLAME's open lips 0.03-0.07; a separate back of the head or a beard would be seen about as
#: often as the skin)
HIDDEN_SHELL_VIEWS = 0.15
#: the separate hidden shells together must cover this share of the skin's area for the mesh to count as a
#: production head, whose inner parts (hidden shells, strips, the skin's hidden patches) are left out of the
#: network too; below it only the fit leaves them out and the network gets every vertex, exactly as the
#: reference code does (ICT: 33 hidden shells, 19 % of the skin's area, the gums and tongue alone 11 %; eight
#: 4 mm teeth behind FLAME's lips 1.3 %; a 1.6 mm speck inside FLAME's skull 0.009 %). A mesh without
#: separate hidden shells of that much is never cut for the network: its skin keeps every vertex.
HIDDEN_SHELLS_AREA = 0.005
#: an unseen patch of the skin counts as inner from this share of the skin's area (ICT: mouth bag 9.6 %, eye
#: sockets 1.3 % each, nostrils 0.32 %: out, which lifts the fit's confidence from 0.547 to 0.577, its skin's
#: 0.593). FLAME, VOCASET and thanos have folds of 0.5 % (a mouth corner, an eye rim) but never get here:
#: find_inner_shells takes a skin with only eyeballs beside it as it is
HIDDEN_PATCH_AREA = 0.003
#: an open shell narrower than this share of the head's diagonal is a strip (ICT lashes 0.011-0.017)
STRIP_WIDTH = 0.025
#: a closed shell off its best-fitting sphere by less than this share of the radius on average is an eyeball
#: (ICT eyeballs 0.034, a tooth 0.22, gums and tongue 0.20)
EYEBALL_SPREAD = 0.08
#: the network's weight on an inner patch of the skin falls to 0 over this share of the head's diagonal
FALLOFF = 0.04

KINDS = ("skin", "visible", "eyeball", "hidden", "strip")


@dataclass(frozen=True)
class Shells:
    """The shells of a mesh and which are inner (see the module docstring)."""

    shell_of_vertex: np.ndarray  # (V,) int64: shell index per vertex, -1 for a vertex in no face
    kinds: tuple[str, ...]  # per shell: "skin" (the largest), "visible", "eyeball", "hidden" or "strip"
    shell_sizes: tuple[int, ...]  # vertices per shell
    inner: np.ndarray  # (V,) bool: left out of the fit (inner shells and inner patches of the skin)
    network_weights: np.ndarray  # (V,) float64 in [0, 1]: the network's region (see FALLOFF); 1 on every vertex
    #                              in a face unless `production`
    production: bool = False  # separate hidden shells of HIDDEN_SHELLS_AREA: the inner parts leave the network too

    @property
    def cuts_network(self) -> bool:
        """Whether the network's region leaves anything out (a production head with inner parts)."""
        return bool(self.production and self.inner.any())

    @property
    def fit_mask(self) -> np.ndarray:
        """(V,) bool: the vertices the AUTO fit uses."""
        return ~self.inner & (self.shell_of_vertex >= 0)

    def summary(self) -> dict[str, int]:
        """How many shells of each inner kind were left out, and the skin's inner vertices (for the panel)."""
        out = {kind: sum(1 for k in self.kinds if k == kind) for kind in ("hidden", "strip")}
        skin = [i for i, k in enumerate(self.kinds) if k == "skin"]
        out["skin_inner_vertices"] = int((self.inner & np.isin(self.shell_of_vertex, skin)).sum())
        out["inner_vertices"] = int(self.inner.sum())
        return out

    def describe(self) -> str:
        """One line for a report: what was left out, and of what (the fit only, or the fit and the network)."""
        s = self.summary()
        if not s["inner_vertices"]:
            return "no inner shells found"
        where = ("left out of the fit and the network" if self.production else
                 "left out of the fit only (no separate hidden shells: the network moves every vertex)")
        return (f"{where}: {s['hidden']} hidden shells (teeth, tongue, gums...), "
                f"{s['strip']} thin strips (lashes, tear lines...), {s['skin_inner_vertices']} hidden vertices of "
                f"the skin (mouth bag, eye sockets); {s['inner_vertices']} vertices in all")


def _triangles(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(triangles, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"finding inner shells needs (V, 3) vertices and (F, 3) triangles, got {v.shape} and {f.shape}")
    if len(f) == 0:
        raise MeshError("the mesh has no faces, so it has no shells to tell apart; give a surface mesh")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"triangle indices must be in 0..{len(v) - 1}; the faces belong to another mesh")
    if not np.isfinite(v).all():
        raise MeshError("the mesh has NaN or infinite coordinates; fix or delete those vertices")
    return v, f


def _view_directions(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / n)
    azimuth = np.pi * (1.0 + 5.0 ** 0.5) * k
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1)


def _surface_samples(v: np.ndarray, f: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on every triangle no further apart than `spacing`, and the triangle each belongs to."""
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    longest = np.max([np.linalg.norm(p1 - p0, axis=1), np.linalg.norm(p2 - p1, axis=1),
                      np.linalg.norm(p0 - p2, axis=1)], axis=0)
    steps = np.clip(np.ceil(longest / spacing), 1, 64).astype(np.int64)
    points, owners = [], []
    for n in np.unique(steps):
        which = np.flatnonzero(steps == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        a, b = i[keep] / n, j[keep] / n
        q = p0[which, None] + a[None, :, None] * (p1 - p0)[which, None] + b[None, :, None] * (p2 - p0)[which, None]
        points.append(q.reshape(-1, 3))
        owners.append(np.repeat(which, len(a)))
    return np.concatenate(points), np.concatenate(owners)


def seen_counts(vertices: np.ndarray, triangles: np.ndarray, n_views: int = N_VIEWS,
                resolution: int = RESOLUTION) -> tuple[np.ndarray, np.ndarray]:
    """(front, back): per triangle, from how many of `n_views` directions it is seen on its front (the side its
    winding's normal points to) and on its back. Orthographic depth buffers; deterministic."""
    v, f = _triangles(vertices, triangles)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    radius = float(np.linalg.norm(v - centre, axis=1).max()) or 1.0
    pixel = 2.0 * radius / resolution
    points, owner = _surface_samples(v - centre, f, 0.5 * pixel)
    normals = face_cross(v, f)
    front = np.zeros(len(f), dtype=np.int64)
    back = np.zeros(len(f), dtype=np.int64)
    for d in _view_directions(n_views):
        u = np.cross(d, [0.3, 0.5, 0.7])  # any vector not along d: the view's image axes
        u /= np.linalg.norm(u)
        w = np.cross(d, u)
        col = np.clip(((points @ u + radius) / pixel).astype(np.int64), 0, resolution - 1)
        row = np.clip(((points @ w + radius) / pixel).astype(np.int64), 0, resolution - 1)
        depth = -(points @ d)  # the viewer sits far along +d: smaller is nearer
        cell = col * resolution + row
        buffer = np.full(resolution * resolution, np.inf)
        np.minimum.at(buffer, cell, depth)
        buffer = ndimage.minimum_filter(buffer.reshape(resolution, resolution), size=3).ravel()
        seen = np.zeros(len(f), dtype=bool)
        seen[owner[depth <= buffer[cell] + 2.0 * pixel]] = True
        facing = normals @ d > 0
        front += seen & facing
        back += seen & ~facing
    return front, back


def _labels(triangles: np.ndarray, n_vertices: int) -> np.ndarray:
    """(F,) shell label of each face (connected components over the edges)."""
    f = np.asarray(triangles, dtype=np.int64)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]]])
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_vertices, n_vertices))
    _, labels = connected_components(graph, directed=False)
    return labels[f[:, 0]]


def shell_count(triangles: np.ndarray, n_vertices: int) -> int:
    """How many connected shells hold the faces (cheap: no visibility)."""
    if len(triangles) == 0:
        return 0
    return len(np.unique(_labels(triangles, n_vertices)))


def _other_shell_areas(v: np.ndarray, f: np.ndarray) -> tuple[float, list[float]]:
    """(the skin's area, the areas of the shells beside it that are not eyeballs), without the visibility pass."""
    face_label = _labels(f, len(v))
    shells = np.unique(face_label)
    area = 0.5 * np.linalg.norm(face_cross(v, f), axis=1)
    shell_area = {s: float(area[face_label == s].sum()) for s in shells}
    skin = max(shell_area, key=shell_area.__getitem__)
    others = [shell_area[s] for s in shells if s != skin and not (
        _is_closed(f[face_label == s]) and _is_sphere(v[np.unique(f[face_label == s])]))]
    return shell_area[skin], others


def find_inner_shells(vertices: np.ndarray, triangles: np.ndarray) -> Shells | None:
    """`find_shells` where there can be something to find, else None: a single shell (a scan, a mask) or a skin
    whose other shells are all eyeballs (FLAME, VOCASET) is taken as it is, in milliseconds, without the
    visibility pass (1 s on FLAME)."""
    v, f = _triangles(vertices, triangles)
    if not _other_shell_areas(v, f)[1]:
        return None
    return find_shells(v, f)


def may_be_production(vertices: np.ndarray, triangles: np.ndarray) -> bool:
    """Whether the mesh could be a production head (`HIDDEN_SHELLS_AREA`), from the shells' areas alone: False
    when the shells beside the skin that are not eyeballs, hidden or not, cover less than that share of the
    skin's area (a scan's strips and specks), so the network's region needs no visibility pass."""
    v, f = _triangles(vertices, triangles)
    skin, others = _other_shell_areas(v, f)
    return sum(others) >= HIDDEN_SHELLS_AREA * skin


def _is_closed(faces: np.ndarray) -> bool:
    """Every edge of the faces is used twice or more (no boundary)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e[:, 0] * (int(e.max()) + 1) + e[:, 1], return_counts=True)
    return bool((counts >= 2).all())


def find_shells(vertices: np.ndarray, triangles: np.ndarray) -> Shells:
    """Split a mesh into connected shells and mark the inner ones (module docstring); MeshError for bad arrays."""
    v, f = _triangles(vertices, triangles)
    n_v = len(v)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_v, n_v)).tocsr()
    _, labels = connected_components(graph, directed=False)
    used = np.zeros(n_v, dtype=bool)
    used[f.ravel()] = True
    # renumber the shells that hold faces 0..S-1; a vertex in no face belongs to none
    shell_ids, shell_of_vertex = np.unique(np.where(used, labels, -1), return_inverse=True)
    if shell_ids[0] == -1:
        shell_of_vertex = shell_of_vertex - 1
    n_shells = int(shell_of_vertex.max()) + 1
    face_shell = shell_of_vertex[f[:, 0]]
    area = 0.5 * np.linalg.norm(face_cross(v, f), axis=1)
    shell_area = np.bincount(face_shell, weights=area, minlength=n_shells)
    diagonal = float(np.linalg.norm(v[used].max(axis=0) - v[used].min(axis=0))) or 1.0
    # boundary edges (used by one face) per shell: their length measures how open and how thin a shell is
    key = np.sort(edges, axis=1)
    key = key[:, 0] * n_v + key[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    border = uniq[counts == 1]
    border_len = np.bincount(shell_of_vertex[border // n_v], minlength=n_shells,
                             weights=np.linalg.norm(v[border // n_v] - v[border % n_v], axis=1))
    front, back = seen_counts(v, f)
    flip = np.bincount(face_shell, weights=area * (back > 0), minlength=n_shells) > \
        np.bincount(face_shell, weights=area * (front > 0), minlength=n_shells)
    views = np.where(flip[face_shell], back, front)  # seen from how many views, on the side it shows outside
    seen = views > 0
    mean_views = np.bincount(face_shell, weights=area * views, minlength=n_shells) / np.maximum(shell_area, 1e-300)
    skin = int(np.argmax(shell_area))
    kinds: list[str] = []
    for s in range(n_shells):
        width = 2.0 * shell_area[s] / border_len[s] if border_len[s] > 0 else np.inf
        if s == skin:
            kinds.append("skin")
        elif width < STRIP_WIDTH * diagonal:
            kinds.append("strip")
        elif border_len[s] == 0 and _is_sphere(v[shell_of_vertex == s]):
            kinds.append("eyeball")
        elif mean_views[s] < HIDDEN_SHELL_VIEWS * mean_views[skin]:
            kinds.append("hidden")
        else:
            kinds.append("visible")
    inner_shell = np.array([k in ("hidden", "strip") for k in kinds])
    inner = np.zeros(n_v, dtype=bool)
    inner[used] = inner_shell[shell_of_vertex[used]]
    patch = _hidden_patches(f, face_shell == skin, ~seen, area, shell_area[skin], n_v)
    inner |= patch
    hidden_area = shell_area[[s for s, k in enumerate(kinds) if k == "hidden"]].sum()
    production = bool(hidden_area >= HIDDEN_SHELLS_AREA * shell_area[skin])
    if production:
        weights = np.where(inner | ~used, 0.0, 1.0)
        if patch.any():
            weights[patch] = _falloff(v, f, keep=~inner & used & (shell_of_vertex == skin), patch=patch,
                                      reach=FALLOFF * diagonal)
    else:  # the network's own kind of mesh: every vertex in a face, as the reference runs it
        weights = np.where(used, 1.0, 0.0)
    return Shells(shell_of_vertex=shell_of_vertex.astype(np.int64), kinds=tuple(kinds),
                  shell_sizes=tuple(int(n) for n in np.bincount(shell_of_vertex[used], minlength=n_shells)),
                  inner=inner, network_weights=weights, production=production)


def _is_sphere(points: np.ndarray) -> bool:
    """A least-squares sphere (|p|^2 = 2 c.p + k) fits within EYEBALL_SPREAD of its radius on average; the vertex
    mean is no centre, as an eye's vertices crowd at the iris."""
    if len(points) < 20:
        return False
    design = np.c_[2.0 * points, np.ones(len(points))]
    sol = np.linalg.lstsq(design, (points ** 2).sum(axis=1), rcond=None)[0]
    centre = sol[:3]
    radius_sq = sol[3] + centre @ centre
    if not radius_sq > 0:
        return False
    radius = float(np.sqrt(radius_sq))
    return bool(np.abs(np.linalg.norm(points - centre, axis=1) - radius).mean() < EYEBALL_SPREAD * radius)


def _hidden_patches(f: np.ndarray, on_skin: np.ndarray, unseen: np.ndarray, area: np.ndarray,
                    skin_area: float, n_v: int) -> np.ndarray:
    """(V,) bool: vertices of the skin whose every face is unseen, in face-connected patches big enough to count."""
    hidden_face = on_skin & unseen
    seen_vertex = np.zeros(n_v, dtype=bool)
    seen_vertex[f[on_skin & ~unseen].ravel()] = True
    faces = np.flatnonzero(hidden_face)
    if not len(faces):
        return np.zeros(n_v, dtype=bool)
    # patches: hidden faces joined through shared vertices
    rows = np.repeat(np.arange(len(faces)), 3)
    incidence = sp.coo_matrix((np.ones(len(rows)), (rows, f[faces].ravel())), shape=(len(faces), n_v)).tocsr()
    _, patch_of = connected_components(incidence @ incidence.T, directed=False)
    patch_area = np.bincount(patch_of, weights=area[faces])
    big = faces[patch_area[patch_of] >= HIDDEN_PATCH_AREA * skin_area]
    out = np.zeros(n_v, dtype=bool)
    out[f[big].ravel()] = True
    return out & ~seen_vertex


def _falloff(v: np.ndarray, f: np.ndarray, keep: np.ndarray, patch: np.ndarray, reach: float) -> np.ndarray:
    """Weight 1 - d / reach (at least 0) on the patch's vertices, d the distance along edges from the kept skin."""
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges = edges[(patch | keep)[edges].all(axis=1)]
    n_v = len(v)
    source = n_v  # one extra node joined to every kept vertex at distance 0
    kept = np.flatnonzero(keep)
    a = np.concatenate([edges[:, 0], np.full(len(kept), source)])
    b = np.concatenate([edges[:, 1], kept])
    length = np.concatenate([np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1), np.full(len(kept), 1e-12)])
    graph = sp.coo_matrix((length, (a, b)), shape=(n_v + 1, n_v + 1)).tocsr()
    dist = dijkstra(graph, directed=False, indices=source, limit=reach)[:n_v]
    return np.clip(1.0 - dist[patch] / reach, 0.0, 1.0)
