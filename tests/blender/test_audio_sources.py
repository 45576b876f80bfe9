"""Issue 12 in Blender: any format Blender plays, a sound strip already in the edit, bad audio refused.

The FLAC/MP3 files are written here with soundfile (a test requirement), the trimmed reference is an
engine run (the CLI) on the oracle WAV cut exactly where the strip's handles put it.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io.wavfile
import soundfile

REPO = Path(__file__).resolve().parents[2]
TOL_MAX, TOL_RMS = 1e-5, 1e-6


@pytest.fixture(scope="module")
def audio_files(session_dir: Path, oracle: dict) -> dict:
    d = session_dir / "audio-files"
    d.mkdir(exist_ok=True)
    rate, data = scipy.io.wavfile.read(oracle["audio"])
    assert rate == 16000 and data.dtype == np.int16
    out = {"flac": str(d / "speech.flac"), "mp3": str(d / "speech.mp3"), "corrupt_mp3": str(d / "broken.mp3")}
    soundfile.write(out["flac"], data, rate, subtype="PCM_16")
    soundfile.write(out["mp3"], data, rate, format="MP3")
    Path(out["corrupt_mp3"]).write_bytes(b"ID3\x04\x00\x00\x00\x00\x00\x10" + np.random.default_rng(7).bytes(4000))
    # The strip: sound from frame 10, 12 frames trimmed at its start, visible to its end; Blender makes the
    # 3.867 s sound 116 frames long at 30 fps, so the engine must hear seconds 12/30 .. 116/30 of the WAV.
    i0, i1 = int(np.floor(12 / 30 * rate + 1e-6)), int(np.floor(116 / 30 * rate + 1e-6))
    trimmed = d / "trimmed.wav"
    scipy.io.wavfile.write(trimmed, rate, data[i0:i1])
    npy = d / "trimmed_expected.npy"
    env = dict(os.environ, SCANTALK_CACHE_DIR=str(d / "cache"), PYTHONPATH=str(REPO))
    env.pop("SCANTALK_CHECKPOINT", None)
    r = subprocess.run([sys.executable, "-m", "scantalk_addon", "animate", "--mesh", oracle["flame_ply"], "--audio",
                        str(trimmed), "--checkpoint", oracle["checkpoint"], "--align", "none", "--output", str(npy)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out["trimmed_expected"] = str(npy)
    return out


def test_audio_files_beyond_wav_and_sound_strips(blender, params, audio_files):
    info = blender.run("audio_sources", **params, **audio_files)
    assert info["aud"] == info["audaspace"], info  # a build with audio support has Blender's aud module
    if not info["aud"]:  # the bpy 4.2 module from PyPI: refused with the reason and the conversion
        assert "no audio support" in info["flac_msg"] and "no audio support" in info["strip_msg"]
        print(f"\n[scantalk] bpy {blender.version}: no audio support; refused: {info['flac_msg']}")
        return
    rows = info["flac_rows"] + info["strip_rows"]
    assert all(r["max"] <= TOL_MAX and r["rms"] <= TOL_RMS for r in rows), rows
    m = info["messages"]
    assert "MP3" in m["corrupt_mp3"] and "export it again" in m["corrupt_mp3"]
    assert "a video without sound" in m["silent_video"]
    assert "no sound data" in m["no_sound_data"] and "Reply" in m["no_sound_data"]
    assert "not a sound strip" in m["not_sound"]
    print(f"\n[scantalk] bpy {blender.version}: FLAC worst {max(r['max'] for r in info['flac_rows']):.2e} m, "
          f"strip (from frame 22, 0.4 s in) worst {max(r['max'] for r in info['strip_rows']):.2e} m, "
          f"MP3 {info['mp3_frames']} frames; moved strip -> frames from {info['moved'][0]}, {info['moved'][1]} frames")
