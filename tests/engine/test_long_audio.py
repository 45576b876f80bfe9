"""Clips of any length: block-wise attention, the chunked conv extractor, windows and their joins,
and a clean error when memory runs out.

transformers' HubertModel is the oracle for "equals global attention" (as in test_hubert.py).
"""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.io import wavfile

from scantalk_addon.net import hubert as hubert_mod
from scantalk_addon.errors import is_out_of_memory
from scantalk_addon.net.hubert import (EXACT_SECONDS, Hubert, attention, frame_count, window_frames,
                                   window_starts, window_weights)

import transformers  # test-only oracle

REPO = Path(__file__).resolve().parents[2]
PREFIX = "audio_encoder."
REL_TOL = 1e-5  # as test_hubert.py


def _max_rel(ours: torch.Tensor, ref: torch.Tensor) -> float:
    assert ours.shape == ref.shape
    return float((ours - ref).abs().max() / ref.abs().max())


@pytest.fixture(scope="module")
def oracle_sd(oracle_dir) -> dict[str, torch.Tensor]:
    return torch.load(oracle_dir / "scantalk_random.pth.tar", map_location="cpu", weights_only=True)[
        "autoencoder_state_dict"]


@pytest.fixture(scope="module")
def hub(oracle_sd) -> Hubert:
    return Hubert.from_state_dict(oracle_sd)


@pytest.fixture(scope="module")
def speech(oracle_dir) -> np.ndarray:
    """The two oracle clips back to back (16 kHz int16), about 8 s."""
    parts = [wavfile.read(oracle_dir / n)[1] for n in ("speech_a_16k.wav", "speech_b_16k.wav")]
    return np.concatenate(parts)


@pytest.fixture
def one_thread():
    """torch ops on one thread, as the engine runs them: two OpenMP threads per op stall whenever
    another process wants a core (this machine is shared)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _normalised(x: np.ndarray) -> torch.Tensor:
    x = x.astype(np.float64)
    return torch.from_numpy(((x - x.mean()) / np.sqrt(x.var() + 1e-7)).astype(np.float32))


def _speech_wave(speech: np.ndarray, seconds: float) -> torch.Tensor:
    n = int(16000 * seconds)
    return _normalised(np.tile(speech, n // len(speech) + 1)[:n])


# ---------------------------------------------------------------------------------- attention
@pytest.mark.parametrize("t", [100, 700])  # the dense path and the block-wise (SDPA) path
def test_attention_equals_dense_global_attention(t: int) -> None:
    gen = torch.Generator().manual_seed(t)
    q, k, v = (torch.randn(12, t, 64, generator=gen) for _ in range(3))
    q = q * 0.125
    scores = (q.double() @ k.double().transpose(1, 2)).softmax(-1)  # (H, T, T), float64
    ref = (scores @ v.double()).float()
    assert _max_rel(attention(q, k, v), ref) <= 1e-6


def test_sdpa_path_does_not_hold_the_score_matrix() -> None:
    # 12 heads x 6,000^2 float32 scores would be 1.7 GB; the block-wise kernel needs a few MB.
    import resource

    t = 6000
    q, k, v = (torch.randn(12, t, 64) for _ in range(3))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with torch.inference_mode():
        out = attention(q * 0.125, k, v)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert out.shape == (12, t, 64)
    assert grown_mb < 200, f"peak RSS grew by {grown_mb:.0f} MB"


def test_clip_of_the_exact_length_equals_transformers_global_attention(hub, oracle_sd, speech, one_thread) -> None:
    # EXACT_SECONDS (64 s) of speech at 30 fps: 1,919 frames, one window, attention over all of them.
    config = transformers.HubertConfig(
        num_hidden_layers=2, hidden_size=768, num_attention_heads=12, intermediate_size=256, conv_dim=(64,) * 7,
        conv_kernel=(10, 3, 3, 3, 3, 2, 2), conv_stride=(5, 2, 2, 2, 2, 2, 2), conv_bias=False,
        num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=16, feat_extract_norm="group",
        feat_extract_activation="gelu", hidden_act="gelu", do_stable_layer_norm=False, layer_norm_eps=1e-5)
    ref_model = transformers.HubertModel(config).eval()
    sub = {k[len(PREFIX):]: v for k, v in oracle_sd.items() if k.startswith(PREFIX)}
    pos = "encoder.pos_conv_embed.conv."
    sub = {k.replace(pos + "weight_g", pos + "parametrizations.weight.original0")
           .replace(pos + "weight_v", pos + "parametrizations.weight.original1"): v for k, v in sub.items()}
    ref_model.load_state_dict(sub, strict=True)
    wave = _speech_wave(speech, EXACT_SECONDS)
    ours = hub(wave, fps=30)
    with torch.no_grad():
        conv = ref_model.feature_extractor(wave[None])  # (1, C, T50)
        n = frame_count(conv.shape[2], 30)
        conv = F.interpolate(conv, size=n, mode="linear", align_corners=True).transpose(1, 2)
        ref = ref_model.encoder(ref_model.feature_projection(conv)).last_hidden_state[0]
    assert n <= window_frames(30)[0] and ours.shape == (n, 768) and n == 1919
    assert _max_rel(ours, ref) <= REL_TOL


# ---------------------------------------------------------------------- conv feature extractor
@pytest.mark.parametrize("workers", [1, 2])
def test_chunked_feature_extractor_equals_one_piece(hub, speech, workers: int) -> None:
    wave = _speech_wave(speech, 3.01)  # 150 frames: chunks of 7 leave a short last one
    whole = hub.extract_features(wave, chunk=10**6)
    chunked = hub.extract_features(wave, chunk=7, workers=workers)
    assert chunked.shape == whole.shape == (150, 64)
    torch.testing.assert_close(chunked, whole, rtol=1e-6, atol=1e-6)


def test_positional_conv_in_blocks_equals_one_conv(hub, monkeypatch) -> None:
    x = torch.randn(301, 768, generator=torch.Generator().manual_seed(3))
    k = hub.pos_kernel
    one = F.conv1d(x.t()[None], hub.pos_weight, hub.pos_bias, padding=k // 2, groups=hub.pos_groups)[:, :, :-1]
    one = F.gelu(one)[0].t()
    monkeypatch.setattr(hubert_mod, "_POS_ROWS", 64)
    torch.testing.assert_close(hub._positional(x), one, rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------------------------- windows
def test_windows_cover_the_clip_with_the_overlap_and_weights_sum_to_one_in_joins() -> None:
    for t in (1921, 2000, 3600, 4000, 10**5):
        starts = window_starts(t, 1920, 240)
        assert starts[0] == 0 and starts[-1] == t - 1920
        assert all(b - a <= 1920 - 239 for a, b in zip(starts, starts[1:]))  # overlap >= 240 (rounding: 239)
        w = window_weights(len(starts), 1920, 240)
        total = torch.zeros(t)
        for a, wi in zip(starts, w):
            total[a:a + 1920] += wi
        assert float(total.min()) > 0
    assert window_starts(1920, 1920, 240) == [0]
    with pytest.raises(ValueError):
        window_starts(5000, 100, 50)


def test_windows_on_threads_give_the_same_result_and_one_window_is_global_attention(hub, one_thread) -> None:
    # one torch thread here as on the pool's threads: bit-for-bit equality must not hang on MKL's split
    feats = torch.randn(700, 64, generator=torch.Generator().manual_seed(5))
    one = hub.encode(feats, workers=1)
    torch.testing.assert_close(hub.encode(feats, window=700, overlap=100), one, rtol=0, atol=0)
    windowed = hub.encode(feats, window=150, overlap=30, workers=1)  # 6 windows
    torch.testing.assert_close(hub.encode(feats, window=150, overlap=30, workers=2), windowed, rtol=0, atol=0)
    # Inside the first window, away from its cross-fade, each frame is that window encoded alone.
    torch.testing.assert_close(windowed[:100], hub.encode(feats[:150])[:100], rtol=0, atol=0)
    assert (windowed - one).abs().max() > 1e-3  # a window sees less context than the whole clip


def _steps(disp: np.ndarray) -> np.ndarray:
    """Frame-to-frame motion: RMS over vertices of x[t + 1] - x[t], (T - 1,) metres."""
    return np.sqrt((np.diff(disp.astype(np.float64), axis=0) ** 2).sum(-1).mean(-1))


def _joins(t: int) -> np.ndarray:
    """(t - 1,) True for the steps into, within and out of each cross-fade [start(i+1), end(i))."""
    window, overlap = window_frames(30)
    starts = window_starts(t, window, overlap)
    inside = np.zeros(t - 1, bool)
    for nxt, cur in zip(starts[1:], starts[:-1]):
        inside[nxt - 1:cur + window] = True
    return inside


def test_windowed_clip_has_no_seam_at_the_joins(oracle_dir, speech, monkeypatch, one_thread) -> None:
    """Windows of 3 s overlapping 1 s (instead of 64 s / 8 s) on 12 s through the whole network.

    Speech: the largest frame-to-frame motion in and around the cross-fades is no larger than the
    largest elsewhere. A steady tone (every 50 Hz frame the same, so the exact output stands still
    away from the clip's ends) shows what a join does on its own: cross-faded, its steps are a tiny
    fraction of speech motion and several times smaller than where windows are butted (no fade).
    """
    from scantalk_addon.net.diffusion_net import FrameDecoder, SpectralOperators, decode_frames
    from scantalk_addon.mesh.meshio import load_mesh
    from scantalk_addon.net.model import ScanTalk
    from scantalk_addon.mesh.opcache import load_or_compute

    model = ScanTalk.from_checkpoint(oracle_dir / "scantalk_random.pth.tar")
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    v = torch.from_numpy(mesh.vertices.astype(np.float32))
    o, _ = load_or_compute(v.numpy(), mesh.triangles, k=128, use_cache=False)
    ops = SpectralOperators.from_numpy(o.mass, o.evals, o.evecs, o.grad_x, o.grad_y)
    decoder = FrameDecoder(model.decoder, model.vertex_features(v, ops), ops)
    monkeypatch.setattr(hubert_mod, "EXACT_SECONDS", 3.0)

    def motion(wave: torch.Tensor, overlap_s: float) -> np.ndarray:
        monkeypatch.setattr(hubert_mod, "OVERLAP_SECONDS", overlap_s)
        return _steps(decode_frames(decoder, model.audio_latent(wave, 30, workers=1)).numpy())

    talk = motion(_speech_wave(speech, 12.0), 1.0)
    inside = _joins(len(talk) + 1)
    assert len(window_starts(len(talk) + 1, *window_frames(30))) == 6 and 0.2 < inside.mean() < 0.6
    assert talk[inside].max() <= talk[~inside].max(), (talk[inside].max(), talk[~inside].max())

    t = np.arange(16000 * 12) / 16000
    tone = _normalised(sum(np.sin(2 * np.pi * 50 * k * t + k) / k for k in (2, 3, 5, 8, 13)))
    faded, butted = motion(tone, 1.0), motion(tone, 0.0)
    assert faded[inside].max() <= 0.01 * np.median(talk)
    butted_joins = _joins(len(butted) + 1)  # 4 windows of 3 s end to end
    assert butted[butted_joins].max() >= 3 * faded[inside].max()


# ------------------------------------------------------------------------------ out of memory
# (every library's failed allocation and every entry point: tests/engine/test_out_of_memory.py)
def test_failed_torch_allocation_counts_as_out_of_memory() -> None:
    try:
        torch.empty(1 << 42)  # 16 TiB: the kernel refuses it at once
    except RuntimeError as exc:
        assert is_out_of_memory(exc), str(exc)
    else:  # pragma: no cover
        pytest.fail("a 16 TiB tensor was allocated")
    assert is_out_of_memory(MemoryError())
    assert not is_out_of_memory(RuntimeError("shape mismatch"))


_LIMITED = textwrap.dedent("""
    import importlib, resource, sys
    import scantalk_addon.pipeline, scantalk_addon.mesh.geometry, scipy.sparse.linalg  # imports before the limit
    main = importlib.import_module(sys.argv[1]).main
    vm = [int(line.split()[1]) * 1024 for line in open("/proc/self/status") if line.startswith("VmSize")][0]
    limit = vm + int(sys.argv[2]) * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    sys.exit(main(sys.argv[3:]))
""")
# Address space left after the imports. Before issue 24, 200 MB hung for ever: OpenBLAS (under SuperLU, in
# the eigensolve) retries a buffer it cannot map in a loop (mesh/headroom.py). A limit only turns a hang
# into a failure here: the subprocess timeout is generous and no test asserts a duration.
SPARE_MB = (50, 200, 500)
_HANG_S = 420


@pytest.fixture(scope="module")
def six_minutes(speech, tmp_path_factory) -> Path:
    """6 min of speech: on FLAME (10,800 frames, 5,023 vertices, 3) float32 = 650 MB of output alone."""
    audio = tmp_path_factory.mktemp("long") / "long.wav"
    n = 16000 * 360
    wavfile.write(audio, 16000, np.tile(speech, n // len(speech) + 1)[:n])
    return audio


def _limited(module: str, spare_mb: int, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", _LIMITED, module, str(spare_mb), *args],
                          capture_output=True, text=True, cwd=REPO, timeout=_HANG_S,
                          env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "2"})


@pytest.mark.parametrize("spare_mb", SPARE_MB)
def test_cli_out_of_memory_is_one_error_line_exit_2_and_nothing_written(oracle_dir, six_minutes, tmp_path,
                                                                       spare_mb) -> None:
    # The compact output needs the whole (T, V, 3) array (650 MB), more than any of these limits leave:
    # the job fails, at the room check or at an allocation in whichever library, never hangs.
    out = tmp_path / "out" / "anim.npz"
    out.parent.mkdir()
    proc = _limited("scantalk_addon.cli", spare_mb, "animate", "--mesh", str(oracle_dir / "FLAME_sample.ply"),
                    "--audio", str(six_minutes), "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
                    "-o", str(out), "--no-cache")
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert last.startswith("error: out of memory") and "nothing was written" in last, last
    assert re.search(r"needed [0-9,]+ MB", last), last  # how much it needed
    assert "Traceback" not in proc.stderr
    assert list(out.parent.iterdir()) == []


@pytest.mark.parametrize("spare_mb", (150, 300))
def test_streamed_output_under_any_limit_ends_done_or_in_the_one_error(oracle_dir, six_minutes, tmp_path,
                                                                      spare_mb) -> None:
    # A .pc2 is streamed: no (T, V, 3) array, so whether it fits depends on where HuBERT, the operators and
    # the decoder stand when the limit is reached. Either it is done, or it is the one error; never a hang,
    # never a traceback, never a partial file.
    out = tmp_path / "out" / "anim.pc2"
    out.parent.mkdir()
    proc = _limited("scantalk_addon.cli", spare_mb, "animate", "--mesh", str(oracle_dir / "FLAME_sample.ply"),
                    "--audio", str(six_minutes), "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"),
                    "-o", str(out), "--no-cache")
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    if proc.returncode == 0:
        assert [p.name for p in out.parent.iterdir()] == ["anim.pc2"]
    else:
        last = proc.stderr.strip().splitlines()[-1]
        assert proc.returncode == 2 and last.startswith("error: out of memory") and "nothing was written" in last
        assert list(out.parent.iterdir()) == []


def test_worker_out_of_memory_is_a_clean_error_event(oracle_dir, six_minutes, tmp_path) -> None:
    from scantalk_addon.errors import OutOfMemoryError
    from scantalk_addon.mesh.meshio import load_mesh
    from scantalk_addon.worker import jobs

    mesh = load_mesh(oracle_dir / "FLAME_sample.ply")
    out = tmp_path / "out" / "anim.npz"
    out.parent.mkdir()
    spec = {"audio": str(six_minutes), "checkpoint": str(oracle_dir / "scantalk_random.pth.tar"),
            "style": "vocaset", "align": "none", "use_cache": False, "threads": 2, "output": str(out),
            "output_format": "compact"}
    job = jobs.WorkerJob(spec, workdir=tmp_path / "job",
                         argv=[sys.executable, "-c", _LIMITED, "scantalk_addon.worker.child", "200"])
    job.stage_arrays(mesh.vertices, mesh.triangles)
    job.start()
    try:
        with pytest.raises(OutOfMemoryError, match=r"^out of memory.*needed [0-9,]+ MB.*nothing was written"):
            job.wait(timeout=_HANG_S)
    finally:
        job.cleanup()
    assert list(out.parent.iterdir()) == []
