# SPDX-License-Identifier: GPL-3.0-or-later
"""Where the speech comes from: an audio file, or a sound strip already in the Sequencer.

A WAV file goes to the worker as a path (the engine's exact WAV reader). Any other format Blender
plays (MP3, FLAC, OGG/Vorbis, Opus, AAC/M4A, the sound of a video) is decoded here, on the main
thread, with Blender's own `aud` module at the file's own rate and channels, and handed to the
worker as samples; the engine mixes, resamples and normalises them exactly as it would a WAV.

A sound strip contributes its own sound between its handles (its trim and sub-frame sound offset),
not its volume, fades or mute; the animation starts at its first visible frame. The strip to use
is the one named, else the one under the playhead, else the first. The bpy 4.2 module from PyPI
is built without audio (no `aud`, no sound strips): there only WAV files can be used.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from typing import Any, Mapping

import bpy
import numpy as np

from .. import compat
from ..scantalk_addon.motion import timing
from ..scantalk_addon.audio.waveform import sniff_format
from ..scantalk_addon.errors import AudioError

try:
    import aud
except ImportError:  # a Blender built without audaspace (the bpy 4.2 module on PyPI)
    aud = None

_NO_AUDIO_BUILD = "this Blender build has no audio support (e.g. the bpy 4.2 module from PyPI)"


@dataclass(frozen=True)
class AudioSource:
    """The audio of one run: `path` names it (and is what the worker reads when `samples` is None)."""

    path: str
    samples: np.ndarray | None = None  # float32 (N, C) decoded by aud, at `rate` Hz
    rate: int = 0
    strip: str = ""  # the sound strip it comes from ("" for a file)
    frame_start: int | None = None  # the strip's first visible frame


def can_decode() -> bool:
    """True when Blender can decode audio itself (formats beyond WAV, sound strips)."""
    return aud is not None


# ----------------------------------------------------------------------------- strips


def sound_strips(scene: bpy.types.Scene) -> list:
    """The scene's sound strips, in timeline order (first visible frame, then channel)."""
    found = [st for st in compat.scene_strips(scene) if st.type == "SOUND"]
    return sorted(found, key=lambda st: (compat.strip_frames(st)[1], st.channel, st.name))


def default_strip(scene: bpy.types.Scene) -> Any | None:
    """The sound strip under the playhead (lowest channel first), else the first one, else None."""
    strips = sound_strips(scene)
    now = scene.frame_current
    under = [st for st in strips if compat.strip_frames(st)[1] <= now < compat.strip_frames(st)[2]]
    if under:
        return min(under, key=lambda st: st.channel)
    return strips[0] if strips else None


def pick_strip(scene: bpy.types.Scene, name: str) -> Any:
    """The sound strip `name` ("" = the default one); AudioError saying what to do otherwise."""
    strips = sound_strips(scene)
    if not name:
        strip = default_strip(scene)
        if strip is None:
            raise AudioError(f"the scene '{scene.name}' has no sound strip: add the dialogue in the Video Sequencer "
                             "(Add > Sound) or choose an audio file")
        return strip
    strip = next((st for st in compat.scene_strips(scene) if st.name == name), None)
    if strip is None:
        names = ", ".join(f"'{st.name}'" for st in strips[:5]) or "none"
        raise AudioError(f"the scene '{scene.name}' has no strip named '{name}': pick one of its sound strips ({names})")
    if strip.type != "SOUND":
        raise AudioError(f"'{name}' is a {strip.type.lower()} strip, not a sound strip: pick a sound strip")
    return strip


def strip_source(scene: bpy.types.Scene, strip: Any) -> AudioSource:
    """The audio heard through `strip`, decoded; AudioError for a strip without usable sound."""
    if aud is None:
        raise AudioError(f"{_NO_AUDIO_BUILD}: sound strips cannot be read; choose a WAV file instead")
    sound = strip.sound
    if sound is None:
        raise AudioError(f"the sound strip '{strip.name}' has no sound data (its sound was removed): give it a sound "
                         "file again, or choose an audio file")
    content, left, right = compat.strip_frames(strip)
    if right <= left:
        raise AudioError(f"the sound strip '{strip.name}' is 0 frames long: drag its handles apart, or pick another strip")
    fps = timing.scene_rate(scene.render.fps, scene.render.fps_base)
    window = timing.strip_audio_window(left - content, right - left, fps, getattr(strip, "sound_offset", 0.0))
    label = f"the sound of strip '{strip.name}'"
    if sound.packed_file is not None:
        samples, rate = _decode_packed(sound, window, label)
        path = sound.filepath or sound.name
    else:
        path = bpy.path.abspath(sound.filepath, library=sound.library)
        _check_file(path, f"the sound file of strip '{strip.name}'")
        samples, rate = decode(path, window, label)
    if samples.shape[0] == 0:
        raise AudioError(f"the sound strip '{strip.name}' (frames {left}-{right - 1}) has no sound where it is visible: "
                         "its sound is empty or shorter than the strip's trim; check the strip or pick another")
    return AudioSource(path=os.path.abspath(path), samples=samples, rate=rate, strip=strip.name, frame_start=left)


# ----------------------------------------------------------------------------- files


def _check_file(path: str, what: str = "audio file") -> None:
    if not os.path.exists(path):
        raise AudioError(f"{what} not found: {path}; check the path")
    if not os.path.isfile(path):
        raise AudioError(f"{what} is not a file: {path}; choose an audio file")
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise AudioError(f"cannot read the {what} {path}: {exc.strerror or exc}; check its permissions") from exc
    if os.path.getsize(path) == 0:
        raise AudioError(f"the {what} {path} is empty (0 bytes); export the speech again")


def _head(path: str) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(16)


def file_source(path: str) -> AudioSource:
    """An audio file chosen by path: WAV as is (the worker reads it), anything else decoded by aud."""
    p = os.path.abspath(bpy.path.abspath(path))
    _check_file(p)
    fmt = sniff_format(_head(p))
    if fmt == "wav":
        return AudioSource(path=p)
    if aud is None:
        ext = fmt if fmt not in (None, "video") else os.path.splitext(p)[1].lstrip(".").lower() or "mp3"
        raise AudioError(f"{p} is not a WAV file and {_NO_AUDIO_BUILD} to decode it; convert it to WAV, "
                         f"e.g. ffmpeg -i in.{ext} -ac 1 out.wav")
    samples, rate = decode(p, None, p)
    return AudioSource(path=p, samples=samples, rate=rate)


def decode(path: str, window: tuple[float, float] | None, label: str) -> tuple[np.ndarray, int]:
    """float32 (N, C) samples of `path` at its own rate (only `window` seconds of it, if given)."""
    try:
        sound = aud.Sound(path)
        rate, _channels = sound.specs
        if window is not None:
            # cut in numpy, not by aud's seek (inexact in compressed streams); decode no further than needed
            i0, i1 = timing.sample_range(window[0], window[1], rate)
            sound = sound.limit(0.0, (i1 + 64) / rate)
        samples = np.asarray(sound.data(), dtype=np.float32)
    except aud.error as exc:
        raise _decode_error(path, label, exc) from exc
    if window is not None:
        samples = samples[i0:i1]
    if samples.ndim == 1:
        samples = samples[:, None]
    if window is None and samples.shape[0] == 0:
        raise AudioError(f"{label} contains no sound (0 samples); export the speech again")
    if not np.isfinite(samples).all():
        raise AudioError(f"{label} decodes to NaN or infinite samples (a damaged file); export it again, e.g. as WAV")
    return np.ascontiguousarray(samples), int(round(rate))


def _decode_error(path: str, label: str, exc: Exception) -> AudioError:
    try:
        fmt = sniff_format(_head(path))
    except OSError:
        fmt = None
    if fmt in ("video", "m4a"):
        return AudioError(f"{label} has no audio stream Blender can decode ({path}): a video without sound, or a "
                          "damaged file; pick a file that has the speech in it")
    kind = f" as {fmt.upper()}" if fmt else ""
    return AudioError(f"Blender cannot decode {label}{kind} ({path}: {exc}): the file is damaged, truncated or not "
                      "audio; export it again, or convert it to WAV")


def _decode_packed(sound: Any, window: tuple[float, float], label: str) -> tuple[np.ndarray, int]:
    """A sound packed into the .blend: decoded from a temporary copy of its bytes."""
    ext = os.path.splitext(sound.filepath or "")[1] or ".bin"
    fd, tmp = tempfile.mkstemp(prefix="scantalk-sound-", suffix=ext)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(bytes(sound.packed_file.data))
        return decode(tmp, window, label)
    finally:
        try:
            os.remove(tmp)
        except OSError:
            pass


# ----------------------------------------------------------------------------- choice


def resolve(context: bpy.types.Context, given: Mapping[str, Any], settings: Any) -> AudioSource:
    """The run's audio from the operator properties that were set (`given`) and the object's settings."""
    scene = context.scene
    strip_name = str(given.get("sound_strip") or "")
    path = str(given.get("audio_path") or "")
    if strip_name and path:
        raise AudioError("give audio_path or sound_strip, not both")
    if not path and (strip_name or settings.audio_source == "STRIP"):
        if aud is None:
            raise AudioError(f"{_NO_AUDIO_BUILD}: sound strips cannot be read; choose a WAV file instead")
        return strip_source(scene, pick_strip(scene, strip_name or settings.sound_strip))
    if path:
        return file_source(path)
    if not settings.audio_path:
        raise AudioError("no audio chosen: pick an audio file or a sound strip in the ScanTalk panel "
                         "(or pass audio_path= or sound_strip=)")
    return file_source(settings.audio_path)


def settings_reason(scene: bpy.types.Scene, settings: Any) -> str | None:
    """Why the object's audio setting cannot be used (for poll() and the panel), or None. Cheap: no decoding."""
    if settings.audio_source != "STRIP":
        return None if settings.audio_path else "No audio chosen: pick an audio file or a sound strip for this object"
    if aud is None:
        return f"Sound strips cannot be read: {_NO_AUDIO_BUILD}; choose a WAV file"
    try:
        pick_strip(scene, settings.sound_strip)
    except AudioError as exc:
        msg = str(exc)
        return msg[:1].upper() + msg[1:]
    return None


_DURATIONS: dict[tuple[str, float, int], float | None] = {}  # (path, mtime, size) -> seconds


def _file_seconds(path: str) -> float | None:
    """Seconds of sound in a file (cached by path, time and size; None when it cannot be read)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    cache_key = (path, st.st_mtime, st.st_size)
    if cache_key not in _DURATIONS:
        seconds = None
        try:
            if aud is not None:
                sound = aud.Sound(path)
                seconds = sound.length / float(sound.specs[0])
            else:  # WAV only (4.2's bpy module): read it once
                from ..scantalk_addon.audio.waveform import read_wav

                rate, samples = read_wav(path)
                seconds = samples.shape[0] / float(rate)
        except Exception:  # noqa: BLE001 - a damaged file: Animate says why; the panel just has no estimate
            seconds = None
        _DURATIONS.clear()  # one entry: the panel asks about the active object's file
        _DURATIONS[cache_key] = seconds if seconds is None or seconds > 0 else None
    return _DURATIONS[cache_key]


def duration_seconds(scene: bpy.types.Scene, settings: Any) -> float | None:
    """Seconds of speech the object's audio setting gives (for the panel's frame estimate), or None."""
    if settings.audio_source == "STRIP":
        try:
            strip = pick_strip(scene, settings.sound_strip)
        except AudioError:
            return None
        _c, left, right = compat.strip_frames(strip)
        return (right - left) / timing.scene_rate(scene.render.fps, scene.render.fps_base)
    if not settings.audio_path:
        return None
    return _file_seconds(os.path.abspath(bpy.path.abspath(settings.audio_path)))


def strip_label(scene: bpy.types.Scene, settings: Any) -> str:
    """What the panel says about the strip in use, e.g. "Using 'Dialog' (under the playhead), from frame 22"."""
    try:
        strip = pick_strip(scene, settings.sound_strip)
    except AudioError:
        return ""
    left = compat.strip_frames(strip)[1]
    why = ""
    if not settings.sound_strip:
        _c, lo, hi = compat.strip_frames(strip)
        why = " (under the playhead)" if lo <= scene.frame_current < hi else " (the first)"
    return f"Using '{strip.name}'{why}, from frame {left}"


__all__ = ["AudioSource", "can_decode", "decode", "default_strip", "duration_seconds", "file_source", "pick_strip", "resolve",
           "settings_reason", "sound_strips", "strip_label", "strip_source"]
