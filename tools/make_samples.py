#!/usr/bin/env python3
"""(Re)create the bundled samples in samples/: suzanne.ply, head.ply, hello.wav.

Why generated: every bundled file must be redistributable under GPL-3.0-or-later, so none comes
from a dataset. Suzanne is Blender's own primitive (via the `bpy` module), the head is built here
from numpy alone, and the speech is synthesised by espeak-ng. Both meshes are placed in the
space the network expects (spec §7): metres, Y up, facing +Z, head-sized, near the origin like
FLAME (x ±0.10, y −0.18…0.14, z −0.16…0.075).

Needs: numpy, trimesh, the `bpy` module (pip `bpy`) for Suzanne, and espeak-ng on PATH
(Debian/Ubuntu: `apt-get install espeak-ng`) for the speech.

    python tools/make_samples.py [--out samples] [--only suzanne,head,hello]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import wave
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scantalk_addon.align.alignment import to_network  # noqa: E402

SENTENCE = "Hello! I am a talking head, made with Blender."


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    import trimesh

    mesh = trimesh.Trimesh(vertices.astype(np.float32), faces.astype(np.int64), process=False)
    tmp = path.with_name(path.name + ".tmp")
    mesh.export(str(tmp), file_type="ply", encoding="binary")
    os.replace(tmp, path)


def _place_like_flame(v: np.ndarray, width: float = 0.2, y_center: float = -0.02, z_front: float = 0.075) -> np.ndarray:
    """Uniform scale to `width` in x, centre x, centre y at `y_center`, frontmost point at `z_front`."""
    v = v * (width / (v[:, 0].max() - v[:, 0].min()))
    v[:, 0] -= 0.5 * (v[:, 0].max() + v[:, 0].min())
    v[:, 1] += y_center - 0.5 * (v[:, 1].max() + v[:, 1].min())
    v[:, 2] += z_front - v[:, 2].max()
    return v


def make_suzanne(path: Path, levels: int = 1) -> tuple[int, int]:
    """Blender's Suzanne, Catmull-Clark subdivided `levels` times, triangulated, in network space."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add(size=2.0, location=(0.0, 0.0, 0.0))
    obj = bpy.context.active_object
    mod = obj.modifiers.new("subsurf", "SUBSURF")
    mod.levels = levels
    mod.render_levels = levels
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = obj.evaluated_get(depsgraph).to_mesh()
    mesh.calc_loop_triangles()
    v = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", v)
    f = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", f)
    obj.evaluated_get(depsgraph).to_mesh_clear()
    v = v.reshape(-1, 3)
    f = f.reshape(-1, 3)
    # Suzanne looks along −Y with Z up in Blender: the same mapping as --align blender.
    v = _place_like_flame(to_network(v, "blender"))
    _write_ply(path, v, f)
    return len(v), len(f)


def _gauss(x: np.ndarray, y: np.ndarray, x0: float, y0: float, sx: float, sy: float) -> np.ndarray:
    return np.exp(-0.5 * (((x - x0) / sx) ** 2 + ((y - y0) / sy) ** 2))


def make_head(path: Path, n_lat: int = 48, n_lon: int = 64) -> tuple[int, int]:
    """A procedural head: a latitude/longitude ellipsoid with nose, brows, eye sockets, lips and a real
    mouth slit (the lips are separate vertices that touch, like FLAME's closed mouth)."""
    theta = np.linspace(0.0, np.pi, n_lat + 1)  # 0 = crown, pi = bottom
    phi = np.linspace(-np.pi, np.pi, n_lon, endpoint=False) + np.pi / n_lon  # 0 = front (+Z)
    rx, ry, rz = 0.076, 0.13, 0.095
    cz = -0.04
    mouth_y = -0.05
    # shift the head vertically so that a latitude ring lies exactly at mouth height: the slit is a straight line
    m = int(np.argmin(np.abs(ry * np.cos(theta) - mouth_y)))
    cy = mouth_y - ry * np.cos(theta[m])

    # vertices: crown pole, rings 1..n_lat-1, bottom pole
    th, ph = np.meshgrid(theta[1:-1], phi, indexing="ij")  # (n_lat-1, n_lon)
    unit = np.stack([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)], axis=-1).reshape(-1, 3)
    unit = np.vstack([[0.0, 1.0, 0.0], unit, [0.0, -1.0, 0.0]])
    v = unit * np.array([rx, ry, rz]) + np.array([0.0, cy, cz])
    x, y = v[:, 0].copy(), v[:, 1].copy()
    front = np.clip(unit[:, 2], 0.0, None) ** 2  # features only on the face side

    # jaw and chin: narrower below the cheekbones, chin pushed forward
    below = np.clip((0.0 - y) / 0.12, 0.0, 1.0)
    v[:, 0] *= 1.0 - 0.28 * below**1.5
    dz = np.zeros(len(v))
    dz += 0.022 * _gauss(x, y, 0.0, -0.012, 0.011, 0.02)  # nose
    dz += 0.006 * _gauss(x, y, 0.0, 0.045, 0.05, 0.012)  # brow ridge
    dz -= 0.012 * _gauss(np.abs(x), y, 0.032, 0.022, 0.013, 0.009)  # eye sockets
    dz += 0.008 * _gauss(x, y, 0.0, mouth_y + 0.006, 0.022, 0.006)  # upper lip
    dz += 0.008 * _gauss(x, y, 0.0, mouth_y - 0.007, 0.02, 0.007)  # lower lip
    dz += 0.012 * _gauss(x, y, 0.0, -0.095, 0.025, 0.015)  # chin
    v[:, 2] += dz * front

    def vid(i: int, j: int) -> int:  # ring i in 1..n_lat-1, longitude j
        return 1 + (i - 1) * n_lon + (j % n_lon)

    bottom = len(v) - 1
    faces: list[tuple[int, int, int]] = []
    for j in range(n_lon):
        faces.append((0, vid(1, j + 1), vid(1, j)))
        faces.append((bottom, vid(n_lat - 1, j), vid(n_lat - 1, j + 1)))
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = vid(i, j), vid(i, j + 1), vid(i + 1, j + 1), vid(i + 1, j)
            faces.append((a, c, b))
            faces.append((a, d, c))
    f = np.asarray(faces, dtype=np.int64)

    # mouth slit: duplicate the interior vertices of ring m on the front; faces below use the copies
    half_width = 0.024
    slit_j = [j for j in range(n_lon) if abs(v[vid(m, j), 0]) < half_width and unit[vid(m, j), 2] > 0.5]
    dup = {vid(m, j): len(v) + k for k, j in enumerate(slit_j)}
    v = np.vstack([v, v[list(dup)]])
    lower = {vid(m + 1, j) for j in range(n_lon)}
    for row in range(len(f)):
        if any(int(c) in lower for c in f[row]):
            f[row] = [dup.get(int(c), int(c)) for c in f[row]]
    _write_ply(path, v, f)
    return len(v), len(f)


def make_hello(path: Path, sentence: str = SENTENCE) -> float:
    """Synthesise `sentence` with espeak-ng into a 16-bit mono WAV; returns its duration in seconds."""
    exe = shutil.which("espeak-ng")
    if exe is None:
        raise SystemExit("espeak-ng not found: install it (Debian/Ubuntu: apt-get install espeak-ng)")
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "raw.wav"
        subprocess.run([exe, "-v", "en-us", "-s", "165", "-w", str(raw), sentence], check=True)
        with wave.open(str(raw), "rb") as w:
            assert w.getsampwidth() == 2 and w.getnchannels() == 1, "espeak-ng writes 16-bit mono"
            rate, n = w.getframerate(), w.getnframes()
            data = w.readframes(n)
        tmp_out = path.with_name(path.name + ".tmp")
        with wave.open(str(tmp_out), "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(rate)
            w.writeframes(data)
        os.replace(tmp_out, path)
    return n / rate


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "samples")
    ap.add_argument("--only", default="suzanne,head,hello", help="comma-separated subset")
    args = ap.parse_args(argv)
    which = {s.strip() for s in args.only.split(",") if s.strip()}
    args.out.mkdir(parents=True, exist_ok=True)
    if "head" in which:
        print("head.ply: %d vertices, %d triangles" % make_head(args.out / "head.ply"))
    if "suzanne" in which:
        print("suzanne.ply: %d vertices, %d triangles" % make_suzanne(args.out / "suzanne.ply"))
    if "hello" in which:
        print("hello.wav: %.2f s" % make_hello(args.out / "hello.wav"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
