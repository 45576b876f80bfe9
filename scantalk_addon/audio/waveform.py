"""WAV file -> the waveform HuBERT expects (spec section 2, steps 1-2).

The network was trained on 16 kHz mono audio normalised over the whole clip, so every input is
brought to exactly that: mixed to mono (mean over channels), resampled with a polyphase filter
(`scipy.signal.resample_poly`; the reference used librosa's resampler, any good one is fine), then
``x = (x - mean) / sqrt(var + 1e-7)`` with the population variance computed in float64.

WAV is read through `scipy.io.wavfile` (PCM 8/16/24/32/64-bit, float32/64, WAVE_FORMAT_EXTENSIBLE,
any channel count), so the extension needs no audio codec wheels. FLAC, OGG (Vorbis/Opus) and MP3 are
read through the optional `soundfile` package (libsndfile, bundled in its wheels) when it is installed:
a command-line extra, never a dependency of the extension, whose Blender side decodes those formats with
Blender's own `aud` module and hands the samples over as a `Waveform`. Anything else raises `AudioError`
with a message that says what to install or how to convert the file.

Deciding whether a clip is *too short* for the network is the pipeline's job (it depends on the frame
count); here only a clip with no samples at all is refused.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import AudioError

__all__ = ["MODEL_RATE", "Waveform", "is_wav_header", "load_audio", "read_audio", "read_wav", "sniff_format",
           "to_model_input"]

#: Sample rate (Hz) of the waveform the network consumes.
MODEL_RATE: int = 16000

# Added to the variance before the square root, as the reference's feature extractor does.
_NORM_EPS = 1e-7

_CONVERT_HINT = "convert it to WAV, e.g. ffmpeg -i in.{ext} out.wav"

#: Containers the optional `soundfile` decoder reads (libsndfile 1.1+: FLAC, Ogg Vorbis/Opus, MP3, AIFF).
SOUNDFILE_FORMATS = ("flac", "ogg", "mp3", "aiff")
_INSTALL_HINT = "pip install soundfile"


@dataclass(frozen=True)
class Waveform:
    """Audio a caller decoded itself (Blender's `aud` module): float samples (N,) or (N, C) at `rate` Hz.

    It goes through exactly the same mono mix, resampling and normalisation as a file.
    """

    samples: np.ndarray
    rate: int


def is_wav_header(head: bytes) -> bool:
    """True for a RIFF/RIFX/RF64 WAVE header (the first 12 bytes of a file)."""
    return head[:4] in (b"RIFF", b"RIFX", b"RF64") and head[8:12] == b"WAVE"


def sniff_format(head: bytes) -> str | None:
    """Name a common container from its first 16 bytes ("wav", "mp3", "flac", "ogg", "m4a", "aiff",
    "video"), or None; used to pick the decoder and to make error messages specific."""
    if is_wav_header(head):
        return "wav"
    return _sniff_format(head)


def _sniff_format(head: bytes) -> str | None:
    """Name a common non-WAV container from its first bytes, so the error message can be specific."""
    if head.startswith(b"ID3") or (len(head) >= 2 and head[0] == 0xFF and (head[1] & 0xE0) == 0xE0):
        return "mp3"
    if head.startswith(b"fLaC"):
        return "flac"
    if head.startswith(b"OggS"):
        return "ogg"
    if head[4:8] == b"ftyp":
        return "m4a"
    if head.startswith(b"FORM") and head[8:12] in (b"AIFF", b"AIFC"):
        return "aiff"
    if head.startswith(b"\x1aE\xdf\xa3") or (head.startswith(b"RIFF") and head[8:12] == b"AVI "):
        return "video"  # Matroska/WebM, AVI (an MP4/MOV's "ftyp" is reported as m4a: the same container)
    return None


def _not_wav_error(path: Path, head: bytes, exc: Exception) -> AudioError:
    detail = str(exc).strip() or type(exc).__name__
    if head[:4] in (b"RIFF", b"RIFX", b"RF64") and head[8:12] == b"WAVE":
        if isinstance(exc, ValueError) and "format" in detail.lower():
            return AudioError(
                f"{path} is a WAV file with an unsupported codec ({detail.split('. ')[0]}); "
                "re-encode it as PCM, e.g. ffmpeg -i in.wav -c:a pcm_s16le out.wav"
            )
        return AudioError(
            f"{path} is not a readable WAV file: its header is truncated or corrupt ({detail}); "
            "re-export it, or rewrite it with e.g. ffmpeg -i in.wav -c:a pcm_s16le out.wav"
        )
    fmt = _sniff_format(head)
    if fmt is not None:
        return AudioError(
            f"{path} is not a WAV file (it looks like {fmt.upper()} data); "
            + _CONVERT_HINT.format(ext=fmt)
        )
    return AudioError(
        f"{path} is not a readable WAV file (no RIFF/WAVE header); " + _CONVERT_HINT.format(ext="mp3")
    )


def _to_float64(data: np.ndarray) -> np.ndarray:
    """Integer PCM -> float64 in [-1, 1); float data is passed through as float64.

    scipy returns 24-bit PCM left-aligned in int32, so dividing by 2**31 is right for it too.
    """
    kind = data.dtype.kind
    if kind == "f":
        return data.astype(np.float64, copy=False)
    if kind == "u":  # only 8-bit PCM is unsigned (offset binary, centre 128)
        bits = data.dtype.itemsize * 8
        offset = float(1 << (bits - 1))
        return (data.astype(np.float64) - offset) / offset
    if kind == "i":
        bits = data.dtype.itemsize * 8
        return data.astype(np.float64) / float(1 << (bits - 1))
    raise AudioError(f"unsupported WAV sample type {data.dtype}; re-export the audio as 16-bit PCM WAV")


def read_wav(path: str | os.PathLike[str]) -> tuple[int, np.ndarray]:
    """Read a WAV file as ``(rate, samples)``: samples float64 (N, C), ints scaled to [-1, 1).

    Raises `AudioError` (naming the problem and the fix) for a missing path, a directory, a file that
    is not WAV or is corrupt, a file with no samples, and NaN/inf samples.
    """
    p = Path(path)
    head = _read_head(p)

    import scipy.io.wavfile  # here, not at import: the add-on sniffs formats in Blender's process (numpy only)

    try:
        with warnings.catch_warnings():
            # Unknown chunks (LIST, bext, ...) and a data chunk cut short by an interrupted
            # recording are tolerated: scipy warns and returns what is there.
            warnings.simplefilter("ignore", scipy.io.wavfile.WavFileWarning)
            rate, data = scipy.io.wavfile.read(p, mmap=False)
    except OSError as exc:
        raise AudioError(f"cannot read audio file {p}: {exc.strerror or exc}; check that it is readable") from exc
    except Exception as exc:  # scipy's parser fails on malformed files in many ways (even UnboundLocalError)
        raise _not_wav_error(p, head, exc) from exc

    if rate <= 0:
        raise AudioError(f"{p} declares an invalid sample rate ({rate} Hz); re-export it as a 16 kHz WAV")
    if data.ndim == 1:
        data = data[:, None]
    if data.shape[0] == 0 or data.shape[1] == 0:
        raise AudioError(f"{p} contains no audio samples; record or export the speech again")
    samples = _to_float64(data)
    if not np.isfinite(samples).all():
        raise AudioError(
            f"{p} contains NaN or infinite samples (a corrupt float WAV); re-export it, e.g. as 16-bit PCM"
        )
    return int(rate), samples


def to_model_input(data: np.ndarray, rate: int) -> np.ndarray:
    """Samples at `rate` Hz, (N,) or (N, C) -> float32 (M,) mono 16 kHz, normalised over the clip.

    Mono is the mean over channels; resampling uses the gcd-reduced ratio 16000/rate (skipped at
    16 kHz). Silence comes out as all zeros (the epsilon keeps the division finite).
    """
    x = np.asarray(data)
    if x.ndim == 1:
        x = x[:, None]
    elif x.ndim != 2:
        raise ValueError(f"expected samples of shape (N,) or (N, C), got {x.shape}")
    if x.shape[0] == 0:
        raise AudioError("the audio contains no samples; record or export the speech again")
    rate = int(rate)
    if rate <= 0:
        raise AudioError(f"invalid sample rate {rate} Hz; re-export the audio as a 16 kHz WAV")
    return _model_input(lambda a, b: np.asarray(x[a:b], dtype=np.float64), x.shape[0], rate)


#: Input frames mixed to mono and resampled at a time (≈ 22 s at 48 kHz): a long file never
#: exists as float64 (N, C) samples, only its 16 kHz mono float64 copy (60 min: 460 MB).
READ_BLOCK = 1 << 20


def _model_input(block: Callable[[int, int], np.ndarray], n_in: int, rate: int, label: str = "the audio",
                 step: int | None = None) -> np.ndarray:
    """`to_model_input` a block at a time: `block(a, b)` gives input frames [a, b) as float64 (n, C).

    The result is bit for bit the one-piece computation's (mean over channels, then
    `scipy.signal.resample_poly`, then the normalisation): the mono mix is per frame, and each
    16 kHz output sample is the same polyphase sum over the same input samples whichever block
    computes it — `resample_poly`'s own filter and `upfirdn` on an input slice that starts at a
    multiple of the decimation factor (so its phase is the whole clip's) and holds every sample the
    block's outputs see. The mean and variance are taken over the whole 16 kHz clip, as before.
    """
    step = max(1, int(step or READ_BLOCK))

    def mono(a: int, b: int) -> np.ndarray:
        x = block(a, b)
        if not np.isfinite(x).all():
            raise AudioError(f"{label} contains NaN or infinite samples (a corrupt float WAV); "
                             "re-export it, e.g. as 16-bit PCM")
        return x.mean(axis=1) if x.shape[1] > 1 else x[:, 0]

    if rate == MODEL_RATE:
        y = np.empty(n_in)
        for a in range(0, n_in, step):
            y[a:a + step] = mono(a, min(n_in, a + step))
    else:
        y = _resample_blocks(mono, n_in, rate, step)
    mean = y.mean()
    var = y.var()  # population variance (ddof=0), as the reference
    np.subtract(y, mean, out=y)  # in place: (x - mean) / sqrt(var + eps), without two more copies
    np.divide(y, np.sqrt(var + _NORM_EPS), out=y)
    return y.astype(np.float32)


def _resample_blocks(mono: Callable[[int, int], np.ndarray], n_in: int, rate: int, step: int) -> np.ndarray:
    """`scipy.signal.resample_poly(x, 16000 / g, rate / g)` of the mono signal, computed in blocks."""
    import scipy.signal  # ~0.9 s to import: only when the clip is not at 16 kHz already

    g = math.gcd(MODEL_RATE, rate)
    up, down = MODEL_RATE // g, rate // g
    n_out = n_in * up // down + bool(n_in * up % down)
    # resample_poly's filter, built as it builds it (default window ('kaiser', 5.0), float64 input)
    max_rate = max(up, down)
    half_len = 10 * max_rate
    h = np.asarray(scipy.signal.firwin(2 * half_len + 1, 1.0 / max_rate, window=("kaiser", 5.0)), dtype=np.float64)
    h *= up
    n_pre_pad = down - half_len % down
    n_post_pad = 0
    n_pre_remove = (half_len + n_pre_pad) // down
    while _upfirdn_len(len(h) + n_pre_pad + n_post_pad, n_in, up, down) < n_out + n_pre_remove:
        n_post_pad += 1
    h = np.concatenate((np.zeros(n_pre_pad), h, np.zeros(n_post_pad)))
    y = np.empty(n_out)
    out_step = max(1, step * up // down)
    for o0 in range(0, n_out, out_step):
        o1 = min(n_out, o0 + out_step)
        m0, m1 = o0 + n_pre_remove, o1 + n_pre_remove  # indices into upfirdn's full output
        lo = -(-(m0 * down - (len(h) - 1)) // up)  # first input sample output m0 sees
        a = max(0, lo // down * down)  # a multiple of `down`: the slice's phase is the clip's
        b = min(n_in, (m1 - 1) * down // up + 1)  # one past the last input sample output m1 - 1 sees
        part = scipy.signal.upfirdn(h, mono(a, b), up, down)
        base = a * up // down
        y[o0:o1] = part[m0 - base:m1 - base]
    return y


def _upfirdn_len(len_h: int, in_len: int, up: int, down: int) -> int:
    """Length of upfirdn's output (scipy.signal's formula)."""
    in_len_copy = in_len + (len_h + (-len_h % up)) // up - 1
    nt = in_len_copy * up
    return nt // down + bool(nt % down)


@dataclass(frozen=True)
class _WavBlocks:
    """A WAV file's sample data read a block of frames at a time (float64, ints scaled as `read_wav`).

    scipy parses the header (mmap=True: every chunk layout, WAVE_FORMAT_EXTENSIBLE, RIFX) and says
    where the samples are; the blocks are then read with an ordinary file handle, so that neither the
    file nor a float64 copy of it is ever in memory whole.
    """

    path: Path
    rate: int
    dtype: np.dtype
    offset: int
    frames: int
    channels: int

    @classmethod
    def open(cls, p: Path) -> "_WavBlocks | None":
        """None when the file is not a WAV that scipy can map (the caller reads it whole, with its errors)."""
        head = _read_head(p)
        if not is_wav_header(head):
            return None
        import scipy.io.wavfile

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", scipy.io.wavfile.WavFileWarning)
                rate, mapped = scipy.io.wavfile.read(p, mmap=True)
            layout = (int(rate), mapped.dtype, int(mapped.offset), mapped.shape)
            mm = getattr(mapped, "_mmap", None)
            del mapped
            if mm is not None:
                mm.close()
        except Exception:  # noqa: BLE001 - read_wav reads it again and words the error
            return None
        rate, dtype, offset, shape = layout
        frames, channels = (shape[0], 1) if len(shape) == 1 else shape
        if rate <= 0 or frames == 0 or channels == 0 or dtype.kind not in "iuf":
            return None  # read_wav's errors
        return cls(p, rate, dtype, offset, int(frames), int(channels))

    def block(self, a: int, b: int) -> np.ndarray:
        with open(self.path, "rb") as fh:
            fh.seek(self.offset + a * self.channels * self.dtype.itemsize)
            raw = np.fromfile(fh, dtype=self.dtype, count=(b - a) * self.channels)
        if raw.size != (b - a) * self.channels:
            raise AudioError(f"cannot read audio file {self.path}: it ended early; re-export it")
        return _to_float64(raw.reshape(b - a, self.channels))


def _read_head(p: Path) -> bytes:
    """The first 16 bytes of an audio file; AudioError for a missing path, a folder, an empty file."""
    if not p.exists():
        raise AudioError(f"audio file not found: {p}; check the path")
    if p.is_dir():
        raise AudioError(f"{p} is a folder, not an audio file; choose an audio file inside it")
    try:
        with open(p, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise AudioError(f"cannot open audio file {p}: {exc.strerror or exc}; check that it is readable") from exc
    if not head:
        raise AudioError(f"{p} is an empty file (0 bytes); re-export the audio")
    return head


def _read_soundfile(p: Path, fmt: str) -> tuple[int, np.ndarray]:
    """FLAC / OGG / MP3 / AIFF through the optional `soundfile` package, as ``(rate, float64 (N, C))``."""
    name = fmt.upper()
    convert = f"convert it to WAV, e.g. ffmpeg -i in.{fmt} out.wav"
    try:
        import soundfile
    except (ImportError, OSError):  # OSError: soundfile present but its libsndfile cannot be loaded
        raise AudioError(
            f"{p} is {name} audio, which the command line reads only with the optional soundfile package: "
            f"{_INSTALL_HINT} (or {convert})"
        ) from None
    try:
        data, rate = soundfile.read(str(p), dtype="float64", always_2d=True)
    except MemoryError:
        raise
    except Exception as exc:  # libsndfile reports corrupt data as LibsndfileError/RuntimeError, or others
        detail = str(exc).strip() or type(exc).__name__
        if detail.startswith("Error opening"):  # libsndfile's words for "no decodable stream found"
            detail = "libsndfile found no decodable audio in it"
        raise AudioError(
            f"cannot decode {p} as {name}: the file is corrupt, truncated or not really {name} ({detail}); "
            f"re-export it, or {convert}"
        ) from exc
    return _checked(str(p), int(rate), data)


def _checked(label: str, rate: int, samples: np.ndarray) -> tuple[int, np.ndarray]:
    """Refuse decoded audio with no samples, a bad rate or NaN/inf samples; (N, C) float64 out."""
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise AudioError(f"{label}: decoded audio must be (N,) or (N, C) samples, got shape {x.shape}")
    if x.shape[0] == 0 or x.shape[1] == 0:
        raise AudioError(f"{label} contains no audio samples (0 s of sound); record or export the speech again")
    if rate <= 0:
        raise AudioError(f"{label} declares an invalid sample rate ({rate} Hz); re-export it")
    if not np.isfinite(x).all():
        raise AudioError(f"{label} contains NaN or infinite samples; re-export it, e.g. as a 16-bit PCM WAV")
    return rate, x


def read_audio(path: str | os.PathLike[str]) -> tuple[int, np.ndarray]:
    """Read an audio file as ``(rate, samples float64 (N, C))``, choosing the decoder by content.

    WAV (and anything unrecognised) goes through `read_wav`, the exact dependency-free path; FLAC,
    OGG, MP3 and AIFF through the optional `soundfile` package (an `AudioError` naming
    `pip install soundfile` when it is missing). AAC/M4A and video files are refused with the
    ffmpeg command that converts them (Blender's side decodes those itself).
    """
    p = Path(path)
    head = _read_head(p)
    fmt = sniff_format(head)
    if fmt in SOUNDFILE_FORMATS:
        return _read_soundfile(p, fmt)
    if fmt in ("m4a", "video"):
        what = "AAC/M4A (or MP4/MOV video)" if fmt == "m4a" else "a video file"
        raise AudioError(
            f"{p} is {what}, which the command line cannot decode (it reads WAV, and FLAC, OGG and MP3 with "
            f"soundfile); extract the speech as WAV, e.g. ffmpeg -i {p.name} -vn -ac 1 out.wav"
        )
    return read_wav(p)


def load_audio(source: str | os.PathLike[str] | Waveform) -> np.ndarray:
    """Audio file or decoded `Waveform` -> float32 (N,) mono 16 kHz waveform, normalised: what HuBERT consumes.

    Raises `AudioError` for anything the user must fix (see `read_audio` and `read_wav`).
    """
    if isinstance(source, Waveform):
        rate, data = _checked("the decoded audio", int(source.rate), source.samples)
        return to_model_input(data, rate)
    wav = _WavBlocks.open(Path(source))
    if wav is None:  # FLAC, OGG, MP3, or a WAV scipy cannot map (24-bit, a cut-short data chunk): read whole
        rate, data = read_audio(source)
        return to_model_input(data, rate)
    return _model_input(wav.block, wav.frames, wav.rate, str(wav.path))
