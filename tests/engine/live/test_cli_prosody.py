"""The CLI's prosody flags (--brows, --brow-strength, --nods, --nod-strength): bad values are one error line
before any compute, and nothing is written."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ict_runs import ICT_PROXY

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def short_audio(oracle_dir, tmp_path_factory, cut_wav) -> str:
    return cut_wav(oracle_dir / "speech_a_16k.wav", 0.4, out=tmp_path_factory.mktemp("a") / "short.wav")


@pytest.mark.parametrize("flags, output, fragment", [
    (["--brows"], "out.npy", "--brows drive a rig's own keys"),
    (["--brows", "--brow-strength", "2.5"], "out.npy", "--brow-strength must be from 0 to 2"),
    (["--head-motion", "--nods", "--nod-strength", "-1"], "out.npy", "--nod-strength must be from 0 to 2"),
    (["--nods"], "out.npy", "--nods go on the head motion's pitch: add --head-motion"),
])
def test_prosody_flags_that_cannot_work_are_one_error_line_and_write_nothing(flags, output, fragment, tmp_path,
                                                                            oracle_dir, short_audio, animate_cli):
    out = tmp_path / output
    proc = animate_cli(["--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", short_audio, "--checkpoint",
                        str(oracle_dir / "scantalk_random.pth.tar"), "--output", str(out), *flags])
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()


def test_animate_rig_raises_the_brows_and_turns_the_glbs_head_with_the_nods(testdata_dir, oracle_dir, tmp_path):
    """`animate --rig ICT.npz --brows --head-motion --nods --output OUT.glb`: the brow keys' weights rise and the
    head node turns; the file is valid for the Khronos validator."""
    import json
    import wave

    import numpy as np

    from scantalk_addon.audio.voice_synth import placed_voice
    from scantalk_addon.solve.rigfile import parse_gltf, read_accessor

    voice = placed_voice(10.0, seed=8)
    audio = tmp_path / "voice.wav"
    with wave.open(str(audio), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(voice.rate)
        w.writeframes((np.clip(voice.samples, -1, 1) * 32767).astype("<i2").tobytes())
    env = dict(os.environ, SCANTALK_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("SCANTALK_CHECKPOINT", None)
    out = tmp_path / "out.glb"
    proc = subprocess.run([sys.executable, "-m", "scantalk_addon", "animate", "--rig",
                           str(testdata_dir / "ict_facekit" / "ict_face_arkit.npz"), "--audio", str(audio),
                           "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--align", "auto", "--brows",
                           "--head-motion", "--nods", "--seed", "1", *ICT_PROXY, "--output", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "brow raises" in proc.stderr and "nods" in proc.stderr
    doc, buffers = parse_gltf(out)
    anim = doc["animations"][-1]
    (mesh_node,) = [n for n in doc["nodes"] if "mesh" in n]
    names = doc["meshes"][mesh_node["mesh"]]["extras"]["targetNames"]
    (wch,) = [c for c in anim["channels"] if c["target"]["path"] == "weights"]
    times = read_accessor(doc, buffers, anim["samplers"][wch["sampler"]]["input"])[:, 0]
    weights = read_accessor(doc, buffers, anim["samplers"][wch["sampler"]]["output"]).reshape(len(times), -1)
    assert weights[:, names.index("browInnerUp_L")].max() > 0.05
    assert weights[:, names.index("browOuterUp_R")].max() > 0.04
    (channel,) = [c for c in anim["channels"] if c["target"]["path"] == "rotation"]
    quats = read_accessor(doc, buffers, anim["samplers"][channel["sampler"]]["output"])
    assert len(quats) == len(times) and np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-6)
    turned = 2 * np.degrees(np.arccos(np.clip(np.abs(quats[:, 3]), 0, 1)))  # the angle of each frame's turn
    assert turned.max() > 0.5
    node = shutil.which("node")
    validator = REPO / "tools" / "node" / "validate_gltf.js"
    report = json.loads(subprocess.run([node, str(validator), str(out)], capture_output=True, text=True,
                                       timeout=120).stdout)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
