"""audio.py: every common WAV flavour becomes 16 kHz mono normalised float32; bad files give AudioError."""

from __future__ import annotations

import struct
import wave
from pathlib import Path

import numpy as np
import pytest
import scipy.io.wavfile

from scantalk_addon.audio.waveform import MODEL_RATE, load_audio, read_wav, to_model_input
from scantalk_addon.errors import AudioError

# CI lays shared/ beside the clone (SCANTALK_SHARED_DIR overrides, as in tests/conftest.py).


# ----------------------------------------------------------------------------------- helpers
def _sine(freq: float, rate: int, seconds: float = 1.0, amp: float = 0.5) -> np.ndarray:
    t = np.arange(int(round(rate * seconds))) / rate
    return amp * np.sin(2 * np.pi * freq * t)


def _write_pcm24(path: Path, x: np.ndarray, rate: int) -> None:
    """24-bit PCM by hand (scipy cannot write it): 3-byte little-endian two's complement frames."""
    x = np.atleast_2d(x.T).T  # (N, C)
    ints = np.clip(np.round(x * 2**23), -(2**23), 2**23 - 1).astype("<i4")
    raw = ints.view(np.uint8).reshape(ints.shape[0], ints.shape[1], 4)[:, :, :3].tobytes()
    with wave.open(str(path), "wb") as w:
        w.setnchannels(x.shape[1])
        w.setsampwidth(3)
        w.setframerate(rate)
        w.writeframes(raw)


def _write_extensible_pcm24(path: Path, x: np.ndarray, rate: int) -> None:
    """WAVE_FORMAT_EXTENSIBLE (format tag 0xFFFE, PCM sub-format), as DAWs write multichannel files."""
    n, c = x.shape
    ints = np.clip(np.round(x * 2**23), -(2**23), 2**23 - 1).astype("<i4")
    data = ints.view(np.uint8).reshape(n, c, 4)[:, :, :3].tobytes()
    pcm_guid = struct.pack("<IHH", 1, 0x0000, 0x0010) + bytes([0x80, 0x00, 0x00, 0xAA, 0x00, 0x38, 0x9B, 0x71])
    fmt = struct.pack("<HHIIHH", 0xFFFE, c, rate, rate * c * 3, c * 3, 24)
    fmt += struct.pack("<HHI", 22, 24, (1 << c) - 1) + pcm_guid
    body = b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt + b"data" + struct.pack("<I", len(data)) + data
    path.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)


def _peak_hz(x: np.ndarray, rate: int = MODEL_RATE) -> float:
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    return float(np.fft.rfftfreq(len(x), 1 / rate)[np.argmax(spec)])


def _assert_model_ready(y: np.ndarray, n_expected: int) -> None:
    assert y.dtype == np.float32
    assert y.ndim == 1 and y.shape[0] == n_expected
    assert np.isfinite(y).all()
    assert abs(float(y.astype(np.float64).mean())) < 1e-5
    assert abs(float(y.astype(np.float64).std()) - 1.0) < 1e-4


# ---------------------------------------------------------------- formats, rates, channel counts
@pytest.mark.parametrize(
    "kind",
    ["uint8", "int16", "int24", "int32", "float32", "float64"],
)
def test_every_pcm_and_float_sample_format_loads_as_normalised_16k_mono(tmp_path: Path, kind: str) -> None:
    x = _sine(440.0, MODEL_RATE)
    path = tmp_path / f"{kind}.wav"
    if kind == "uint8":
        scipy.io.wavfile.write(path, MODEL_RATE, np.round(x * 127 + 128).astype(np.uint8))
    elif kind == "int16":
        scipy.io.wavfile.write(path, MODEL_RATE, np.round(x * 32767).astype(np.int16))
    elif kind == "int24":
        _write_pcm24(path, x, MODEL_RATE)
    elif kind == "int32":
        scipy.io.wavfile.write(path, MODEL_RATE, np.round(x * (2**31 - 1)).astype(np.int32))
    else:
        scipy.io.wavfile.write(path, MODEL_RATE, x.astype(kind))
    y = load_audio(path)
    _assert_model_ready(y, len(x))
    # The waveform itself survives (up to quantisation), not just its statistics.
    ref = (x - x.mean()) / x.std()
    tol = 0.02 if kind == "uint8" else 1e-3
    assert np.abs(y - ref).max() < tol


@pytest.mark.parametrize(
    ("dtype", "raw", "expected"),
    [
        (np.uint8, [0, 128, 255], [-1.0, 0.0, 127 / 128]),
        (np.int16, [-32768, 0, 16384], [-1.0, 0.0, 0.5]),
        (np.int32, [-(2**31), 0, 2**30], [-1.0, 0.0, 0.5]),
    ],
)
def test_read_wav_scales_integer_pcm_to_minus_one_one(tmp_path: Path, dtype, raw, expected) -> None:
    path = tmp_path / "ints.wav"
    scipy.io.wavfile.write(path, 8000, np.array(raw, dtype=dtype))
    rate, data = read_wav(path)
    assert rate == 8000
    assert data.dtype == np.float64 and data.shape == (3, 1)
    np.testing.assert_array_equal(data[:, 0], expected)


def test_read_wav_scales_24bit_pcm_to_minus_one_one(tmp_path: Path) -> None:
    path = tmp_path / "i24.wav"
    vals = np.array([-(2**23), 0, 2**22, 2**23 - 1], dtype=np.float64) / 2**23
    _write_pcm24(path, vals, 16000)
    _, data = read_wav(path)
    np.testing.assert_array_equal(data[:, 0], vals)


@pytest.mark.parametrize("rate", [22050, 44100, 48000, 8000])
def test_other_sample_rates_are_resampled_to_16k_and_keep_the_pitch(tmp_path: Path, rate: int) -> None:
    path = tmp_path / f"sine_{rate}.wav"
    scipy.io.wavfile.write(path, rate, np.round(_sine(440.0, rate, 2.0) * 32767).astype(np.int16))
    y = load_audio(path)
    _assert_model_ready(y, 2 * MODEL_RATE)
    assert abs(_peak_hz(y) - 440.0) <= 1.0


def test_stereo_is_mixed_by_averaging_channels_not_by_taking_one(tmp_path: Path) -> None:
    # Left = speech-like tone, right = its negative plus a second tone: the mean keeps only the second.
    a = _sine(300.0, MODEL_RATE)
    b = _sine(1200.0, MODEL_RATE, amp=0.2)
    path = tmp_path / "stereo.wav"
    scipy.io.wavfile.write(path, MODEL_RATE, np.stack([a, -a + 2 * b], axis=1).astype(np.float32))
    y = load_audio(path)
    _assert_model_ready(y, len(a))
    ref = (b - b.mean()) / b.std()
    assert np.abs(y - ref).max() < 1e-4


def test_opposite_phase_stereo_mixes_to_silence_and_gives_zeros(tmp_path: Path) -> None:
    a = np.round(_sine(300.0, MODEL_RATE) * 32767).astype(np.int16)
    path = tmp_path / "cancel.wav"
    scipy.io.wavfile.write(path, MODEL_RATE, np.stack([a, -a], axis=1))
    y = load_audio(path)
    assert np.isfinite(y).all() and np.all(y == 0.0)


def test_six_channel_extensible_24bit_48k_weights_every_channel_equally(tmp_path: Path) -> None:
    freqs = [200.0, 500.0, 900.0, 1400.0, 2000.0, 3100.0]
    x = np.stack([_sine(f, 48000, amp=0.1) for f in freqs], axis=1)
    path = tmp_path / "surround.wav"
    _write_extensible_pcm24(path, x, 48000)
    rate, data = read_wav(path)
    assert rate == 48000 and data.shape == (48000, 6)
    y = load_audio(path)
    _assert_model_ready(y, MODEL_RATE)
    power = np.abs(np.fft.rfft(y)) ** 2  # 1 s -> 1 Hz bins, integer tones land on bins
    heights = np.array([power[int(f)] for f in freqs])
    assert heights.min() > 0.95 * heights.max()
    assert heights.sum() > 0.99 * power.sum()  # nothing but the six tones


def test_six_channel_plain_float_wav_loads(tmp_path: Path) -> None:
    x = np.stack([_sine(440.0, 22050) * (k + 1) / 6 for k in range(6)], axis=1).astype(np.float32)
    path = tmp_path / "six.wav"
    scipy.io.wavfile.write(path, 22050, x)
    y = load_audio(path)
    _assert_model_ready(y, MODEL_RATE)
    assert abs(_peak_hz(y) - 440.0) <= 1.0


def test_normalisation_uses_population_variance_and_the_reference_epsilon() -> None:
    y = to_model_input(np.array([1.0, 3.0]), MODEL_RATE)
    expected = np.array([-1.0, 1.0]) / np.sqrt(1.0 + 1e-7)
    np.testing.assert_allclose(y, expected.astype(np.float32), rtol=0, atol=1e-7)


def test_to_model_input_accepts_n_by_c_and_flat_arrays_alike() -> None:
    x = _sine(440.0, 44100)
    np.testing.assert_array_equal(to_model_input(x, 44100), to_model_input(x[:, None], 44100))


def test_silent_file_loads_as_finite_zeros(tmp_path: Path) -> None:
    path = tmp_path / "silence.wav"
    scipy.io.wavfile.write(path, 44100, np.zeros(44100, dtype=np.int16))
    y = load_audio(path)
    assert y.dtype == np.float32 and y.shape == (MODEL_RATE,)
    assert np.isfinite(y).all() and np.all(y == 0.0)


def test_resampled_photo_clip_matches_librosa_soxr_reference(shared_dir) -> None:
    # photo_16k.wav is photo_48k_stereo.wav mixed down and resampled by librosa (soxr_hq), stored as int16.
    ours = load_audio(shared_dir / "testdata" / "photo_48k_stereo.wav")
    ref = load_audio(shared_dir / "testdata" / "photo_16k.wav")
    assert ours.shape == ref.shape
    diff = ours.astype(np.float64) - ref
    # Measured: RMS 0.0052, max 0.074 (units of the normalised signal's std = 1).
    assert np.sqrt(np.mean(diff**2)) < 0.02
    assert np.abs(diff).max() < 0.2


# -------------------------------------------------------------------------------------- errors
def _message(exc: pytest.ExceptionInfo[AudioError]) -> str:
    msg = str(exc.value)
    assert "\n" not in msg, "messages are shown on one line in Blender's status bar"
    return msg


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    path = tmp_path / "nope.wav"
    with pytest.raises(AudioError) as exc:
        load_audio(path)
    msg = _message(exc)
    assert "not found" in msg and str(path) in msg


def test_directory_instead_of_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(AudioError) as exc:
        load_audio(tmp_path)
    assert "folder" in _message(exc)


def test_text_file_renamed_to_wav_says_convert_with_ffmpeg(tmp_path: Path) -> None:
    path = tmp_path / "notes.wav"
    path.write_text("these are my lines for the scene\n" * 10)
    with pytest.raises(AudioError) as exc:
        load_audio(path)
    msg = _message(exc)
    assert "not a readable WAV" in msg and "ffmpeg -i" in msg


def test_mp3_renamed_to_wav_is_recognised_and_conversion_suggested(tmp_path: Path) -> None:
    path = tmp_path / "speech.wav"
    path.write_bytes(b"ID3\x04\x00\x00\x00\x00\x00\x00" + bytes(range(256)) * 8)
    with pytest.raises(AudioError) as exc:
        load_audio(path)
    msg = _message(exc)
    assert "MP3" in msg and "ffmpeg -i in.mp3 out.wav" in msg


def test_truncated_header_is_reported_as_unreadable_wav(tmp_path: Path) -> None:
    good = tmp_path / "good.wav"
    scipy.io.wavfile.write(good, 16000, np.zeros(100, dtype=np.int16))
    bad = tmp_path / "cut.wav"
    bad.write_bytes(good.read_bytes()[:30])  # RIFF/WAVE present, fmt chunk cut in half
    with pytest.raises(AudioError) as exc:
        load_audio(bad)
    msg = _message(exc)
    assert "truncated or corrupt" in msg and "ffmpeg" in msg


def test_riff_whose_only_chunk_runs_past_the_end_is_reported_as_corrupt(tmp_path: Path) -> None:
    # scipy's parser skips the chunk, finds no 'fmt ' and fails with UnboundLocalError
    bad = tmp_path / "skip.wav"
    bad.write_bytes(b"RIFF" + struct.pack("<I", 100) + b"WAVE" + b"abcd" + struct.pack("<I", 10**6) + bytes(40))
    with pytest.raises(AudioError) as exc:
        load_audio(bad)
    assert "truncated or corrupt" in _message(exc)


def test_compressed_codec_inside_riff_is_reported_with_conversion_hint(tmp_path: Path) -> None:
    good = tmp_path / "good.wav"
    scipy.io.wavfile.write(good, 16000, np.zeros(100, dtype=np.int16))
    raw = bytearray(good.read_bytes())
    raw[20:22] = struct.pack("<H", 0x0055)  # format tag: MPEG layer 3 inside a WAV container
    bad = tmp_path / "mp3_in_wav.wav"
    bad.write_bytes(bytes(raw))
    with pytest.raises(AudioError) as exc:
        load_audio(bad)
    msg = _message(exc)
    assert "unsupported codec" in msg and "pcm_s16le" in msg


def test_zero_byte_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "empty.wav"
    path.write_bytes(b"")
    with pytest.raises(AudioError) as exc:
        load_audio(path)
    assert "empty" in _message(exc)


def test_wav_with_no_samples_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "nodata.wav"
    scipy.io.wavfile.write(path, 16000, np.zeros(0, dtype=np.int16))
    with pytest.raises(AudioError) as exc:
        load_audio(path)
    assert "no audio samples" in _message(exc)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_float_wav_with_nan_or_inf_is_refused(tmp_path: Path, bad: float) -> None:
    x = _sine(440.0, 16000).astype(np.float32)
    x[100] = bad
    path = tmp_path / "nan.wav"
    scipy.io.wavfile.write(path, 16000, x)
    with pytest.raises(AudioError) as exc:
        load_audio(path)
    assert "NaN or infinite" in _message(exc)
