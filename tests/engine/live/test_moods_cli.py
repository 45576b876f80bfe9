"""`animate --mood/--moods/--mood-transition`: bad input is one error line before any compute, nothing written;
on the ICT rig the mood lands in the .json and Live Link .csv weights."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from scantalk_addon.live.moods import signature

from ict_runs import ICT_PROXY


def _moods_file(tmp_path: Path, content) -> str:
    path = tmp_path / "moods.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return str(path)


BAD = [
    ("unknown mood", lambda p: ["--mood", "grumpy"], "unknown mood 'grumpy'; choose one of neutral, happy"),
    ("intensity above 1.5", lambda p: ["--mood", "happy:1.7"], "must be from 0 (none) to 1.5"),
    ("intensity not a number", lambda p: ["--mood", "happy:much"], "must be a number from 0 to 1.5"),
    ("negative transition", lambda p: ["--mood", "sad", "--mood-transition", "-0.5"], "from 0.1 to 2 s"),
    ("file not a list", lambda p: ["--moods", _moods_file(p, {"time": 0, "mood": "sad"})], "is not a non-empty list"),
    ("entry without intensity", lambda p: ["--moods", _moods_file(p, [{"time": 0, "mood": "sad"}])],
     "must have exactly time, mood and intensity"),
    ("times out of order", lambda p: ["--moods", _moods_file(p, [{"time": 2, "mood": "sad", "intensity": 1},
                                                                 {"time": 1, "mood": "happy", "intensity": 1}])],
     "is not after the one before"),
    ("unknown mood in the file", lambda p: ["--moods", _moods_file(p, [{"time": 0, "mood": "Elated", "intensity": 1}])],
     "unknown mood 'Elated'"),
    ("file not JSON", lambda p: ["--moods", _moods_file(p, "[{time: 0}]")], "cannot read the moods file"),
    ("intensity out of range in the file",
     lambda p: ["--moods", _moods_file(p, [{"time": 0, "mood": "sad", "intensity": -1}])], "entry 1's intensity"),
]


@pytest.mark.parametrize("case, flags, fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_mood_input_is_one_error_line_exit_2_and_nothing_written(case, flags, fragment, tmp_path, testdata_dir,
                                                                     oracle_dir, short_wav, animate_cli):
    out = tmp_path / "out.json"
    proc = animate_cli(["--rig", str(testdata_dir / "ict_facekit" / "ict_face_arkit.npz"), "--audio", short_wav,
                        "--checkpoint", str(oracle_dir / "scantalk_random.pth.tar"), "--output", str(out),
                        *flags(tmp_path)])
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 2 and len(lines) == 1 and fragment in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and "shape keys; checkpoint" not in proc.stderr  # before any set-up
    assert not out.exists()


def test_a_mood_on_a_vertex_output_is_refused_saying_it_needs_a_rig(tmp_path, oracle_dir, short_wav, animate_cli):
    out = tmp_path / "out.npy"
    proc = animate_cli(["--mesh", str(oracle_dir / "flame_decimated.ply"), "--audio", short_wav, "--checkpoint",
                        str(oracle_dir / "scantalk_random.pth.tar"), "--output", str(out), "--mood", "happy"])
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 2 and len(lines) == 1 and "--mood/--moods drive a rig's own keys" in lines[0]
    assert not out.exists()


def test_animate_rig_carries_the_timed_moods_in_the_json_and_live_link_csv(testdata_dir, oracle_dir, tmp_path,
                                                                          cut_wav, animate_cli):
    """A clip that starts happy and turns sad at 1 s: the brows of the .csv and .json follow (the upper face is
    never capped), both outputs carry the same weights, and the mood is laid over the rig's own split keys."""
    audio = cut_wav(oracle_dir / "speech_b_16k.wav", 2.5, out=tmp_path / "speech.wav")
    moods = _moods_file(tmp_path, [{"time": 1.0, "mood": "sad", "intensity": 1.0}])
    common = ["--rig", str(testdata_dir / "ict_facekit" / "ict_face_arkit.npz"), "--audio", audio, "--checkpoint",
              str(oracle_dir / "scantalk_random.pth.tar"), "--align", "auto", "--mood", "happy:0.8", "--moods", moods,
              "--mood-transition", "0.4", *ICT_PROXY]
    proc = animate_cli([*common, "--output", str(tmp_path / "out.csv")])
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "out.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    inner = np.array([float(r["BrowInnerUp"]) for r in rows])
    cheek = np.array([float(r["CheekSquintLeft"]) for r in rows])
    assert cheek[:20].min() >= 0.8 * signature("happy")["cheekSquintLeft"] - 1e-6  # happy from the start
    assert inner[-15:].min() >= signature("sad")["browInnerUp"] - 1e-6  # sad at the end: the inner brows up
    assert cheek[-15:].max() <= cheek[:20].min() - 0.3  # and the happy cheeks gone
    proc = animate_cli([*common, "--output", str(tmp_path / "out.json")])
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "out.json").read_text())
    w = np.array(doc["weights"])
    for key in ("browInnerUp_L", "browInnerUp_R"):
        assert w[-15:, doc["names"].index(key)].min() >= signature("sad")["browInnerUp"] - 1e-6
    np.testing.assert_allclose(w[:, doc["names"].index("cheekSquint_L")], cheek, atol=1e-5)


def test_animate_rig_carries_the_mood_in_the_glbs_morph_weights_and_in_no_other_key(testdata_dir, oracle_dir,
                                                                                   tmp_path, cut_wav, animate_cli):
    """`--mood happy:1 --output OUT.glb` against the same run without it: the weights animation of happy's keys
    differs (the cheeks hold the signature all through: the upper face is never capped), every other key's is
    the same."""
    from scantalk_addon.solve.names import arkit_name
    from scantalk_addon.solve.rigfile import parse_gltf, read_accessor

    audio = cut_wav(oracle_dir / "speech_b_16k.wav", 1.0, out=tmp_path / "speech.wav")
    common = ["--rig", str(testdata_dir / "ict_facekit" / "ict_face_arkit.npz"), "--audio", audio, "--checkpoint",
              str(oracle_dir / "scantalk_random.pth.tar"), "--align", "auto", *ICT_PROXY]
    weights, names = {}, None
    for label, extra in (("plain", []), ("happy", ["--mood", "happy:1"])):
        out = tmp_path / f"{label}.glb"
        proc = animate_cli([*common, *extra, "--output", str(out)])
        assert proc.returncode == 0, proc.stderr
        doc, buffers = parse_gltf(out)
        (mesh_node,) = [n for n in doc["nodes"] if "mesh" in n]
        names = doc["meshes"][mesh_node["mesh"]]["extras"]["targetNames"]
        (channel,) = [c for c in doc["animations"][-1]["channels"] if c["target"]["path"] == "weights"]
        sampler = doc["animations"][-1]["samplers"][channel["sampler"]]
        times = read_accessor(doc, buffers, sampler["input"])[:, 0]
        weights[label] = read_accessor(doc, buffers, sampler["output"]).reshape(len(times), len(names))
    happy = signature("happy")
    mine = [i for i, n in enumerate(names) if arkit_name(n) in happy]
    assert {arkit_name(names[i]) for i in mine} == set(happy)
    diff = weights["happy"] - weights["plain"]
    for i in mine:
        assert np.abs(diff[:, i]).max() > 0.05, names[i]
        if arkit_name(names[i]).startswith("cheek"):
            assert weights["happy"][:, i].min() >= happy[arkit_name(names[i])] - 1e-5, names[i]
    others = [i for i in range(len(names)) if i not in mine]
    np.testing.assert_array_equal(weights["happy"][:, others], weights["plain"][:, others])
