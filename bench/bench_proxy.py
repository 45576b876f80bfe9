"""High-resolution meshes through a proxy: per-stage seconds, peak RSS, and fidelity against the oracle.

Run (from the repository root; the machine is shared, so under the benchmark lock):
    flock /tmp/scantalk-bench.lock .venv/bin/python bench/bench_proxy.py [--cases NAME ...]

Cases (each in a fresh child process, so its peak RSS is its own; operators and proxy cold, in an
empty cache directory):
- `flame_1m`: FLAME subdivided four times with libigl's `upsample` (1,277,428 vertices; the first
  5,023 are FLAME's own, unmoved), the full-size HuBERT-base random checkpoint of bench_engine.py,
  5 s of speech, `--proxy auto`: the ≤ 30 s target (operators + network, decimation and transfer
  included) and ≤ 4 GB peak RSS. A second run in the same process shows the cache hit.
- `face_100k`: bench_engine.py's libigl face scan subdivided once (103,521 vertices), same
  checkpoint and speech: the ≤ 8 s target.
- `fidelity_1m`: the oracle checkpoint and the `flame_speech_b` case on the 1.28M-vertex FLAME;
  the motion of the first 5,023 vertices against the oracle's FLAME output (max and RMS error, RMS
  relative to the oracle's displacement RMS: target ≤ 15 %), and the lips: for every FLAME vertex
  within two rings of the mouth opening, each proxy vertex it takes motion from must be reachable
  along the mesh within 3 proxy edges (a proxy vertex on the other lip is not: the path runs round
  the mouth corner). The plain closest point on the proxy is counted too, for contrast.
- `first_touch`, `first_touch_small_pages`: the seconds this machine takes to hand a fresh process
  1.76 GB (the 1.28M × 115 frames output) — page faults, not computation — with numpy's default
  transparent-huge-page advice and with ordinary pages (`proxy.small_pages`, which the proxy build
  and the transfer use).
- `align_1m`: `--align auto`'s head fit on the whole 1.28M mesh and on its proxy.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_engine import ORACLE, WORK, five_seconds_of_speech, full_size_checkpoint, subdivided  # noqa: E402


def flame_1m() -> Path:
    """FLAME subdivided four times (libigl upsample keeps the original vertices first), written once."""
    path = WORK / "flame_subdiv4.npz"
    if not path.exists():
        import igl
        import numpy as np
        import trimesh

        mesh = trimesh.load(ORACLE / "FLAME_sample.ply", process=False)
        v, f = igl.upsample(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), 4)
        assert np.array_equal(v[:5023], np.asarray(mesh.vertices)), "upsample moved FLAME's vertices"
        WORK.mkdir(parents=True, exist_ok=True)
        np.savez(path, vertices=v, triangles=f)
    return path


def load(name: str):
    import numpy as np

    if name == "flame_1m":
        with np.load(flame_1m()) as z:
            return z["vertices"], z["triangles"]
    from scantalk_addon.mesh.meshio import load_mesh

    mesh = load_mesh(subdivided("face_100k"))
    return mesh.vertices, mesh.triangles


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_timing(mesh_name: str) -> dict:
    from scantalk_addon.pipeline import animate

    v, f = load(mesh_name)
    audio, ckpt = str(five_seconds_of_speech()), str(full_size_checkpoint())
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        anim = animate(v, f, audio, ckpt, cache_dir=cache)
        wall = time.perf_counter() - t0
        shape = anim.frames.shape
        del anim.frames
        t = anim.timings
        peak = rss_mb()
        t0 = time.perf_counter()
        again = animate(v, f, audio, ckpt, cache_dir=cache)
        hit_wall = time.perf_counter() - t0
    return {"case": mesh_name, "vertices": int(shape[1]), "frames": int(shape[0]), "proxy_vertices": anim.proxy_vertices,
            **{k: round(t.get(k, 0.0), 3) for k in ("load", "proxy", "operators", "network", "transfer")},
            "ops_net_transfer": round(t["operators"] + t["network"] + t.get("transfer", 0.0), 3),
            "animate_wall": round(wall, 3), "peak_rss_mb": round(peak),
            "cached": {k: round(again.timings.get(k, 0.0), 3) for k in ("proxy", "operators", "network", "transfer")},
            "cached_wall": round(hit_wall, 3)}


def run_fidelity() -> dict:
    import numpy as np
    import scipy.sparse
    import trimesh
    from scipy.sparse import csgraph

    from scantalk_addon.mesh import proxy
    from scantalk_addon.pipeline import animate

    v, f = load("flame_1m")
    meta = {c["name"]: c for c in json.loads((ORACLE / "meta.json").read_text())["cases"]}["flame_speech_b"]
    expected = np.load(ORACLE / "flame_speech_b_expected.npy")
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        anim = animate(v, f, str(ORACLE / meta["audio"]), str(ORACLE / "scantalk_random.pth.tar"),
                       style=meta["style"], cache_dir=cache)
        wall = time.perf_counter() - t0
        px, hit = proxy.load_or_build(v.astype(np.float32), f, proxy.proxy_size("auto", len(v)), cache_dir=cache)
        assert hit
    n = expected.shape[1]
    rest = v[:n].astype(np.float32)
    ours = anim.frames[:, :n] - rest
    ref = expected - rest
    del anim.frames
    err = (ours - ref).astype(np.float64)
    ref_rms = float(np.sqrt(np.mean(ref.astype(np.float64) ** 2)))
    out = {"case": "fidelity_1m", "vertices": len(v), "proxy_vertices": len(px.vertices), "frames": int(ref.shape[0]),
           "animate_wall": round(wall, 2), "oracle_disp_rms_mm": round(ref_rms * 1e3, 4),
           "oracle_disp_max_mm": round(float(np.abs(ref).max()) * 1e3, 3),
           "err_max_mm": round(float(np.abs(err).max()) * 1e3, 3),
           "err_rms_mm": round(float(np.sqrt(np.mean(err**2))) * 1e3, 4)}
    out["err_rms_rel"] = round(out["err_rms_mm"] / out["oracle_disp_rms_mm"], 4)

    # Lips: FLAME's mouth opening is the boundary loop in front (the other one is the neck).
    flame = trimesh.load(ORACLE / "FLAME_sample.ply", process=False)
    fv, ff = np.asarray(flame.vertices), np.asarray(flame.faces)
    e = np.sort(np.concatenate([ff[:, [0, 1]], ff[:, [1, 2]], ff[:, [2, 0]]]), axis=1)
    edges, count = np.unique(e, axis=0, return_counts=True)
    b = edges[count == 1]
    g = scipy.sparse.coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n))
    _, comp = csgraph.connected_components(g, directed=False)
    bv = np.unique(b)
    loops = [bv[comp[bv] == c] for c in np.unique(comp[bv])]
    mouth = max(loops, key=lambda idx: fv[idx, 2].mean())
    adj = scipy.sparse.coo_matrix((np.ones(len(edges) * 2), (np.r_[edges[:, 0], edges[:, 1]],
                                   np.r_[edges[:, 1], edges[:, 0]])), shape=(n, n)).tocsr()
    ring = np.zeros(n, dtype=bool)
    ring[mouth] = True
    for _ in range(2):
        ring |= (adj @ ring.astype(float)) > 0
    lips = np.flatnonzero(ring)
    spacing = float(np.mean(np.linalg.norm(px.vertices[px.triangles[:, 0]] - px.vertices[px.triangles[:, 1]], axis=1)))
    rows, cols = f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)
    graph = scipy.sparse.csr_matrix((np.linalg.norm(v[rows] - v[cols], axis=1), (rows, cols)), shape=(len(v),) * 2)
    reach = np.concatenate([csgraph.dijkstra(graph, directed=False, indices=lips[i:i + 8], limit=3 * spacing)[:, px.seeds]
                            for i in range(0, len(lips), 8)])  # (L, P): inf where out of reach

    def crossing(lip_rows: np.ndarray, proxy_cols: list[np.ndarray]) -> int:
        return int(sum(not np.isfinite(reach[i, c]).all() for i, c in zip(lip_rows, proxy_cols)))

    t = px.transfer
    ours_cols = [t.indices[t.indptr[i]:t.indptr[i + 1]][t.data[t.indptr[i]:t.indptr[i + 1]] > 0] for i in lips]
    import igl

    _, tri, _ = igl.point_mesh_squared_distance(v[lips], px.vertices, px.triangles)
    naive_cols = [px.triangles[k] for k in tri]
    out.update({"lip_vertices": len(lips), "proxy_edge_mm": round(spacing * 1e3, 2),
                "lip_crossings": crossing(np.arange(len(lips)), ours_cols),
                "lip_crossings_naive_closest_point": crossing(np.arange(len(lips)), naive_cols),
                "peak_rss_mb": round(rss_mb())})
    return out


def run_first_touch(small: bool) -> dict:
    import contextlib

    import numpy as np

    from scantalk_addon.mesh.proxy import small_pages

    t0 = time.perf_counter()
    with small_pages() if small else contextlib.nullcontext():
        a = np.empty((115, 1_277_428, 3), dtype=np.float32)
    a.fill(0.0)
    return {"case": "first_touch" + ("_small_pages" if small else ""), "gigabytes": round(a.nbytes / 1e9, 2),
            "seconds": round(time.perf_counter() - t0, 2)}


def run_align() -> dict:
    import numpy as np

    from scantalk_addon.mesh import proxy
    from scantalk_addon.align.headfit import fit_head

    v, f = load("flame_1m")
    t0 = time.perf_counter()
    fit = fit_head(v, f)
    full = time.perf_counter() - t0
    t0 = time.perf_counter()
    px = proxy.build_proxy(v.astype(np.float32), f, proxy.PROXY_SIZE)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit_p = fit_head(px.vertices, px.triangles)
    small = time.perf_counter() - t0
    return {"case": "align_1m", "fit_full_s": round(full, 2), "proxy_build_s": round(build, 2),
            "fit_proxy_s": round(small, 2), "confidence_full": round(float(fit.confidence), 3),
            "confidence_proxy": round(float(fit_p.confidence), 3),
            "scale_ratio": round(float(fit_p.transform.scale / fit.transform.scale), 4)}


CASES = {"first_touch": lambda: run_first_touch(False), "first_touch_small_pages": lambda: run_first_touch(True),
         "face_100k": lambda: run_timing("face_100k"),
         "flame_1m": lambda: run_timing("flame_1m"), "fidelity_1m": run_fidelity, "align_1m": run_align}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="*", default=list(CASES))
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(CASES[args.child]()))
        return
    full_size_checkpoint()
    five_seconds_of_speech()
    flame_1m()
    subdivided("face_100k")
    for name in args.cases:
        out = subprocess.run([sys.executable, __file__, "--child", name], capture_output=True, text=True)
        with open("/proc/loadavg") as fh:
            load_avg = fh.read().split()[:3]
        if out.returncode != 0:
            print(f"{name}: FAILED\n{out.stderr[-3000:]}", flush=True)
            continue
        print(out.stdout.strip().splitlines()[-1][:-1] + f', "load_after": "{" ".join(load_avg)}"}}', flush=True)


if __name__ == "__main__":
    main()
