"""A failed allocation, in any library and on any thread, is the engine's one out-of-memory error in
every entry point: the CLI's commands, a batch row, the Blender worker's child (issue 24).

The failures are real where a library can be made to fail at once (NumPy's and torch's allocators,
SuperLU under an address-space limit); oneDNN's is the text CI saw from HuBERT's positional conv.
The limited whole-job runs (a real limit, 6 minutes of speech) are in test_long_audio.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from scantalk_addon import cli
from scantalk_addon.errors import (CheckpointError, MeshError, OutOfMemoryError, ScanTalkError, is_out_of_memory,
                                   out_of_memory, user_error)

REPO = Path(__file__).resolve().parents[1].parent


def numpy_failure() -> MemoryError:
    try:
        np.empty(1 << 50)  # 8 PiB: refused at once
    except MemoryError as exc:
        return exc
    raise AssertionError("an 8 PiB array was allocated")  # pragma: no cover


def torch_failure() -> RuntimeError:
    try:
        torch.empty(1 << 42)  # 16 TiB of float32
    except RuntimeError as exc:
        return exc
    raise AssertionError("a 16 TiB tensor was allocated")  # pragma: no cover


def onednn_failure() -> RuntimeError:
    return RuntimeError("could not create a primitive")  # what CI's HuBERT positional conv raised


_SUPERLU = textwrap.dedent("""
    import json, resource, scipy.sparse, scipy.sparse.linalg
    d = scipy.sparse.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(300, 300))
    a = (scipy.sparse.kronsum(d, d) + 0.01 * scipy.sparse.identity(90000)).tocsc()
    vm = [int(line.split()[1]) * 1024 for line in open("/proc/self/status") if line.startswith("VmSize")][0]
    resource.setrlimit(resource.RLIMIT_AS, (vm + 20 * 2**20, vm + 20 * 2**20))
    try:
        scipy.sparse.linalg.splu(a)
    except Exception as exc:
        print(json.dumps([type(exc).__name__, str(exc)]))
""")


@pytest.fixture(scope="module")
def superlu_failure() -> Exception:
    """SuperLU's own words for a failed malloc, from a factorisation under a 20 MB address-space limit."""
    proc = subprocess.run([sys.executable, "-c", _SUPERLU], capture_output=True, text=True, timeout=300)
    kind, message = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"RuntimeError": RuntimeError, "MemoryError": MemoryError}[kind](message)


# ------------------------------------------------------------------------------------------- the classifier
@pytest.mark.parametrize("make", [numpy_failure, torch_failure, onednn_failure])
def test_every_librarys_failed_allocation_is_the_one_error(make) -> None:
    oom = out_of_memory(make(), needed=3 << 30, what="the network stage")
    assert isinstance(oom, OutOfMemoryError) and isinstance(oom, ScanTalkError)
    assert str(oom).startswith("out of memory: ") and "nothing was written" in str(oom)
    assert " MB more" in str(oom)  # how much: the library's request where it says it, else the stage's need


def test_superlus_failed_malloc_is_the_one_error(superlu_failure) -> None:
    assert is_out_of_memory(superlu_failure), superlu_failure


def test_the_request_a_library_names_is_the_amount_given() -> None:
    assert f"{8 * 2**50 / 2**20:,.0f} MB more" in str(out_of_memory(numpy_failure()))  # float64 x 2^50
    assert f"{4 * 2**42 / 2**20:,.0f} MB more" in str(out_of_memory(torch_failure()))  # float32 x 2^42


def test_other_errors_are_not_out_of_memory() -> None:
    for exc in (RuntimeError("shape mismatch"), ValueError("bad value"),
                RuntimeError("could not create a primitive descriptor for a convolution forward propagation primitive"),
                MeshError("cannot read mesh")):
        assert out_of_memory(exc) is None, exc
    assert user_error(MeshError("x")).args == ("x",)
    assert user_error(KeyError("bug")) is None


def test_a_reader_that_words_a_failed_allocation_as_bad_input_still_gives_the_one_error() -> None:
    try:
        try:
            raise torch_failure()
        except Exception:
            raise CheckpointError("x is not a readable PyTorch checkpoint") from None  # as checkpoint.py does
    except CheckpointError as exc:
        assert isinstance(user_error(exc), OutOfMemoryError)


def test_a_failure_on_a_pool_thread_is_the_one_error_when_re_raised() -> None:
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        future = pool.submit(torch.empty, 1 << 42)
        with pytest.raises(RuntimeError) as info:
            future.result()
    assert isinstance(user_error(info.value), OutOfMemoryError)


# ------------------------------------------------------------------------------------------- entry points
@pytest.fixture
def failing_hubert(monkeypatch):
    """HuBERT's positional conv fails on its pool thread, as in CI (the real torch allocator failure)."""
    from scantalk_addon.net import hubert

    def fail(self, x):
        torch.empty(1 << 42)

    monkeypatch.setattr(hubert.Hubert, "_positional", fail)


def _last_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert sum(line.startswith("error:") for line in lines) == 1, err
    return lines[-1]


def test_cli_animate_out_of_memory_on_huberts_thread_exits_2_with_one_line(oracle_dir, short_wav, tmp_path, capsys,
                                                                          failing_hubert) -> None:
    out = tmp_path / "out"
    out.mkdir()
    rc = cli.main(["animate", "--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", short_wav,
                   "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "-o", str(out / "a.npz"),
                   "--no-cache"])
    last = _last_error_line(capsys)
    assert rc == 2 and last.startswith("error: out of memory: ") and " MB more" in last
    assert list(out.iterdir()) == []


@pytest.fixture
def small_rig(oracle_dir, tmp_path) -> Path:
    from scantalk_addon.mesh.meshio import load_mesh

    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    deltas = np.random.default_rng(0).normal(0, 1e-3, (2,) + mesh.vertices.shape).astype(np.float32)
    path = tmp_path / "rig.npz"
    np.savez(path, neutral=mesh.vertices, deltas=deltas, names=np.array(["jawOpen", "mouthClose"]),
             triangles=mesh.triangles)
    np.save(tmp_path / "motion.npy", mesh.vertices[None].repeat(3, 0) + deltas[0][None])
    return path


@pytest.mark.parametrize("command", ["solve", "animate --rig"])
def test_cli_rig_commands_out_of_memory_exit_2_with_one_line(command, small_rig, oracle_dir, short_wav, tmp_path,
                                                              capsys, monkeypatch) -> None:
    from scantalk_addon.animate import command as animate_command
    from scantalk_addon.solve import command as solve_command

    huge = lambda *a, **k: np.empty(1 << 50)  # noqa: E731  (the solve's allocation fails in either command)
    monkeypatch.setattr(solve_command, "solve_and_write", huge)
    monkeypatch.setattr(animate_command, "solve_and_write", huge)
    out = tmp_path / "out"
    out.mkdir()
    if command == "solve":
        argv = ["solve", "--rig", str(small_rig), "--motion", str(tmp_path / "motion.npy"), "--align", "none"]
    else:
        argv = ["animate", "--rig", str(small_rig), "--audio", short_wav, "--no-cache",
                "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar")]
    rc = cli.main([*argv, "--output", str(out / "w.json")])
    last = _last_error_line(capsys)
    assert rc == 2 and last.startswith("error: out of memory: ") and "8,589,934,592 MB more" in last
    assert list(out.iterdir()) == []


def test_cli_align_out_of_memory_exits_2_with_one_line(oracle_dir, tmp_path, capsys, monkeypatch) -> None:
    from scantalk_addon.align import headfit

    monkeypatch.setattr(headfit, "fit_head", lambda *a, **k: torch.empty(1 << 42))  # align/head.py's one fit
    rc = cli.main(["align", "--mesh", str(oracle_dir / "flame_decimated.ply"), "--output", str(tmp_path / "T.json")])
    assert rc == 2 and _last_error_line(capsys).startswith("error: out of memory: ")
    assert not (tmp_path / "T.json").exists()


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_cli_train_and_evaluate_out_of_memory_exit_2_with_one_line(command, tmp_path, capsys, monkeypatch) -> None:
    from scantalk_addon.train import command as train_command

    monkeypatch.setattr(train_command, "_train" if command == "train" else "_evaluate",
                        lambda args: torch.empty(1 << 42))
    argv = (["train", "--data", str(tmp_path), "--out", str(tmp_path / "run")] if command == "train" else
            ["evaluate", "--data", str(tmp_path), "--out", str(tmp_path / "m.json")])
    rc = cli.main(argv)
    assert rc == 2 and _last_error_line(capsys).startswith("error: out of memory: ")


def test_batch_row_out_of_memory_is_a_failed_row_with_the_one_error(oracle_dir, short_wav, tmp_path,
                                                                    failing_hubert) -> None:
    from scantalk_addon.batch.plan import Task
    from scantalk_addon.batch.task import run_task

    task = Task(id="row1", line=2, mesh=str(oracle_dir / "flame_decimated.ply"), audio=short_wav, style="vocaset",
                align="none", strength=1.0, checkpoint=str(oracle_dir / "scantalk_random.pth.tar"),
                output=str(tmp_path / "row1.npy"), output_name="row1.npy", record=str(tmp_path / "row1.json"),
                input_hash="0" * 64, group="g")
    result = run_task(task)  # not raised: Dask would retry it on another worker, and fail the same way
    assert result.status == "failed" and result.error.startswith("out of memory: "), result
    assert list(tmp_path.iterdir()) == []


def test_worker_child_out_of_memory_is_an_error_event_blender_reports(monkeypatch, tmp_path) -> None:
    from scantalk_addon.worker import child
    from scantalk_addon.worker.process import error_from

    sent: list[dict] = []

    class Emit:
        def send(self, **msg):
            sent.append(msg)

    job_file = tmp_path / "job.json"
    job_file.write_text("{}")
    monkeypatch.setattr(child, "read_job", lambda path: {})
    monkeypatch.setattr(child, "run_job", lambda job, emit: (_ for _ in ()).throw(onednn_failure()))
    code = child._run_one(str(job_file), Emit(), 0.0)
    error = sent[-1]
    assert code == child.EXIT_INTERNAL  # a warm worker exits: its memory goes back
    assert error["type"] == "error" and error["kind"] == "OutOfMemoryError"
    rebuilt = error_from(error["kind"], error["message"])
    assert isinstance(rebuilt, OutOfMemoryError) and str(rebuilt).startswith("out of memory: ")


# ------------------------------------------------------------------------------------- checks before compute
def test_eigensolve_out_of_memory_is_not_called_a_degenerate_mesh(monkeypatch, superlu_failure) -> None:
    import scipy.sparse

    from scantalk_addon.mesh import geometry

    def fail(*args, **kwargs):
        raise superlu_failure

    monkeypatch.setattr(geometry.scipy.sparse.linalg, "eigsh", fail)
    n = 800
    lap = scipy.sparse.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n)).tocsc()
    with pytest.raises(type(superlu_failure)) as info:
        geometry.laplacian_eigenbasis(lap, np.ones(n), 16)
    assert is_out_of_memory(info.value) and not isinstance(info.value, MeshError)


def test_a_clip_whose_frames_cannot_fit_is_refused_before_any_compute(oracle_dir, short_wav, monkeypatch) -> None:
    from scantalk_addon import pipeline
    from scantalk_addon.mesh import headroom
    from scantalk_addon.mesh.meshio import load_mesh

    monkeypatch.setattr(headroom, "room", lambda: 1 << 10)  # 1 KiB left: less than half a second's frames
    monkeypatch.setattr(headroom, "_taken", True)  # (the buffers' own check is the same function)
    started = []
    monkeypatch.setattr(pipeline.ScanTalk, "audio_latent", lambda *a, **k: started.append(1))
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    with pytest.raises(OutOfMemoryError, match=r"^out of memory: this clip's frames and HuBERT states needed "
                                               r"[0-9,]+ MB more, with 0 MB left to this process"):
        pipeline.animate(mesh.vertices, mesh.triangles, short_wav, oracle_dir / "scantalk_random.pth.tar",
                         use_cache=False)
    assert started == []


def test_blas_buffers_are_refused_not_waited_for_when_they_cannot_fit(monkeypatch) -> None:
    from scantalk_addon.mesh import headroom

    monkeypatch.setattr(headroom, "room", lambda: 10 << 20)
    monkeypatch.setattr(headroom, "_taken", False)
    with pytest.raises(OutOfMemoryError, match="OpenBLAS's work buffers needed 160 MB more, with 10 MB left"):
        headroom.take_blas_buffers()


def test_hubert_stops_at_its_next_chunk_once_the_caller_failed(oracle_dir) -> None:
    import threading

    from scantalk_addon.errors import CancelledError
    from scantalk_addon.net.hubert import Hubert

    sd = torch.load(oracle_dir / "scantalk_random.pth.tar", map_location="cpu", weights_only=True)
    hub = Hubert.from_state_dict(sd["autoencoder_state_dict"])
    stop = threading.Event()
    stop.set()
    with pytest.raises(CancelledError):
        hub.extract_features(torch.zeros(16000), chunk=10, workers=2, stop=stop)
    with pytest.raises(CancelledError):
        hub.encode(torch.zeros(700, hub.conv_dim), window=150, overlap=30, workers=2, stop=stop)
