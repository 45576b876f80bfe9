"""The CLI's prosody flags (--brows, --brow-strength, --nods, --nod-strength): bad values are one error line
before any compute, and nothing is written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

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
                                                                            oracle_dir, short_audio):
    out = tmp_path / output
    env = dict(os.environ, SCANTALK_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("SCANTALK_CHECKPOINT", None)
    proc = subprocess.run([sys.executable, "-m", "scantalk_addon", "animate", "--mesh",
                           str(oracle_dir / "flame_decimated.ply"), "--audio", short_audio, "--checkpoint",
                           str(oracle_dir / "scantalk_random.pth.tar"), "--output", str(out), *flags],
                          cwd=REPO, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()
