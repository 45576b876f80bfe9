"""Outputs streamed from the decoder (issue 7: a 60-minute clip without its 6.5 GB frame array).

formats.FrameStream writes .npy / .pc2 frame by frame; motion.MotionStream applies the motion
controls to frames that arrive in order; pipeline.animate(sink=) feeds them. The streamed bytes
must equal the in-memory path's bit for bit, and a run that stops midway leaves nothing.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest

from scantalk_addon import cli, pipeline
from scantalk_addon.net import diffusion_net
from scantalk_addon.formats import frames as formats
from scantalk_addon.errors import CancelledError, OutputError
from scantalk_addon.formats.frames import FrameStream, stream_output, write_output
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.motion.controls import MotionControls, MotionStream, apply_motion


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


# ----------------------------------------------------------------------------- MotionStream


@pytest.mark.parametrize("controls", [
    MotionControls(),
    MotionControls(strength=1.7),
    MotionControls(smoothing=3.0),
    MotionControls(smoothing=30.0, offset=-7, blend_frames=20),  # the widest window scipy uses here
    MotionControls(offset=5, blend_frames=300),
    MotionControls(offset=-300),  # shifted wholly out of the clip: all rest pose
    MotionControls(smoothing=7.3, offset=13, blend_frames=9, strength=0.3),
])
@pytest.mark.parametrize("n_frames", [1, 2, 37, 301])
def test_motion_stream_equals_apply_motion_bit_for_bit(controls, n_frames):
    disp = np.random.default_rng(n_frames).normal(size=(n_frames, 11, 3)).astype(np.float32)
    want = apply_motion(disp, controls)
    for chunk, min_run in ((1, 1), (3, 5), (64, 64)):
        runs: list[tuple[int, np.ndarray]] = []
        stream = MotionStream(controls, n_frames, (11, 3), lambda a, r, runs=runs: runs.append((a, r.copy())),
                              min_run=min_run)
        for i in range(0, n_frames, chunk):
            stream.push(disp[i:i + chunk])
        stream.close()
        starts = [a for a, _ in runs]
        assert starts == list(np.cumsum([0] + [len(r) for _, r in runs])[:-1])  # in order, no gap
        got = np.concatenate([r for _, r in runs])
        assert got.shape == want.shape and got.dtype == np.float32
        np.testing.assert_array_equal(_bits(got), _bits(want))
        if controls.smoothing:  # the window is bounded: about two radii beyond the run being made
            assert max(len(r) for _, r in runs) <= max(min_run, chunk) + 2 * 52 + chunk


def test_motion_stream_refuses_too_many_or_too_few_frames():
    stream = MotionStream(MotionControls(), 4, (2, 3), lambda a, r: None)
    stream.push(np.zeros((3, 2, 3), np.float32))
    with pytest.raises(ValueError, match="at most 4"):
        stream.push(np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match="4 frames but 3 were pushed"):
        stream.close()


# ----------------------------------------------------------------------------- FrameStream


def _frames(t: int = 7, v: int = 5) -> np.ndarray:
    return np.random.default_rng(3).normal(size=(t, v, 3)).astype(np.float32)


@pytest.mark.parametrize("suffix", [".npy", ".pc2"])
@pytest.mark.parametrize("chunk", [1, 3, 7])
def test_frame_stream_writes_the_bytes_write_output_writes(tmp_path, suffix, chunk):
    frames = _frames()
    write_output(tmp_path / f"whole{suffix}", frames)
    with FrameStream(tmp_path / f"streamed{suffix}") as stream:
        stream.begin(*frames.shape[:2])
        for i in range(0, len(frames), chunk):
            stream.write(i, frames[i:i + chunk])
        assert stream.commit() == tmp_path / f"streamed{suffix}"
    assert (tmp_path / f"streamed{suffix}").read_bytes() == (tmp_path / f"whole{suffix}").read_bytes()
    assert sorted(os.listdir(tmp_path)) == sorted([f"whole{suffix}", f"streamed{suffix}"])  # no temp file left


@pytest.mark.parametrize("suffix", [".npy", ".pc2"])
def test_frame_stream_left_midway_leaves_the_old_file_and_no_temp(tmp_path, suffix):
    out = tmp_path / f"anim{suffix}"
    out.write_bytes(b"the previous result")
    frames = _frames()
    with pytest.raises(MemoryError):
        with FrameStream(out) as stream:
            stream.begin(*frames.shape[:2])
            stream.write(0, frames[:3])
            assert len(os.listdir(tmp_path)) == 2  # the destination and the hidden temporary file
            raise MemoryError
    assert os.listdir(tmp_path) == [out.name] and out.read_bytes() == b"the previous result"


def test_frame_stream_refuses_gaps_and_an_incomplete_commit(tmp_path):
    frames = _frames()
    with FrameStream(tmp_path / "a.npy") as stream:
        stream.begin(*frames.shape[:2])
        stream.write(0, frames[:2])
        with pytest.raises(ValueError, match="do not follow the 2 written"):
            stream.write(3, frames[3:5])
        with pytest.raises(ValueError, match="2 of 7 frames were written; nothing was kept"):
            stream.commit()
    assert os.listdir(tmp_path) == []
    assert stream_output(tmp_path / "x.glb") is None and stream_output(tmp_path / "frames/") is None
    with pytest.raises(OutputError, match="only .npy and .pc2"):
        FrameStream(tmp_path / "x.npz")


# ----------------------------------------------------------------------------- through the pipeline


class _Collect:
    """A sink that keeps what it gets, checking the order."""

    def __init__(self) -> None:
        self.runs: list[np.ndarray] = []
        self.shape: tuple[int, int] | None = None

    def begin(self, n_frames: int, n_vertices: int) -> None:
        self.shape = (n_frames, n_vertices)

    def write(self, start: int, frames: np.ndarray) -> None:
        assert start == sum(len(r) for r in self.runs)
        self.runs.append(np.array(frames, copy=True))


@pytest.fixture(scope="module")
def flame_small(oracle_dir):
    return load_mesh(oracle_dir / "flame_decimated.ply")


@pytest.fixture(scope="module")
def clip(oracle_dir, cut_wav) -> str:
    return cut_wav(oracle_dir / "speech_a_16k.wav", 1.5)


@pytest.fixture
def small_chunks(monkeypatch):
    """Two frames per decoder chunk (two threads: they finish out of order) and sink runs of 3 frames."""
    monkeypatch.setattr(diffusion_net, "frames_per_chunk", lambda *a, **k: 2)
    monkeypatch.setattr(pipeline, "SINK_RUN_BYTES", 3 * 12 * 2533)


@pytest.mark.parametrize("kwargs", [
    {},
    {"align": "blender", "region": "half", "motion": MotionControls(strength=1.3, smoothing=4.0, offset=-3,
                                                                    blend_frames=10)},
    {"proxy": 800, "align": "auto", "motion": MotionControls(smoothing=2.5, offset=4)},
], ids=["plain", "aligned-region-controls", "proxy-controls"])
def test_streamed_frames_equal_the_in_memory_frames_bit_for_bit(flame_small, clip, oracle_dir, tmp_path,
                                                                 small_chunks, kwargs):
    mesh = flame_small
    kwargs = dict(kwargs)
    if kwargs.get("region") == "half":
        kwargs["region"] = np.where(np.arange(len(mesh.vertices)) < 1500, np.linspace(0.2, 1.0, len(mesh.vertices)), 0.0)
    ckpt = oracle_dir / "scantalk_random.pth.tar"
    whole = pipeline.animate(mesh.vertices, mesh.triangles, clip, ckpt, cache_dir=tmp_path, threads=2, **kwargs)
    sink = _Collect()
    streamed = pipeline.animate(mesh.vertices, mesh.triangles, clip, ckpt, cache_dir=tmp_path, threads=2,
                                sink=sink, **kwargs)
    assert streamed.frames is None and (streamed.n_frames, streamed.n_vertices) == whole.frames.shape[:2]
    assert sink.shape == whole.frames.shape[:2] and max(len(r) for r in sink.runs) <= 3
    assert (streamed.proxy_vertices is None) == ("proxy" not in kwargs)
    np.testing.assert_array_equal(_bits(np.concatenate(sink.runs)), _bits(whole.frames))


# ----------------------------------------------------------------------------- the CLI, stopped midway


class _DiskFull:
    """A file object whose writes fail with ENOSPC after `after` of them."""

    def __init__(self, fh, after: int) -> None:
        self.fh, self.left = fh, after

    def write(self, data):
        if self.left <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.left -= 1
        return self.fh.write(data)

    def __getattr__(self, name):
        return getattr(self.fh, name)


@pytest.mark.parametrize("failure, code, words", [
    ("memory", 2, "error: out of memory: "),
    ("disk", 2, "error: cannot write output "),
    ("cancel", 2, "error: cancelled"),
    ("interrupt", 130, "error: interrupted; nothing was written"),
])
def test_cli_stopped_midway_through_the_stream_leaves_the_previous_file(flame_small, clip, oracle_dir, tmp_path,
                                                                         monkeypatch, capsys, small_chunks,
                                                                         failure, code, words):
    out = tmp_path / "out" / "anim.pc2"
    out.parent.mkdir()
    out.write_bytes(b"the previous result")
    writes: list[int] = []
    real_write, real_begin = FrameStream.write, FrameStream.begin

    def begin(self, n_frames, n_vertices):
        real_begin(self, n_frames, n_vertices)
        if failure == "disk":
            self._fh = _DiskFull(self._fh, after=4)  # the header and three runs

    def write(self, start, frames):
        writes.append(start)
        if len(writes) == 3 and failure != "disk":
            raise {"memory": MemoryError(), "cancel": CancelledError("cancelled by the user; nothing was written"),
                   "interrupt": KeyboardInterrupt()}[failure]
        real_write(self, start, frames)

    monkeypatch.setattr(FrameStream, "begin", begin)
    monkeypatch.setattr(FrameStream, "write", write)
    monkeypatch.setenv("SCANTALK_CACHE_DIR", str(tmp_path / "cache"))
    rc = cli.main(["animate", "--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", clip,
                   "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == code, err
    assert err.strip().splitlines()[-1].startswith(words) and "Traceback" not in err
    assert len(writes) >= 3  # it did stop midway: the frames had begun to go to the file
    assert os.listdir(out.parent) == ["anim.pc2"] and out.read_bytes() == b"the previous result"


def test_cli_writes_npy_and_pc2_through_the_stream(flame_small, clip, oracle_dir, tmp_path, monkeypatch):
    """The CLI's .npy/.pc2 go through FrameStream (nothing of the (T, V, 3) array is returned)."""
    seen: list[str] = []
    real = formats.stream_output

    def spy(path):
        stream = real(path)
        seen.append(type(stream).__name__ if stream is not None else "None")
        return stream

    monkeypatch.setattr(formats, "stream_output", spy)
    monkeypatch.setenv("SCANTALK_CACHE_DIR", str(tmp_path / "cache"))
    for name in ("a.npy", "a.pc2"):
        assert cli.main(["animate", "--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", clip,
                         "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "-o", str(tmp_path / name)]) == 0
    assert seen == ["FrameStream", "FrameStream"]
    npy = np.load(tmp_path / "a.npy")
    pc2, _, _ = formats.read_pc2(tmp_path / "a.pc2")
    assert npy.shape[1:] == (2533, 3) and len(npy) > 1
    np.testing.assert_array_equal(_bits(pc2), _bits(npy))
    assert sorted(p.name for p in Path(tmp_path).iterdir()) == ["a.npy", "a.pc2", "cache"]


# ----------------------------------------------------------------------------- audio read in blocks


def _reference_model_input(path) -> np.ndarray:
    """The one-piece computation: whole file → float64 → mono mean → resample_poly → normalise."""
    from scipy.io import wavfile
    from scipy.signal import resample_poly

    rate, data = wavfile.read(path)
    x = data.astype(np.float64)
    if data.dtype == np.uint8:
        x = (x - 128.0) / 128.0
    elif data.dtype.kind == "i":
        x /= float(1 << (data.dtype.itemsize * 8 - 1))
    x = x.mean(axis=1) if x.ndim == 2 else x
    if rate != 16000:
        g = np.gcd(16000, rate)
        x = resample_poly(x, 16000 // g, rate // g)
    return ((x - x.mean()) / np.sqrt(x.var() + 1e-7)).astype(np.float32)


@pytest.mark.parametrize("rate, channels, dtype", [
    (22050, 1, "int16"), (44100, 2, "int16"), (48000, 2, "float32"), (8000, 1, "uint8"), (16000, 3, "int32"),
])
def test_wav_read_and_resampled_in_blocks_equals_the_one_piece_computation(tmp_path, monkeypatch, oracle_dir,
                                                                           rate, channels, dtype):
    from scipy.io import wavfile

    from scantalk_addon.audio import waveform as audio

    _, speech = wavfile.read(oracle_dir / "speech_a_16k.wav")
    n = int(rate * 2.3) + 7
    x = np.resize(speech, n * channels).reshape(n, channels) / 32768.0 * np.linspace(1.0, 0.6, channels)
    data = {"int16": lambda: (x * 32767).astype(np.int16), "int32": lambda: (x * (2**31 - 1)).astype(np.int32),
            "float32": lambda: x.astype(np.float32), "uint8": lambda: (x * 127 + 128).astype(np.uint8)}[dtype]()
    path = tmp_path / "clip.wav"
    wavfile.write(path, rate, data if channels > 1 else data[:, 0])
    want = _reference_model_input(path)
    blocks: list[int] = []
    real = audio._WavBlocks.block
    monkeypatch.setattr(audio._WavBlocks, "block", lambda self, a, b: blocks.append(b - a) or real(self, a, b))
    for step in (1000, 1 << 20):
        monkeypatch.setattr(audio, "READ_BLOCK", step)
        blocks.clear()
        got = audio.load_audio(path)
        np.testing.assert_array_equal(_bits(got), _bits(want))
        assert (len(blocks) > n // 1000) if step == 1000 else (len(blocks) == 1)


def test_a_long_wav_is_never_in_memory_as_float64_samples(tmp_path, monkeypatch):
    """40 s of 48 kHz stereo: the whole-file path held the (N, 2) float64 samples (30.7 MB) and more; the
    blocks hold the 16 kHz mono float64 result (5.1 MB), one temporary of its size, and a block."""
    import tracemalloc

    from scipy.io import wavfile

    from scantalk_addon.audio import waveform as audio

    n = 48000 * 40
    t = np.arange(n) / 48000
    stereo = np.stack([np.sin(2 * np.pi * 220 * t), np.sin(2 * np.pi * 330 * t)], axis=1) * 12000
    wavfile.write(tmp_path / "long.wav", 48000, stereo.astype(np.int16))
    del t, stereo
    monkeypatch.setattr(audio, "READ_BLOCK", 1 << 16)
    tracemalloc.start()
    try:
        wave = audio.load_audio(tmp_path / "long.wav")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    out64 = wave.shape[0] * 8
    assert wave.shape == (16000 * 40,)
    assert peak < 2.5 * out64 + 6 * (1 << 16) * 2 * 8, f"peak {peak / 2**20:.1f} MB"
