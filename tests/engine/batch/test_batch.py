"""`python -m scantalk_addon batch` on real Dask clusters (no mocks), against single `animate` runs.

* a LocalCluster batch SIGKILLed after its first row, then the same command again: the rows
  recorded before the kill are skipped (their files untouched), the others done, each output equal,
  byte for byte, to what `animate` writes for that row alone, no partial or extra file; 3 bad rows
  (missing file, corrupt WAV, a sphere under --align auto) reported with their error; exit 1
  (one test, so the suite starts one LocalCluster twice, not three times);
* a `dask scheduler` + 2 `dask worker` processes on 127.0.0.1: one worker SIGKILLed mid-batch,
  the batch still finishes every row, each equal to `animate`.
Plus the manifest's own checks (no cluster). The references are `animate` runs in this process
(cli.main) with one torch thread, the Dask workers' setting: frames are decoded in chunks sized by
the thread count, and another chunking moves the last frame by ~1e-7.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import scipy.io.wavfile
import torch
import trimesh

from scantalk_addon.batch.manifest import ManifestError, read_manifest
from scantalk_addon.cli import main as cli_main
from scantalk_addon.formats.frames import read_pc2

REPO = Path(__file__).resolve().parents[3]
BIN = Path(sys.executable).parent
RATE = 16000


# ---------------------------------------------------------------- material and references


@pytest.fixture(scope="module")
def material(tmp_path_factory, oracle_dir) -> Path:
    """Two small meshes, four 1 s clips, a corrupt WAV: the manifests' folder."""
    d = tmp_path_factory.mktemp("batch_inputs")
    trimesh.creation.icosphere(subdivisions=3, radius=0.1).export(d / "sphere.ply")
    blob = trimesh.creation.icosphere(subdivisions=2, radius=0.09)
    blob.vertices *= [1.0, 1.3, 0.9]
    blob.export(d / "blob.ply")
    speech = np.concatenate([scipy.io.wavfile.read(oracle_dir / f"speech_{c}_16k.wav")[1] for c in "ab"])
    for i in range(4):
        scipy.io.wavfile.write(d / f"clip{i}.wav", RATE, speech[i * 9000: i * 9000 + RATE])
    (d / "corrupt.wav").write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunkjunkjunk")
    return d


@pytest.fixture(scope="module")
def checkpoint(oracle_dir) -> Path:
    return oracle_dir / "scantalk_random.pth.tar"


@pytest.fixture(scope="module")
def reference(material, checkpoint, tmp_path_factory):
    """reference(mesh, clip, output name, style) → the path `animate` wrote for that row alone."""
    d = tmp_path_factory.mktemp("batch_refs")
    done: dict[tuple, Path] = {}

    def ref(mesh: str, clip: str, output: str, style: str = "vocaset") -> Path:
        key = (mesh, clip, output, style)
        if key not in done:
            out = d / f"{len(done)}_{output}"
            old = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                rc = cli_main(["animate", "--mesh", str(material / mesh), "--audio", str(material / clip),
                               "--checkpoint", str(checkpoint), "--style", style, "--no-cache", "-o", str(out)])
            finally:
                torch.set_num_threads(old)
            assert rc == 0
            done[key] = out
        return done[key]

    return ref


def assert_same_output(got: Path, want: Path) -> None:
    """Byte-equal file, or byte-equal folder of frame files."""
    assert got.exists(), f"missing output {got}"
    if want.is_dir():
        names = sorted(p.name for p in want.iterdir())
        assert sorted(p.name for p in got.iterdir()) == names
        for name in names:
            assert (got / name).read_bytes() == (want / name).read_bytes(), f"{got / name} differs"
    else:
        assert got.read_bytes() == want.read_bytes(), f"{got} differs from the single `animate` run"


def frame_count(path: Path) -> int:
    if path.is_dir():
        return len(list(path.glob("frame_*.ply")))
    return len(np.load(path)) if path.suffix == ".npy" else len(read_pc2(path)[0])


def env(cache: Path) -> dict[str, str]:
    e = {k: v for k, v in os.environ.items() if k != "SCANTALK_CHECKPOINT"}
    e.update(SCANTALK_CACHE_DIR=str(cache), PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    return e


def batch_cmd(manifest: Path, out: Path, checkpoint: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "scantalk_addon", "batch", str(manifest), "--out", str(out),
            "--checkpoint", str(checkpoint), *extra]


def report(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())


def leftovers(out: Path, outputs: set[str]) -> set[str]:
    """Everything under `out` that is neither an output, the report, nor a record."""
    extra = set()
    for p in out.rglob("*"):
        rel = p.relative_to(out)
        if rel.parts[0] in outputs or str(rel) in ("report.json", "report.csv", ".batch", ".batch/lock"):
            continue
        if rel.parts[0] == ".batch" and len(rel.parts) == 2 and p.suffix == ".json" and not p.name.startswith("."):
            continue
        extra.add(str(rel))
    return extra


def wait_for_records(out: Path, proc: subprocess.Popen, n: int = 1, timeout: float = 300) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        found = len(list((out / ".batch").glob("[!.]*.json"))) if (out / ".batch").is_dir() else 0
        if found >= n:
            return found
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        time.sleep(0.05)
    raise AssertionError("no row finished in time")


# ---------------------------------------------------------------- the manifest alone


def test_manifest_rows_resolve_relative_paths_and_carry_their_own_errors(tmp_path):
    (tmp_path / "m.jsonl").write_text(
        '{"mesh": "faces/a.ply", "audio": "a.wav", "style": "BIWI", "strength": 0.5}\n'
        '# a comment\n'
        '{"mesh": "a.ply", "audio": "b.wav", "style": "klingon", "id": "x"}\n'
        '{"mesh": "a.ply", "audio": "c.wav", "output": "../escape.pc2"}\n'
        '{"mesh": "a.ply", "audio": "d.wav", "strength": "7"}\n')
    rows = read_manifest(tmp_path / "m.jsonl")
    assert [r.line for r in rows] == [1, 3, 4, 5]
    assert rows[0].mesh == tmp_path / "faces" / "a.ply" and rows[0].style == "BIWI" and rows[0].strength == 0.5
    assert rows[0].id == "a_a" and rows[0].error is None
    assert "unknown style" in rows[1].error
    assert "inside the output folder" in rows[2].error
    assert "outside 0..2" in rows[3].error


@pytest.mark.parametrize("text, needle", [
    ("mesh,audio,colour\na.ply,a.wav,red\n", "unknown column(s) colour"),
    ("blend,object,audio\nx.blend,Face,a.wav\n", "takes `mesh`, not `blend, object`"),
    ("mesh\na.ply\n", "no audio column"),
    ("mesh,audio,id\na.ply,a.wav,one\nb.ply,b.wav,one\n", "same id 'one'"),
    ("mesh,audio\n", "has no rows"),
])
def test_unusable_manifest_is_one_clear_error(tmp_path, text, needle):
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(ManifestError) as info:
        read_manifest(tmp_path / "m.csv")
    assert needle in str(info.value)


def test_two_rows_writing_one_output_stop_the_batch_before_any_work(tmp_path, checkpoint):
    (tmp_path / "m.csv").write_text("id,mesh,audio,output\none,a.ply,a.wav,same.pc2\ntwo,b.ply,b.wav,./same.pc2\n")
    r = subprocess.run(batch_cmd(tmp_path / "m.csv", tmp_path / "out", checkpoint), cwd=REPO,
                       env=env(tmp_path / "cache"), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: lines 2 and 3 both write './same.pc2'")
    assert not (tmp_path / "out" / "report.json").exists()


# ---------------------------------------------------------------- on real clusters


def test_local_cluster_sigkilled_then_rerun_equals_animate_and_reports_bad_rows(material, checkpoint, reference,
                                                                               tmp_path):
    """One LocalCluster batch SIGKILLed after its first row, then the same command again (one test: two runs)."""
    manifest = material / "local.csv"
    manifest.write_text(
        "id,mesh,audio,style,output,align\n"
        "s0,sphere.ply,clip0.wav,,s0.pc2,\n"
        "s1,sphere.ply,clip1.wav,,,\n"  # default output: s1.pc2
        "s2,sphere.ply,clip2.wav,multiface,s2.npy,\n"
        "b0,blob.ply,clip0.wav,biwi,b0.npy,\n"
        "b1,blob.ply,clip3.wav,,b1_frames/,\n"
        "b2,blob.ply,clip1.wav,,b2.pc2,\n"
        "missing,sphere.ply,nowhere.wav,,,\n"
        "corrupt,sphere.ply,corrupt.wav,,,\n"
        "nohead,sphere.ply,clip0.wav,,nohead.pc2,auto\n")
    expected = {"s0": ("sphere.ply", "clip0.wav", "s0.pc2", "vocaset"), "s1": ("sphere.ply", "clip1.wav", "s1.pc2", "vocaset"),
                "s2": ("sphere.ply", "clip2.wav", "s2.npy", "multiface"), "b0": ("blob.ply", "clip0.wav", "b0.npy", "BIWI"),
                "b1": ("blob.ply", "clip3.wav", "b1_frames/", "vocaset"), "b2": ("blob.ply", "clip1.wav", "b2.pc2", "vocaset")}
    names = {n.rstrip("/") for *_, n, _ in expected.values()}
    out = tmp_path / "out"
    e = env(tmp_path / "c")
    cmd = batch_cmd(manifest, out, checkpoint, "--workers", "2")

    first = subprocess.Popen(cmd, cwd=REPO, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_records(out, first)
    family = psutil.Process(first.pid).children(recursive=True)
    first.send_signal(signal.SIGKILL)
    first.communicate(timeout=60)
    _, alive = psutil.wait_procs(family, timeout=60)
    assert not alive, "the killed batch's worker processes must not outlive it (they could still write)"
    recorded = {json.loads(p.read_text())["id"] for p in (out / ".batch").glob("[!.]*.json")}
    assert 1 <= len(recorded) < len(expected)
    before = {rid: (out / expected[rid][2].rstrip("/")).stat().st_mtime_ns for rid in recorded}

    r = subprocess.run(cmd, cwd=REPO, env=e, capture_output=True, text=True, timeout=600)
    assert r.returncode == 1, r.stderr[-3000:]  # the bad rows failed
    rep = report(out)
    status = {row["id"]: row for row in rep["rows"]}
    assert [row["id"] for row in rep["rows"]] == list(expected) + ["missing", "corrupt", "nohead"]
    assert {rid: row["status"] for rid, row in status.items()} == dict(
        {rid: "skipped" if rid in recorded else "done" for rid in expected},
        missing="failed", corrupt="failed", nohead="failed")
    assert "audio file not found" in status["missing"]["error"]
    assert "not a readable WAV" in status["corrupt"]["error"]
    assert "cannot place the mesh as a head" in status["nohead"]["error"]
    assert not rep["ok"]
    assert {rid: (out / expected[rid][2].rstrip("/")).stat().st_mtime_ns for rid in recorded} == before, \
        "a row finished before the kill was written again"
    for rid, (mesh, clip, name, style) in expected.items():
        want = reference(mesh, clip, name, style)
        assert_same_output(out / name.rstrip("/"), want)
        assert status[rid]["output"] == name
        assert status[rid]["frames"] == frame_count(want) and status[rid]["fps"] == (25 if style == "BIWI" else 30)
    assert not leftovers(out, names), "partial files left behind"
    assert len(list((out / ".batch").glob("[!.]*.json"))) == len(expected), "one record per finished row"
    done = [row for row in rep["rows"] if row["status"] == "done"]
    workers = {row["worker"] for row in done}
    # "load" is 0 exactly when the worker already held the checkpoint (pipeline.animate), whatever the load
    assert sum(row["seconds"]["load"] > 0 for row in done) <= len(workers), "the checkpoint loads once per worker"
    assert len(list((tmp_path / "c" / "operators").glob("*.npz"))) == 2, "one operator file per mesh"
    csv_lines = (out / "report.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(rep["rows"]) and csv_lines[0].startswith("id,line,status,error,output,frames")
    assert "Dask dashboard: http" in r.stderr


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_scheduler_and_two_workers_survive_a_killed_worker(material, checkpoint, reference, tmp_path):
    rows = [("sphere.ply", f"clip{i}.wav") for i in range(4)] + [("blob.ply", f"clip{i}.wav") for i in range(4)]
    manifest = material / "cluster.jsonl"
    manifest.write_text("".join(json.dumps({"mesh": m, "audio": a, "output": f"{Path(m).stem}{i % 4}.pc2"}) + "\n"
                                for i, (m, a) in enumerate(rows)))
    port = free_port()
    e = env(tmp_path / "c")
    logs = open(tmp_path / "dask.log", "w")
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], cwd=REPO, env=e, stdout=logs, stderr=logs)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([str(BIN / "dask"), "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1",
                                           "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
                                          cwd=REPO, env=e, stdout=logs, stderr=logs))
        out = tmp_path / "out"
        batch = subprocess.Popen(batch_cmd(manifest, out, checkpoint, "--scheduler", f"tcp://127.0.0.1:{port}"),
                                 cwd=REPO, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        finished = wait_for_records(out, batch)
        procs[1].send_signal(signal.SIGKILL)  # a worker lost mid-batch
        procs[1].wait(30)
        _, err = batch.communicate(timeout=600)
        assert finished < len(rows)
        assert batch.returncode == 0, err[-3000:]
        rep = report(out)
        assert rep["counts"]["done"] == len(rows) and rep["ok"]
        assert len({row["worker"] for row in rep["rows"]}) <= 2
        for i, (mesh, clip) in enumerate(rows):
            name = f"{Path(mesh).stem}{i % 4}.pc2"
            assert_same_output(out / name, reference(mesh, clip, name))
        assert not leftovers(out, {f"{Path(m).stem}{i % 4}.pc2" for i, (m, _) in enumerate(rows)})
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
        logs.close()
