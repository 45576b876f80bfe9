"""Reading meshes with the vertex order and count preserved exactly; validating them.

The output of ScanTalk is per-vertex, and it is written back onto the user's own mesh (a
shape-key animation, a .pc2 point cache), so vertex *i* of the result must be vertex *i* of the
file. Loaders that weld, split at UV seams or drop unused vertices break that silently, hence:

* OBJ is parsed here (positions and face corners only): trimesh splits vertices at UV/normal
  seams and reorders them when `vt`/`vn` are present, even with `process=False`.
* PLY and OFF go through `trimesh.load(path, process=False, force='mesh')`, which keeps them
  as stored; the PLY header's vertex count is checked against the result.

Polygons are fan-triangulated; the triangles are only used to build the geometry operators.
Degenerate (zero-area, repeated-index) faces and unreferenced vertices are kept: the operators
cope with them (the mass matrix's 1e-8·mean regulariser) and the pipeline gives unreferenced
vertices zero displacement (`region.submesh`, the same rule that keeps vertices outside a region still).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MeshError
from .region import submesh

#: File suffixes `load_mesh` reads (lower case).
SUPPORTED_MESH_SUFFIXES: tuple[str, ...] = (".ply", ".obj", ".off")

_EXPORT_HINT = "export the mesh as PLY or OBJ (e.g. from Blender: File > Export)"


@dataclass(frozen=True)
class MeshData:
    """A surface mesh in the file's vertex order and coordinates."""

    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (F, 3) int64, polygons triangulated, degenerate faces kept

    @property
    def referenced(self) -> np.ndarray:
        """(V,) bool: True for vertices used by at least one face (others must not move)."""
        return submesh(self.triangles, len(self.vertices)).moving


def validate_mesh(vertices: np.ndarray, triangles: np.ndarray) -> MeshData:
    """Check that a mesh can be animated; return it as float64/int64 arrays.

    Raises `MeshError` naming the problem and the fix for: wrong array shapes, no vertices,
    no faces (a point cloud), non-finite coordinates, face indices out of range. Degenerate
    faces and unreferenced vertices are accepted on purpose (scans and game meshes have them).
    """
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"mesh vertices are not numeric ({exc}); pass a (V, 3) array of coordinates") from exc
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"mesh vertices must be a (V, 3) array, got shape {v.shape}; pass x, y, z per vertex")
    if len(v) == 0:
        raise MeshError("the mesh has no vertices; ScanTalk needs a surface mesh with faces")
    try:
        f = np.asarray(triangles)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"mesh faces are not an index array ({exc}); triangulate the mesh") from exc
    if f.size == 0:
        raise MeshError(
            f"the mesh has {len(v)} vertices but no faces (a point cloud); ScanTalk needs a surface "
            "mesh with faces; reconstruct a surface (e.g. Poisson reconstruction in MeshLab) or export "
            "the mesh with its faces"
        )
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"mesh faces must be a (F, 3) array of triangles, got shape {f.shape}; triangulate the mesh")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.issubdtype(f.dtype, np.floating) or not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise MeshError("mesh face indices must be integers; the face list is corrupt, re-export the mesh")
    f = f.astype(np.int64)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        n_nan = int(np.isnan(v).any(axis=1).sum())
        n_inf = int(bad.sum()) - n_nan
        kinds = ", ".join(k for k, n in (("NaN", n_nan), ("infinite", n_inf)) if n)
        raise MeshError(
            f"{int(bad.sum())} of {len(v)} vertices have non-finite ({kinds}) coordinates "
            f"(first: vertex {int(np.flatnonzero(bad)[0])}); fix or delete those vertices and re-export the mesh"
        )
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= len(v):
        n_bad = int(((f < 0) | (f >= len(v))).any(axis=1).sum())
        raise MeshError(
            f"{n_bad} faces use vertex indices out of range (valid 0..{len(v) - 1}, found {lo if lo < 0 else hi}); "
            "the file is corrupt or truncated, re-export the mesh"
        )
    v.setflags(write=False)
    f.setflags(write=False)
    return MeshData(vertices=v, triangles=f)


def load_mesh(path: str | os.PathLike[str]) -> MeshData:
    """Read a PLY, OBJ or OFF surface mesh, vertex order and count exactly as stored, and validate it."""
    p = Path(path)
    if not p.exists():
        raise MeshError(f"mesh file not found: {p}; check the path")
    if not p.is_file():
        raise MeshError(f"mesh path is not a file: {p}; give a .ply, .obj or .off file")
    suffix = p.suffix.lower()
    if suffix not in SUPPORTED_MESH_SUFFIXES:
        raise MeshError(
            f"unsupported mesh format {suffix or '(no suffix)'!r} for {p}; supported: "
            f"{', '.join(SUPPORTED_MESH_SUFFIXES)}; {_EXPORT_HINT}"
        )
    try:
        if suffix == ".obj":
            vertices, triangles = _read_obj(p)
        else:
            vertices, triangles = _read_trimesh(p)
    except MeshError:
        raise
    except MemoryError:
        raise
    except Exception as exc:  # any parser failure on a user file is a user-facing problem
        raise MeshError(f"cannot read mesh {p}: {exc or type(exc).__name__}; the file is corrupt or not a "
                        f"{suffix[1:].upper()} mesh, {_EXPORT_HINT}") from exc
    return validate_mesh(vertices, triangles)


def _fan(polygons: list[list[int]]) -> np.ndarray:
    """Fan-triangulate polygons (as Blender does for convex n-gons); polygons < 3 corners are lines, dropped."""
    tris: list[tuple[int, int, int]] = []
    for poly in polygons:
        for k in range(1, len(poly) - 1):
            tris.append((poly[0], poly[k], poly[k + 1]))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Parse `v` and `f` records only: one output vertex per `v` line, in file order."""
    coords: list[list[float]] = []
    polygons: list[list[int]] = []
    with open(path, "rb") as fh:
        data = fh.read()
    if b"\0" in data[:4096]:
        raise MeshError(f"cannot read mesh {path}: binary data in an OBJ file; {_EXPORT_HINT}")
    text = data.decode("utf-8", errors="replace")
    # Line continuations ('\' at end of line) are legal in OBJ.
    text = text.replace("\\\r\n", " ").replace("\\\n", " ")
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line or line[0] not in "vf":
            continue
        parts = line.split()
        tag = parts[0]
        if tag == "v":
            if len(parts) < 4:
                raise MeshError(f"cannot read mesh {path}: line {lineno}: a vertex needs x y z; the file is corrupt")
            try:
                coords.append([float(parts[1]), float(parts[2]), float(parts[3])])
            except ValueError:
                raise MeshError(f"cannot read mesh {path}: line {lineno}: vertex coordinates are not numbers; "
                                "the file is corrupt") from None
        elif tag == "f":
            n_now = len(coords)
            poly: list[int] = []
            for corner in parts[1:]:
                head = corner.split("/", 1)[0]
                try:
                    idx = int(head)
                except ValueError:
                    raise MeshError(f"cannot read mesh {path}: line {lineno}: bad face index {corner!r}; "
                                    "the file is corrupt") from None
                if idx == 0:
                    raise MeshError(f"cannot read mesh {path}: line {lineno}: face index 0 (OBJ indices start at 1); "
                                    "the file is corrupt")
                # Negative indices are relative to the vertices read so far.
                poly.append(idx - 1 if idx > 0 else n_now + idx)
            polygons.append(poly)
    if not coords:
        raise MeshError(f"cannot read mesh {path}: no vertices (`v` lines) found; the file is empty or not an OBJ mesh")
    return np.asarray(coords, dtype=np.float64), _fan(polygons)


def _ply_header_vertex_count(path: Path) -> int | None:
    """The `element vertex N` of a PLY header, to check that the loader kept every vertex."""
    with open(path, "rb") as fh:
        head = fh.read(65536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise MeshError(f"cannot read mesh {path}: not a PLY file (no 'ply' header); {_EXPORT_HINT}")
    for line in head[:end].splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == b"element" and parts[1] == b"vertex":
            try:
                return int(parts[2])
            except ValueError:
                return None
    return None


def _read_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """PLY / OFF through trimesh, without any processing (no welding, no reordering)."""
    import trimesh  # lazy: keeps `import scantalk_addon.mesh.meshio` cheap

    expected = _ply_header_vertex_count(path) if path.suffix.lower() == ".ply" else None
    loaded = trimesh.load(str(path), process=False)
    if isinstance(loaded, trimesh.PointCloud) or (
        isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) == 0
    ):
        return np.asarray(loaded.vertices, dtype=np.float64), np.zeros((0, 3), dtype=np.int64)
    if not isinstance(loaded, trimesh.Trimesh):
        loaded = trimesh.load(str(path), process=False, force="mesh")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    triangles = np.asarray(loaded.faces, dtype=np.int64)
    if expected is not None and expected != len(vertices):
        raise MeshError(f"cannot read mesh {path}: the header declares {expected} vertices but {len(vertices)} "
                        "were read; the file is truncated or corrupt, re-export it")
    return vertices, triangles
