"""The manifest's liveliness columns: one per liveliness option, checked per row by the CLI's own checks, in
the input hash, and refused on a vertex-cache row where nothing could carry them (the jaw follow can)."""

from __future__ import annotations

import numpy as np
import pytest

from scantalk_addon.batch.liveliness import LIVELINESS_COLUMNS
from scantalk_addon.batch.manifest import read_manifest
from scantalk_addon.batch.plan import plan


def test_every_liveliness_option_has_a_column():
    assert LIVELINESS_COLUMNS == ("blinks", "blink_interval", "gaze", "head_motion", "seed", "jaw_follow", "brows",
                                  "brow_strength", "nods", "nod_strength")


def test_liveliness_cells_are_parsed_and_bad_ones_are_that_rows_error(tmp_path):
    (tmp_path / "m.csv").write_text(
        "id,mesh,audio,blinks,blink_interval,gaze,head_motion,seed,jaw_follow,brows,brow_strength,nods,nod_strength\n"
        "ok,a.ply,a.wav,yes,2.5,0,true,7,lower.npy,1,1.5,on,0.5\n"
        "interval,a.ply,a.wav,1,0.2,,,,,,,,\n"
        "strength,a.ply,a.wav,,,,,,,1,3,,\n"
        "nods,a.ply,a.wav,,,,,,,,,1,\n"
        "flag,a.ply,a.wav,maybe,,,,,,,,,\n"
        "seed,a.ply,a.wav,,,,,-1,,,,,\n")
    rows = {r.id: r for r in read_manifest(tmp_path / "m.csv")}
    ok = rows["ok"]
    assert ok.error is None
    assert ok.live == {"blinks": True, "blink_interval": 2.5, "gaze": False, "head_motion": True, "seed": 7,
                       "jaw_follow": str(tmp_path / "lower.npy"), "brows": True, "brow_strength": 1.5, "nods": True,
                       "nod_strength": 0.5}
    assert "blink interval of 0.2 s" in rows["interval"].error
    assert "--brow-strength must be from 0 to 2" in rows["strength"].error
    assert "add --head-motion" in rows["nods"].error
    assert "'maybe' is not yes or no" in rows["flag"].error
    assert "--seed must be 0 or more" in rows["seed"].error


def test_a_vertex_cache_row_refuses_rig_parts_and_hashes_its_jaw_follow(tmp_path, oracle_dir):
    mesh = oracle_dir / "flame_decimated.ply"
    audio = oracle_dir / "speech_b_16k.wav"
    np.save(tmp_path / "lower.npy", np.arange(10))
    (tmp_path / "m.csv").write_text(
        "id,mesh,audio,brows,jaw_follow,seed\n"
        f"brows,{mesh},{audio},1,,\n"
        f"jaw,{mesh},{audio},,lower.npy,\n"
        f"jaw_seed,{mesh},{audio},,lower.npy,3\n"
        f"plain,{mesh},{audio},,,\n")
    tasks, errors = plan(read_manifest(tmp_path / "m.csv"), tmp_path / "out", oracle_dir / "scantalk_random.pth.tar",
                         "auto", "test")
    assert list(errors) == ["brows"] and "--brows drive a rig's own keys" in errors["brows"]
    by_id = {t.id: t for t in tasks}
    assert by_id["jaw"].live == {"jaw_follow": str(tmp_path / "lower.npy")}
    hashes = {t.input_hash for t in tasks}
    assert len(hashes) == 3  # the jaw follow and the seed change what the row makes
    np.save(tmp_path / "lower.npy", np.arange(11))
    again, _ = plan(read_manifest(tmp_path / "m.csv"), tmp_path / "out", oracle_dir / "scantalk_random.pth.tar",
                    "auto", "test")
    assert {t.id: t.input_hash for t in again}["jaw"] != by_id["jaw"].input_hash  # the file's bytes count


@pytest.mark.parametrize("source", ["blend"])
def test_a_blender_manifest_takes_the_jaw_follow_as_a_vertex_group(tmp_path, source):
    (tmp_path / "m.csv").write_text("blend,object,audio,jaw_follow,brows\nx.blend,Face,a.wav,LowerTeeth,1\n")
    (row,) = read_manifest(tmp_path / "m.csv", source=source)
    assert row.error is None and row.live == {"jaw_follow": "LowerTeeth", "brows": True}


def test_a_rows_jaw_follow_moves_its_vertices_rigidly_in_the_output(tmp_path, oracle_dir, cut_wav):
    from scantalk_addon.batch.task import run_task

    audio = cut_wav(oracle_dir / "speech_b_16k.wav", 0.5, out=tmp_path / "short.wav")
    followed = np.arange(0, 400, 7)
    np.save(tmp_path / "lower.npy", followed)
    (tmp_path / "m.csv").write_text("id,mesh,audio,output,jaw_follow\n"
                                    f"jaw,{oracle_dir / 'flame_decimated.ply'},{audio},jaw.npy,lower.npy\n"
                                    f"plain,{oracle_dir / 'flame_decimated.ply'},{audio},plain.npy,\n")
    tasks, errors = plan(read_manifest(tmp_path / "m.csv"), tmp_path / "out", oracle_dir / "scantalk_random.pth.tar",
                         "auto", "test")
    assert errors == {}
    for task in tasks:
        assert run_task(task).status == "done"
    jaw, plain = np.load(tmp_path / "out" / "jaw.npy"), np.load(tmp_path / "out" / "plain.npy")
    others = np.setdiff1d(np.arange(jaw.shape[1]), followed)
    assert np.array_equal(jaw[:, others], plain[:, others])
    # each frame's followed vertices are one rigid motion of the rest pose's (pairwise distances kept)
    from scantalk_addon.mesh.meshio import load_mesh

    rest = load_mesh(oracle_dir / "flame_decimated.ply").vertices[followed]
    d0 = np.linalg.norm(rest[:, None] - rest[None], axis=2)
    for frame in jaw[:, followed]:
        assert np.allclose(np.linalg.norm(frame[:, None] - frame[None], axis=2), d0, atol=1e-5)


def test_a_rig_row_carries_its_liveliness_and_mood_cells_and_refuses_the_jaw_follow(tmp_path, oracle_dir):
    mesh, audio = oracle_dir / "flame_decimated.ply", oracle_dir / "speech_b_16k.wav"
    np.save(tmp_path / "teeth.npy", np.arange(10))
    (tmp_path / "changes.json").write_text('[{"time": 1.0, "mood": "sad", "intensity": 0.5}]')
    (tmp_path / "m.csv").write_text("id,mesh,audio,rig,output,brows,mood,moods,mood_transition,jaw_follow\n"
                                    f"r,{mesh},{audio},auto,r.json,1,happy:0.8,changes.json,0.4,\n"
                                    f"j,{mesh},{audio},auto,j.json,,,,,teeth.npy\n"
                                    f"bad,{mesh},{audio},auto,bad.json,,grumpy,,,\n")
    rows = {r.id: r for r in read_manifest(tmp_path / "m.csv")}
    assert "unknown mood 'grumpy'" in rows["bad"].error
    tasks, errors = plan(list(rows.values()), tmp_path / "out", oracle_dir / "scantalk_random.pth.tar", "auto", "test")
    (task,) = tasks
    assert task.live == {"brows": True, "mood": "happy:0.8", "moods": str(tmp_path / "changes.json"),
                         "mood_transition": 0.4}
    assert "jaw_follow is for vertex outputs" in errors["j"]
    # the moods file's bytes count in the row's hash: a changed file reruns the row
    (tmp_path / "changes.json").write_text('[{"time": 1.0, "mood": "sad", "intensity": 0.6}]')
    (again,), _ = plan([rows["r"]], tmp_path / "out", oracle_dir / "scantalk_random.pth.tar", "auto", "test")
    assert again.input_hash != task.input_hash
