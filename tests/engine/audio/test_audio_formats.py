"""Audio beyond WAV (issue 12): FLAC/OGG/MP3 through the optional `soundfile` decoder on the command
line, decoded samples (`Waveform`, what Blender's `aud` hands the worker), the strip window maths, and
clear refusals of what cannot be decoded. The FLAC/MP3 fixtures are written with soundfile itself,
so CI needs no ffmpeg.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io.wavfile
import soundfile

from scantalk_addon.worker import jobs
from scantalk_addon.motion import timing
from scantalk_addon.audio.waveform import Waveform, load_audio, read_audio
from scantalk_addon.errors import AudioError
from scantalk_addon.formats.frames import read_pc2
from scantalk_addon.mesh.meshio import load_mesh

TOL_MAX, TOL_RMS = 1e-5, 1e-6


@pytest.fixture(scope="module")
def speech(oracle_dir) -> tuple[int, np.ndarray]:
    rate, data = scipy.io.wavfile.read(oracle_dir / "speech_b_16k.wav")
    assert rate == 16000 and data.dtype == np.int16 and data.ndim == 1
    return rate, data


@pytest.fixture(scope="module")
def encoded(tmp_path_factory, speech) -> dict[str, Path]:
    """The oracle speech as lossless FLAC (the same int16 samples), Ogg Vorbis and MP3."""
    rate, data = speech
    d = tmp_path_factory.mktemp("formats")
    out = {"flac": d / "speech.flac", "ogg": d / "speech.ogg", "mp3": d / "speech.mp3"}
    soundfile.write(out["flac"], data, rate, subtype="PCM_16")
    soundfile.write(out["ogg"], data, rate, subtype="VORBIS")
    soundfile.write(out["mp3"], data, rate, format="MP3")
    return out


def _message(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg, "messages are shown on one line in Blender's status bar"
    return msg


# ------------------------------------------------------------------ decoding


def test_flac_at_16k_mono_decodes_to_exactly_the_wav_input(oracle_dir, encoded) -> None:
    np.testing.assert_array_equal(load_audio(encoded["flac"]), load_audio(oracle_dir / "speech_b_16k.wav"))


def test_lossy_formats_keep_the_length_and_the_speech(oracle_dir, encoded, speech) -> None:
    ref = load_audio(oracle_dir / "speech_b_16k.wav")
    for fmt in ("ogg", "mp3"):
        y = load_audio(encoded[fmt])
        assert y.shape == ref.shape, (fmt, y.shape, ref.shape)
        # a lossy codec (and the MP3 decoder's alignment) changes samples, not the speech: the
        # envelopes (20 ms RMS) stay strongly correlated
        env = [np.sqrt((a[: len(a) // 320 * 320].reshape(-1, 320).astype(np.float64) ** 2).mean(1)) for a in (y, ref)]
        assert np.corrcoef(*env)[0, 1] > 0.9, fmt


def test_wav_is_still_read_by_the_wav_reader(oracle_dir, speech) -> None:
    rate, data = read_audio(oracle_dir / "speech_b_16k.wav")
    assert rate == 16000 and data.shape == (len(speech[1]), 1)
    np.testing.assert_array_equal(data[:, 0], speech[1] / 32768.0)


def test_decoded_waveform_goes_through_the_same_mix_resample_and_normalisation(tmp_path) -> None:
    rng = np.random.default_rng(3)
    x = (0.3 * rng.standard_normal((22050, 2))).astype(np.float32)  # 0.5 s stereo at 44.1 kHz
    path = tmp_path / "st.wav"
    scipy.io.wavfile.write(path, 44100, x)
    np.testing.assert_array_equal(load_audio(Waveform(x, 44100)), load_audio(path))
    # a scale factor (aud converts int16 with another divisor than scipy) is normalised away
    y = load_audio(Waveform(x * (32768 / 32767), 44100))
    assert np.abs(y - load_audio(path)).max() < 1e-5


@pytest.mark.parametrize("samples, fragment", [
    (np.zeros((0, 1), np.float32), "no audio samples"),
    (np.array([0.1, np.nan, 0.2] * 500, np.float32), "NaN or infinite"),
])
def test_bad_decoded_waveform_is_refused(samples, fragment) -> None:
    with pytest.raises(AudioError) as exc:
        load_audio(Waveform(samples, 16000))
    assert fragment in _message(exc)


# ------------------------------------------------------------------ refusals


def test_missing_soundfile_names_the_package_to_install(encoded, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "soundfile", None)  # import soundfile -> ImportError
    with pytest.raises(AudioError) as exc:
        load_audio(encoded["flac"])
    msg = _message(exc)
    assert "FLAC" in msg and "pip install soundfile" in msg and "ffmpeg -i in.flac out.wav" in msg


def test_corrupt_mp3_is_refused_as_corrupt(tmp_path) -> None:
    bad = tmp_path / "broken.mp3"
    bad.write_bytes(b"ID3\x04\x00\x00\x00\x00\x00\x10" + np.random.default_rng(7).bytes(4000))
    with pytest.raises(AudioError) as exc:
        load_audio(bad)
    msg = _message(exc)
    assert "cannot decode" in msg and "MP3" in msg and "corrupt" in msg and str(bad) in msg


def test_truncated_flac_is_refused(tmp_path, encoded) -> None:
    bad = tmp_path / "cut.flac"
    bad.write_bytes(encoded["flac"].read_bytes()[:30])
    with pytest.raises(AudioError) as exc:
        load_audio(bad)
    assert "cannot decode" in _message(exc)


@pytest.mark.parametrize("head, fragment", [
    (b"\x00\x00\x00\x20ftypM4A \x00\x00\x00\x00", "AAC/M4A"),
    (b"\x1aE\xdf\xa3\x9fB\x86\x81\x01B\xf7\x81\x01B\xf2\x81", "video"),
])
def test_aac_and_video_say_how_to_extract_the_speech(tmp_path, head, fragment) -> None:
    path = tmp_path / "clip.bin"
    path.write_bytes(head + bytes(2000))
    with pytest.raises(AudioError) as exc:
        load_audio(path)
    msg = _message(exc)
    assert fragment in msg and "ffmpeg -i clip.bin -vn" in msg


# ------------------------------------------------------------------ strip window


def test_strip_window_is_the_trim_and_the_visible_length_in_seconds() -> None:
    # sound starting at frame 10, left handle trimmed by 12 frames, 104 frames visible, 30 fps
    assert timing.strip_audio_window(12, 104, 30.0) == (0.4, 0.4 + 104 / 30.0)
    start, end = timing.strip_audio_window(12, 104, 30.0, sound_offset_s=0.01)
    assert abs(start - 0.41) < 1e-12 and abs(end - start - 104 / 30.0) < 1e-12
    assert timing.strip_audio_window(0, 0, 24.0) == (0.0, 0.0)
    with pytest.raises(ValueError):
        timing.strip_audio_window(0, 10, 0.0)


def test_sample_range_takes_the_first_sample_at_or_after_each_time() -> None:
    start, end = timing.strip_audio_window(12, 104, 30.0)
    assert timing.sample_range(start, end, 16000) == (6400, 61866)  # 0.4 s; 3.8667 s = sample 61866.67
    assert timing.sample_range(0.4, 1.0, 44100) == (17640, 44100)
    assert timing.sample_range(0.29, 0.5, 100) == (29, 50)  # 0.29 * 100 = 28.999999999999996 is sample 29


# ------------------------------------------------------------------ end to end


def _cli(run_cli, oracle_dir: Path, tmp_path: Path, audio: Path, out: Path) -> np.ndarray:
    """`animate` through cli.main in this process (the engine conftest's run_cli)."""
    r = run_cli(["animate", "--mesh", str(oracle_dir / "FLAME_sample.ply"), "--audio", str(audio), "--checkpoint",
                 str(oracle_dir / "scantalk_random.pth.tar"), "--align", "none", "--output", str(out)], tmp_path / "cache")
    assert r.returncode == 0, r.stderr[-3000:]
    return np.load(out)


def test_cli_flac_gives_the_wav_oracle_result_and_mp3_the_same_frame_count(oracle_dir, tmp_path, encoded,
                                                                            run_cli) -> None:
    expected = np.load(oracle_dir / "flame_speech_b_expected.npy")
    flac = _cli(run_cli, oracle_dir, tmp_path, encoded["flac"], tmp_path / "flac.npy")
    d = flac.astype(np.float64) - expected
    assert flac.shape == expected.shape
    assert np.abs(d).max() <= TOL_MAX and np.sqrt((d ** 2).mean()) <= TOL_RMS
    mp3 = _cli(run_cli, oracle_dir, tmp_path, encoded["mp3"], tmp_path / "mp3.npy")
    assert mp3.shape == expected.shape and np.isfinite(mp3).all()


def test_worker_reads_decoded_samples_instead_of_the_file(oracle_dir, tmp_path, speech) -> None:
    """The Blender path: samples decoded by `aud` (float32, another int16 divisor) in audio_samples."""
    m = load_mesh(oracle_dir / "FLAME_sample.ply")
    rate, data = speech
    job = jobs.WorkerJob({"audio": "(decoded) speech_b_16k.wav", "checkpoint": str(oracle_dir / "scantalk_random.pth.tar"),
                          "style": "vocaset", "align": "none", "cache_dir": str(tmp_path / "opcache"), "threads": 2},
                         workdir=tmp_path / "job")
    try:
        job.stage_arrays(m.vertices.astype(np.float32), m.triangles)
        job.stage_audio((data / 32767.0).astype(np.float32)[:, None], rate)
        assert json.loads(json.dumps(job.job))["audio_rate"] == 16000
        done = job.start().wait(timeout=600)
        frames, _start, _rate = read_pc2(done.output)
    finally:
        job.cleanup()
    expected = np.load(oracle_dir / "flame_speech_b_expected.npy")
    d = frames.astype(np.float64) - expected
    assert frames.shape == expected.shape
    assert np.abs(d).max() <= TOL_MAX and np.sqrt((d ** 2).mean()) <= TOL_RMS
