"""High-resolution meshes through a proxy: animate a coarse copy, move every vertex with it.

A raw scan has 100k–1M vertices; the network's cost grows faster than V (the eigensolve most),
and its motion is smooth at the scale of a few millimetres anyway (128 eigenvectors). Above a
vertex count the pipeline therefore runs the network on a proxy of a few thousand vertices and
moves each original vertex by the proxy's displacement interpolated at that vertex's closest
point on the proxy's rest surface (barycentric on the closest proxy triangle).

The proxy is a clustering along the surface, not a generic decimator: libigl's edge collapse
(`igl.decimate`) takes 72 s for 1.28M → 10k vertices here, while this takes a few seconds.
1. Seeds: one vertex per occupied voxel of a grid sized so about `target` voxels are occupied,
   per connected component (so every component of the mesh is seeded on itself) and per main
   normal direction (±x, ±y, ±z: so both of two touching surfaces, such as closed lips, get seeds).
2. Every vertex joins the seed nearest *along the mesh's edges* (multi-source Dijkstra), so a
   cluster is a connected patch of the surface and never spans a gap the mesh does not bridge:
   the upper and lower lips are joined only at the mouth corners, whatever their distance in space.
3. Proxy vertex = its seed (a vertex of the original mesh); proxy triangle = each original face
   whose three corners lie in three different clusters (the dual of the clustering), deduplicated.
The transfer is confined the same way: a vertex may take motion only from proxy triangles that
touch its own cluster or a cluster adjacent to it. Where the unrestricted closest triangle breaks
that rule (where the lips touch, the other lip's triangle can be nearer) the closest point on its
own cluster's triangles is used instead. A vertex far from its allowed triangles (more than twice
the proxy's mean edge length: a component too small to carry a proxy triangle) gets no motion,
fading from full motion at one mean edge length.

Proxy and transfer weights are cached like the operators (opcache.py: content hash of the exact
input, atomic writes, `allow_pickle=False`, anything unreadable is a miss).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse
from scipy.sparse import csgraph

from ..errors import MeshError
from .geometry import face_cross
from .opcache import _canonical, _write
from ..paths import operator_cache_dir

#: `auto`: meshes with more animated vertices than this go through a proxy (`--proxy 30000`).
AUTO_THRESHOLD = 30_000
#: The proxy's size: `--proxy N` gives a proxy of min(N, PROXY_SIZE) vertices to meshes above N.
PROXY_SIZE = 10_000
#: Smallest N accepted for `--proxy N` (fewer vertices cannot carry a face's motion).
MIN_SIZE = 500
#: Bump whenever the proxy's construction or the stored layout changes (invalidates old files).
FORMAT_VERSION = 1


@contextlib.contextmanager
def small_pages() -> Iterator[None]:
    """Let numpy's large arrays use ordinary 4 kB pages for a while.

    numpy asks the kernel for transparent huge pages for every array above 4 MB. Where the kernel's
    THP `defrag` setting compacts memory at fault time (this project's VMs: `[madvise]`), the first
    touch of such memory costs ~20 ms per MB: a fresh 1.76 GB array took 40.7 s to fill with huge
    pages and 5.4 s without (measured side by side, load 8). The proxy build and the transfer
    touch gigabytes once, in streaming passes that gain nothing from huge pages.
    """
    try:
        from numpy.core.multiarray import _set_madvise_hugepage  # numpy < 2
    except ImportError:  # pragma: no cover - numpy 2 moved it
        try:
            from numpy._core.multiarray import _set_madvise_hugepage
        except ImportError:
            yield
            return
    previous = _set_madvise_hugepage(False)
    try:
        yield
    finally:
        _set_madvise_hugepage(previous)


def parse_setting(value: str | int | None) -> int:
    """`auto` | `off` | N (meshes above N vertices go through a proxy) → the threshold N (auto: 30000), or 0.

    MeshError for anything else.
    """
    if value is None:
        return AUTO_THRESHOLD
    if isinstance(value, str):
        key = value.strip().lower()
        if key == "auto":
            return AUTO_THRESHOLD
        if key in ("off", "0"):
            return 0
        try:
            value = int(key)
        except ValueError:
            raise MeshError(f"proxy must be auto, off or a vertex count (e.g. 10000), got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise MeshError(f"proxy must be auto, off or a vertex count, got {value!r}")
    n = int(value)
    if n == 0:
        return 0
    if n < MIN_SIZE:
        raise MeshError(f"a proxy needs at least {MIN_SIZE} vertices, got {n}; use a larger count, or off")
    return n


def proxy_size(setting: str | int | None, n_vertices: int) -> int | None:
    """How many vertices the proxy for a mesh of `n_vertices` has, or None to animate it directly."""
    threshold = parse_setting(setting)
    return min(threshold, PROXY_SIZE) if threshold and n_vertices > threshold else None


@dataclass(frozen=True)
class Proxy:
    """A coarse copy of a mesh and the weights that carry its motion back.

    vertices (P, 3) float64 (rest positions, the input's space), triangles (G, 3) int64,
    seeds (P,) int64: the input vertex each proxy vertex sits on; transfer: CSR (V, P) float64 with
    at most 3 entries per row (barycentric weights times the distance fade; rows of still
    vertices are empty).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    seeds: np.ndarray
    transfer: scipy.sparse.csr_matrix

    def displace(self, proxy_displacement: np.ndarray) -> np.ndarray:
        """(P, 3) proxy displacement → (V, 3) displacement of every input vertex, in its dtype."""
        d = np.asarray(proxy_displacement)
        if d.shape != (len(self.vertices), 3):
            raise ValueError(f"expected a ({len(self.vertices)}, 3) proxy displacement, got {d.shape}")
        return self.transfer @ d


def _seeds(vertices: np.ndarray, group: np.ndarray, target: int, area: float) -> np.ndarray:
    """One vertex per occupied (group, voxel), the voxel size tuned to give about `target` seeds."""
    lo = vertices.min(axis=0)
    h = np.sqrt(area / target)  # a surface of area A crosses ~A / h² voxels of side h
    best = None
    for _ in range(4):
        cell = np.floor((vertices - lo) / h).astype(np.int64)
        dims = cell.max(axis=0) + 1
        key = ((group * dims[0] + cell[:, 0]) * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
        count = len(np.unique(key))
        best = (key, cell)
        if abs(count - target) <= 0.05 * target:
            break
        h *= np.sqrt(count / target)
    key, cell = best
    centre_dist = np.sum((vertices - lo - (cell + 0.5) * h) ** 2, axis=1)
    order = np.lexsort((centre_dist, key))
    _, first = np.unique(key[order], return_index=True)
    return np.sort(order[first])


def _closest(points: np.ndarray, pv: np.ndarray, pf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Squared distance, triangle index and closest point of each point on the mesh (pv, pf)."""
    import igl  # lazy: only the proxy path needs libigl

    d2, tri, c = igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64),
                                                 np.ascontiguousarray(pv, dtype=np.float64),
                                                 np.ascontiguousarray(pf, dtype=np.int64))
    return d2, tri, c


def _barycentric(c: np.ndarray, pv: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric weights of points c on triangles tri (N, 3); degenerate ones → nearest corner."""
    import igl

    a, b, cc = (pv[tri[:, k]] for k in range(3))
    w = igl.barycentric_coordinates(np.ascontiguousarray(c), a, b, cc)
    np.clip(w, 0.0, None, out=w)  # NaN (a degenerate triangle) stays NaN and is caught below
    s = w.sum(axis=1)
    bad = ~(s > 1e-12)
    if bad.any():
        corners = np.stack([a[bad], b[bad], cc[bad]], axis=1)
        nearest = np.argmin(np.sum((corners - c[bad][:, None]) ** 2, axis=2), axis=1)
        w[bad] = 0.0
        w[np.flatnonzero(bad), nearest] = 1.0
        s[bad] = 1.0
    w /= s[:, None]
    small = w < 1e-9  # a point on a corner or an edge takes nothing from the far corner(s)
    if small.any():
        w[small] = 0.0
        w /= w.sum(axis=1, keepdims=True)
    return w


def build_proxy(vertices: np.ndarray, triangles: np.ndarray, target: int) -> Proxy:
    """The proxy of about `target` vertices of the mesh (every vertex in a face) and its transfer."""
    with small_pages():
        return _build(vertices, triangles, target)


def _build(vertices: np.ndarray, triangles: np.ndarray, target: int) -> Proxy:
    x = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(triangles, dtype=np.int64)
    n = len(x)
    # The half-edges as a directed graph weighted by length; searched as undirected, so a boundary
    # edge (one half-edge) is walkable both ways. No unique(): that sort costs more than the rest.
    n_faces = len(f)
    rows, cols = f.T.reshape(-1), f[:, [1, 2, 0]].T.reshape(-1)
    length = np.empty(3 * n_faces)
    for k in range(3):  # one (F, 3) difference at a time: big temporaries are what costs here
        d = x[f[:, (k + 1) % 3]] - x[f[:, k]]
        length[k * n_faces:(k + 1) * n_faces] = np.sqrt(np.einsum("ij,ij->i", d, d))
    length += 1e-9 * max(float(length.mean()), 1e-12)  # coincident vertices are still neighbours
    graph = scipy.sparse.csr_matrix((length, (rows, cols)), shape=(n, n))
    _, component = csgraph.connected_components(graph, directed=False)
    cross = face_cross(x, f)  # 2 × area × unit normal, per face
    area = 0.5 * float(np.sqrt(np.sum(cross**2, axis=1)).sum())
    normal = np.stack([np.bincount(f.reshape(-1), np.repeat(cross[:, k], 3), minlength=n) for k in range(3)], axis=1)
    del cross
    # Where two surfaces touch (closed lips) they face each other: seeding per normal direction puts
    # seeds on both, or the one whose voxel centre is farther would get none and borrow the other's.
    facing = np.argmax(np.abs(normal), axis=1) * 2 + (normal[np.arange(n), np.argmax(np.abs(normal), axis=1)] < 0)
    seeds = _seeds(x, component * 6 + facing, target, max(area, 1e-30))
    _, _, source = csgraph.dijkstra(graph, directed=False, indices=seeds, min_only=True, return_predecessors=True)
    rank = np.full(n, -1, dtype=np.int64)
    rank[seeds] = np.arange(len(seeds))
    label = rank[source]  # every vertex is reached: each component holds a seed

    lab = label[f]
    dual = lab[(lab[:, 0] != lab[:, 1]) & (lab[:, 1] != lab[:, 2]) & (lab[:, 0] != lab[:, 2])]
    s = np.sort(dual, axis=1)
    m = len(seeds)
    _, first = np.unique((s[:, 0] * m + s[:, 1]) * m + s[:, 2], return_index=True)
    dual = dual[np.sort(first)]
    if len(dual) == 0:
        raise MeshError(f"the mesh ({n} vertices) is too fragmented for a proxy (no {target}-vertex proxy has a "
                        "face); animate it whole: --proxy off, or Proxy Above 0 in Blender")
    # Keep the seeds that carry a triangle; clusters without one (specks) are left still.
    used = np.zeros(m, dtype=bool)
    used[dual.reshape(-1)] = True
    new = np.cumsum(used) - 1
    pf = new[dual]
    seeds = seeds[used]
    pv = x[seeds]
    label = np.where(used[label], new[label], -1)
    p = len(seeds)

    # Closed neighbourhood of each proxy vertex: itself and the vertices sharing a proxy triangle.
    pe = np.concatenate([pf[:, [0, 1]], pf[:, [1, 2]], pf[:, [2, 0]], pf[:, [1, 0]], pf[:, [2, 1]], pf[:, [0, 2]]])
    near_keys = np.unique(np.concatenate([pe[:, 0] * p + pe[:, 1], np.arange(p) * (p + 1)]))

    def touches(owner: np.ndarray, tri_idx: np.ndarray) -> np.ndarray:
        ok = np.zeros(len(owner), dtype=bool)
        for k in range(3):
            q = owner * p + pf[tri_idx, k]
            pos = np.minimum(np.searchsorted(near_keys, q), len(near_keys) - 1)
            ok |= near_keys[pos] == q
        return ok & (owner >= 0)

    d2, tri, c = _closest(x, pv, pf)
    allowed = touches(label, tri)
    # Vertices whose closest triangle is not next to their own cluster: the closest point on the
    # triangles around their own proxy vertex (one small query per such cluster).
    redo = np.flatnonzero(~allowed & (label >= 0))
    if len(redo):
        inc_rows = pf.reshape(-1)
        inc = scipy.sparse.csr_matrix((np.ones(len(inc_rows)), (inc_rows, np.repeat(np.arange(len(pf)), 3))),
                                      shape=(p, len(pf)))
        order = redo[np.argsort(label[redo], kind="stable")]
        owners, starts = np.unique(label[order], return_index=True)
        for owner, group in zip(owners, np.split(order, starts[1:])):
            ring = inc.indices[inc.indptr[owner]:inc.indptr[owner + 1]]
            gd2, gtri, gc = _closest(x[group], pv, pf[ring])
            d2[group], tri[group], c[group] = gd2, ring[gtri], gc
    still = label < 0
    w = _barycentric(c, pv, pf[tri])
    edge_mean = float(np.mean(np.linalg.norm(pv[pe[:, 0]] - pv[pe[:, 1]], axis=1)))
    fade = np.clip(2.0 - np.sqrt(d2) / max(edge_mean, 1e-30), 0.0, 1.0)
    fade[still] = 0.0
    w *= fade[:, None]
    transfer = scipy.sparse.csr_matrix((w.reshape(-1), pf[tri].reshape(-1), np.arange(0, 3 * n + 1, 3)),
                                       shape=(n, p))
    transfer.eliminate_zeros()
    return Proxy(vertices=pv, triangles=pf, seeds=seeds, transfer=transfer)


# ----------------------------------------------------------------------------- cache


def cache_key(vertices: np.ndarray, triangles: np.ndarray, target: int) -> str:
    """sha256 hex of the float32 positions, int64 faces, the target size, FORMAT_VERSION and both shapes."""
    v, f = _canonical(vertices, triangles)
    h = hashlib.sha256()
    h.update(f"scantalk-proxy;format={FORMAT_VERSION};target={int(target)};v={v.shape};f={f.shape};".encode("ascii"))
    h.update(v.tobytes())
    h.update(b";")
    h.update(f.tobytes())
    return h.hexdigest()


def _from_file(path: Path, key: str, vertices: np.ndarray) -> Proxy | None:
    n = len(vertices)
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or int(z["format_version"]) != FORMAT_VERSION:
                return None
            seeds, pf = z["seeds"], z["triangles"]
            data, indices, indptr = z["transfer_data"], z["transfer_indices"], z["transfer_indptr"]
    except Exception:  # noqa: BLE001 - any unreadable file is a miss, never a crash
        return None
    p = len(seeds)
    if (seeds.ndim != 1 or seeds.dtype.kind not in "iu" or p == 0 or seeds.min() < 0 or seeds.max() >= n
            or pf.ndim != 2 or pf.shape[1] != 3 or pf.dtype.kind not in "iu" or pf.min() < 0 or pf.max() >= p
            or indptr.shape != (n + 1,) or indptr[0] != 0 or indptr[-1] != len(data) or len(indices) != len(data)
            or np.any(np.diff(indptr) < 0) or data.dtype != np.float64 or not np.isfinite(data).all()
            or (indices.size and (indices.min() < 0 or indices.max() >= p))):
        return None
    transfer = scipy.sparse.csr_matrix((data, indices, indptr), shape=(n, p))
    return Proxy(vertices=np.asarray(vertices, dtype=np.float64)[seeds], triangles=pf.astype(np.int64),
                 seeds=seeds.astype(np.int64), transfer=transfer)


def load_or_build(vertices: np.ndarray, triangles: np.ndarray, target: int,
                  cache_dir: str | os.PathLike[str] | None = None, use_cache: bool = True) -> tuple[Proxy, bool]:
    """The proxy of the mesh and whether it came from the cache (same directory as the operators)."""
    if not use_cache:
        return build_proxy(vertices, triangles, target), False
    key = cache_key(vertices, triangles, target)
    directory = Path(cache_dir) if cache_dir is not None else operator_cache_dir()
    path = directory / f"proxy-{key}.npz"
    cached = _from_file(path, key, vertices)
    if cached is not None:
        return cached, True
    proxy = build_proxy(vertices, triangles, target)
    t = proxy.transfer
    _write(path, {"key": np.array(key), "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
                  "seeds": proxy.seeds, "triangles": proxy.triangles,
                  "transfer_data": t.data, "transfer_indices": t.indices, "transfer_indptr": t.indptr})
    return proxy, False
