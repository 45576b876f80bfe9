"""Issue 8 in Blender: Compact Shape Keys (the exact per-vertex output), motion controls, glTF round trip, preview movie.

Four bpy processes in all, kept short for the four Blender lines: the compact scenario animates the
FLAME oracle once and reuses it for the glTF round trip; the preview renders a 0.7 s clip small.
"""

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def test_compact_keys_motion_controls_and_gltf_round_trip(blender, params):
    info = blender.run("compact_keys", **params)
    # Every output frame of the evaluated mesh is within 0.2 mm of the engine's own output (scenario).
    assert info["worst_m"] <= 2e-4 + 1e-5 and 1 <= info["k"] <= 128, info
    g = info["gltf"]
    assert g["worst_m"] <= 5e-4, g
    print(f"\n[scantalk] compact: K={info['k']}, worst {info['worst_m'] * 1000:.3f} mm (reported "
          f"{info['reported_max_m'] * 1000:.3f} mm, RMS {info['reported_rms_m'] * 1000:.4f} mm), Blender write "
          f"{info['write_s']:.3f} s; glTF round trip worst {g['worst_m'] * 1000:.3f} mm, {g['bytes']} bytes, "
          f"{g['split']} split vertices, imported sliders {g['imported_sliders']}, "
          f"options this line lacks: {g['options_missing']}")


def test_long_clip_recommends_compact_or_mesh_cache(blender, params):
    info = blender.run("long_clip_advice", **params)
    assert info["expected"] > 600 and "Compact Shape Keys" in info["advice"] and "Mesh Cache" in info["advice"], info


def _ffprobe(path: str) -> dict:
    exe = shutil.which("ffprobe")
    if exe is None:
        pytest.fail("ffprobe not found: tools/setup.sh installs Debian's ffmpeg (apt-get install ffmpeg)", pytrace=False)
    r = subprocess.run([exe, "-v", "error", "-count_frames", "-show_streams", "-show_format", "-of", "json", path],
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def _check_movie(path: str, frames: int, fps: int, audio: bool) -> dict:
    probe = _ffprobe(path)
    video = [s for s in probe["streams"] if s["codec_type"] == "video"]
    sound = [s for s in probe["streams"] if s["codec_type"] == "audio"]
    assert len(video) == 1 and video[0]["codec_name"] == "h264", probe
    assert int(video[0]["nb_read_frames"]) == frames, (video[0]["nb_read_frames"], frames)
    num, den = map(int, video[0]["r_frame_rate"].split("/"))
    assert num / den == fps, video[0]["r_frame_rate"]
    assert abs(float(probe["format"]["duration"]) - frames / fps) <= 1.5 / fps + 0.05, probe["format"]
    assert len(sound) == (1 if audio else 0), sound
    if audio:
        assert sound[0]["codec_name"] == "aac"
    return {"frames": frames, "size": [video[0]["width"], video[0]["height"]], "audio": len(sound)}


def test_preview_movie_and_headless_script(blender, params):
    t0 = time.perf_counter()
    info = blender.run("preview", **params)
    t_scenario = time.perf_counter() - t0
    n = info["frames"][1] - info["frames"][0] + 1
    got = _check_movie(info["movie"], n, info["fps"], info["audio"])
    assert got["size"] == [160, 120]  # the second render (the first at 320x240 was replaced)
    out = Path(info["blend"]).with_name("from_tool.mp4")
    t0 = time.perf_counter()
    r = subprocess.run([blender.python, str(REPO / "tools" / "render_preview.py"), info["blend"], "Face", str(out),
                        "--resolution", "320", "240"], env=blender.env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    t_tool = time.perf_counter() - t0
    got = _check_movie(str(out), n, info["fps"], info["audio"])
    assert got["size"] == [320, 240]
    bad = subprocess.run([blender.python, str(REPO / "tools" / "render_preview.py"), info["blend"], "NoSuchFace",
                          str(out)], env=blender.env(), capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "no object named 'NoSuchFace'" in bad.stderr, bad.stderr[-2000:]
    print(f"\n[scantalk] preview: {n} frames 320x240 in {info['render_s']:.1f} s (operator), audio {info['audio']}; "
          f"scenario process {t_scenario:.1f} s, tools/render_preview.py {t_tool:.1f} s")
