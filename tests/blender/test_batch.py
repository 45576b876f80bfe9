"""Headless batch: tools/batch_animate.py in a bpy subprocess on a saved .blend with two faces."""

import json
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def faces_blend(blender, oracle, short_audio, session_dir) -> Path:
    """A saved .blend with two FLAME heads, FaceA and FaceB (made once; the tests never write it)."""
    src = session_dir / "batch_source" / "faces.blend"
    src.parent.mkdir(exist_ok=True)
    blender.run("make_batch_blend", blend=str(src), **dict(oracle, short_audio=short_audio))
    return src


# The Blender side (open the .blend, both outputs, save a copy, re-open it) runs on every line in the manifest test
# below; this one adds the tool's own argument forms (--pair, --jobs) and exit code, the same Python on every line.
@pytest.mark.primary_line
def test_batch_animate_many_pairs(blender, params, session_dir, faces_blend):
    work = session_dir / "batch"
    work.mkdir(exist_ok=True)
    src = work / "faces.blend"
    shutil.copy(faces_blend, src)
    jobs = work / "jobs.csv"
    jobs.write_text(f"# object,audio,output\nFaceB,{params['short_audio']},SHAPE_KEYS\n")
    out = work / "out" / "animated.blend"
    out.parent.mkdir(exist_ok=True)
    cmd = [blender.python, str(REPO / "tools" / "batch_animate.py"), "--blend", str(src),
           "--pair", "FaceA", params["short_audio"], "--pair", "NoSuchFace", params["short_audio"],
           "--jobs", str(jobs), "--output", "MESH_CACHE", "--checkpoint", params["checkpoint"],
           "--save-as", str(out)]
    r = subprocess.run(cmd, cwd=work, env=blender.env(), capture_output=True, text=True, timeout=900)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("SCANTALK_BATCH ")]
    assert lines, r.stdout[-4000:] + r.stderr[-4000:]
    summary = json.loads(lines[-1][len("SCANTALK_BATCH "):])
    assert r.returncode == 1, "one pair names a missing object: the batch must say so in its exit code"
    by = {rec["object"]: rec for rec in summary["results"]}
    assert by["FaceA"]["ok"] and by["FaceA"]["output"] == "MESH_CACHE", by["FaceA"]
    assert by["FaceB"]["ok"] and by["FaceB"]["output"] == "SHAPE_KEYS", by["FaceB"]
    assert not by["NoSuchFace"]["ok"] and "no object named" in by["NoSuchFace"]["error"]
    assert (out.parent / "scantalk" / "FaceA.pc2").is_file()
    info = blender.run("check_batch_blend", blend=str(out), **params)
    assert info["FaceA"]["moved"] > 1e-4 and info["FaceB"]["moved"] > 1e-4


def test_batch_bad_arguments_exit_2(blender):
    r = subprocess.run([blender.python, str(REPO / "tools" / "batch_animate.py")], env=blender.env(),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "nothing to do" in r.stderr


def test_batch_manifest_saves_a_copy_with_both_output_modes(blender, params, session_dir, faces_blend):
    """The CLI batch's manifest (blend, object instead of mesh): results in a saved copy, the source untouched."""
    work = session_dir / "batch_manifest"
    work.mkdir(exist_ok=True)
    src = work / "faces.blend"
    shutil.copy(faces_blend, src)
    before = src.read_bytes()
    manifest = work / "shots.csv"
    manifest.write_text(f"blend,object,audio,output,id\nfaces.blend,FaceA,{params['short_audio']},mesh_cache,a\n"
                        f"faces.blend,FaceB,{params['short_audio']},SHAPE_KEYS,b\n")
    out = work / "animated"
    cmd = [blender.python, str(REPO / "tools" / "batch_animate.py"), "--manifest", str(manifest), "--out", str(out),
           "--checkpoint", params["checkpoint"]]
    r = subprocess.run(cmd, cwd=work, env=blender.env(), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    copy = out / "faces" / "faces.blend"
    report = json.loads((out / "report.json").read_text())
    assert [(row["id"], row["status"], row["output"]) for row in report["rows"]] == [
        ("a", "done", str(copy)), ("b", "done", str(copy))]
    assert src.read_bytes() == before, "without --in-place the source .blend must stay as it was"
    info = blender.run("check_batch_blend", blend=str(copy), **params)
    assert info["FaceA"]["moved"] > 1e-4 and info["FaceB"]["moved"] > 1e-4
