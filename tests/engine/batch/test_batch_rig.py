"""The batch manifest's `rig` column (issue 25): `auto` or a rig file, the solved weights out.

The manifest's checks need no cluster; the rows themselves run through `plan` and `run_task` in this process,
as a Dask worker runs them (tests/engine/batch/test_batch.py runs the clusters), with the real make_rig.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scantalk_addon.autorig.rigfiles import rig_npz_bytes
from scantalk_addon.batch import task as batch_task
from scantalk_addon.batch.manifest import ManifestError, read_manifest
from scantalk_addon.batch.plan import output_name, plan, read_record
from scantalk_addon.solve.names import ARKIT_NAMES


def test_the_rig_column_takes_auto_or_a_rig_file_and_checks_each_row(tmp_path) -> None:
    (tmp_path / "m.csv").write_text(
        "id,mesh,audio,rig,output\n"
        "a,face.ply,a.wav,AUTO,\n"
        "b,,b.wav,rigs/face.glb,b.csv\n"
        "c,face.ply,c.wav,rigs/face.npz,\n"
        "d,face.ply,d.wav,auto,d.pc2\n"
        "e,face.ply,e.wav,face.ply,\n"
        "f,face.ply,f.wav,,\n")
    a, b, c, d, e, f = read_manifest(tmp_path / "m.csv")
    assert a.rig == "auto" and a.mesh == tmp_path / "face.ply" and a.error is None and output_name(a) == "a.json"
    assert b.rig == str(tmp_path / "rigs" / "face.glb") and b.mesh is None and b.error is None
    assert output_name(b) == "b.csv"
    assert "not both" in c.error
    assert "writes the solved weights" in d.error
    assert "neither auto nor a rig file" in e.error
    assert f.rig == "" and f.error is None and output_name(f) == "f.pc2"


def test_a_manifest_of_rig_files_needs_no_mesh_column_and_a_blender_one_takes_no_rig(tmp_path) -> None:
    (tmp_path / "m.jsonl").write_text('{"rig": "face.npz", "audio": "a.wav"}\n')
    (row,) = read_manifest(tmp_path / "m.jsonl")
    assert row.error is None and row.id == "face_a" and output_name(row) == "face_a.json"
    (tmp_path / "b.csv").write_text("blend,object,audio,rig\nx.blend,Face,a.wav,auto\n")
    with pytest.raises(ManifestError) as info:
        read_manifest(tmp_path / "b.csv", source="blend")
    assert "unknown column(s) rig" in str(info.value)


def test_rig_rows_make_the_keys_once_per_mesh_solve_onto_them_and_read_rig_files(tmp_path, oracle_dir,
                                                                                  short_wav) -> None:
    mesh = tmp_path / "face.ply"
    mesh.write_bytes((oracle_dir / "flame_decimated.ply").read_bytes())
    (tmp_path / "a.wav").write_bytes(Path(short_wav).read_bytes())
    (tmp_path / "m.csv").write_text("id,mesh,audio,rig,output\n"
                                    "one,face.ply,a.wav,auto,one.json\n"
                                    "two,face.ply,a.wav,auto,two.csv\n")
    out = tmp_path / "out"
    tasks, errors = plan(read_manifest(tmp_path / "m.csv"), out, oracle_dir / "scantalk_random.pth.tar",
                         "auto", "test")
    assert errors == {} and [t.rig for t in tasks] == ["auto", "auto"] and tasks[0].group == tasks[1].group
    batch_task._MADE.clear()
    first = batch_task.run_task(tasks[0])
    assert first.status == "done", first.error
    second = batch_task.run_task(tasks[1])
    assert second.status == "done", second.error
    assert len(batch_task._MADE) == 1, "the second row of the mesh made its keys again"
    assert second.seconds["rig"] < first.seconds["rig"] / 5
    doc = json.loads((out / "one.json").read_text())
    names = doc["names"]
    assert set(names) <= set(ARKIT_NAMES) and len(names) >= 51 and len(doc["weights"]) == first.frames
    assert np.ptp(np.array(doc["weights"])[:, names.index("jawOpen")]) > 0.05
    assert (out / "two.csv").read_text().startswith("Timecode,BlendShapeCount")
    assert read_record(tasks[0]) is not None and read_record(tasks[0])["keys"] == names
    # the made rig as a file, in a manifest of its own: the same keys solved
    (rig_file, _align, _warnings), = batch_task._MADE.values()
    (tmp_path / "face.npz").write_bytes(rig_npz_bytes(rig_file.rig.neutral, rig_file.triangles, rig_file.rig.names,
                                                      rig_file.rig.deltas))
    (tmp_path / "r.csv").write_text("id,rig,audio,output\nthree,face.npz,a.wav,three.json\n")
    (three,), errors = plan(read_manifest(tmp_path / "r.csv"), out, oracle_dir / "scantalk_random.pth.tar", "auto",
                            "test")
    assert errors == {} and three.mesh == ""
    got = batch_task.run_task(three)
    assert got.status == "done", got.error
    assert json.loads((out / "three.json").read_text())["names"] == names
    # the same rig row with liveliness and a mood: laid over the same solve, as `animate --rig --mood` lays them
    (tmp_path / "l.csv").write_text("id,rig,audio,output,mood,blinks\nfour,face.npz,a.wav,four.json,happy,1\n")
    (four,), errors = plan(read_manifest(tmp_path / "l.csv"), out, oracle_dir / "scantalk_random.pth.tar", "auto",
                           "test")
    assert errors == {} and four.live == {"mood": "happy", "blinks": True}
    assert batch_task.run_task(four).status == "done"
    plain = np.array(json.loads((out / "three.json").read_text())["weights"])
    lively = np.array(json.loads((out / "four.json").read_text())["weights"])
    squint = names.index("cheekSquintLeft")  # AU6, the upper face of happy: at full strength, speaking or not
    assert lively[:, squint].mean() > plain[:, squint].mean() + 0.2
    # a rig row on a mesh that is no head fails alone, with the head fit's reason
    import trimesh

    trimesh.creation.icosphere(subdivisions=3, radius=0.1).export(tmp_path / "ball.ply")
    (tmp_path / "bad.csv").write_text("id,mesh,audio,rig\nball,ball.ply,a.wav,auto\n")
    (ball,), _ = plan(read_manifest(tmp_path / "bad.csv"), out, oracle_dir / "scantalk_random.pth.tar", "auto",
                      "test")
    failed = batch_task.run_task(ball)
    assert failed.status == "failed" and "cannot place the mesh as a head" in failed.error
    assert not (out / "ball.json").exists()
