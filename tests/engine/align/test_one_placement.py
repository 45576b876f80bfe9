"""One placement everywhere (issue 24): every entry point that places a head gives the same transform.

`align` (its T.json), Show Alignment's call (`align.head.place_head`), `animate --align auto`, `animate --rig`,
`solve --align auto`, a `batch` row and Blender's worker (an animate job and a solve job) all reach the head fit
through align/head.py. Before, `align` and Show Alignment fitted the whole head, inner shells included, and put
an ICT-based character 17.2 mm / 11.4 degrees from where `animate --align auto` put it.

Each entry point runs for real up to its fit; a spy on the fit itself (`headfit.fit_head`, which align/head.py
calls) records what it returned and, for the commands that go on to the network or the solve, stops them there.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from scantalk_addon.align import headfit
from scantalk_addon.align.head import place_head
from scantalk_addon.cli import main


class _Placed(Exception):
    """Raised by the spy once a command has placed the head: what follows (network, solve) is not under test."""


class _Quiet:
    """The worker's emitter, unheard."""

    def progress(self, stage: str, fraction: float) -> None:
        pass

    def send(self, **msg) -> None:
        pass


@pytest.fixture(scope="module")
def ict_character(ict_head) -> dict:
    """The ICT head (cm, Y up: teeth, tongue, gums, sockets, lashes) as a hidden character's head in mm, Z up."""
    r = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    neutral = 10.0 * ict_head["neutral"] @ r.T + [0.0, 0.0, 1600.0]
    deltas = 10.0 * ict_head["deltas"][:8] @ r.T
    skin = np.zeros(len(neutral))
    skin[:ict_head["parts"]["head_and_neck"][1]] = 1.0
    return {"vertices": neutral, "triangles": ict_head["triangles"], "deltas": deltas,
            "names": ict_head["names"][:8], "skin": skin}


@pytest.fixture(scope="module")
def flame_character(oracle_dir) -> dict:
    """The oracle's FLAME (m, Y up: skin and two eyeballs) as a character's head in mm, Z up."""
    m = trimesh.load(oracle_dir / "FLAME_sample.ply", process=False)
    r = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    v = 1000.0 * np.asarray(m.vertices) @ r.T + [0.0, 0.0, 1600.0]
    deltas = np.random.default_rng(3).normal(0.0, 1.0, (2, len(v), 3))
    return {"vertices": v, "triangles": np.asarray(m.faces), "deltas": deltas, "names": ["jawOpen", "mouthClose"],
            "skin": None}


def _spy(monkeypatch, stop: list[bool]) -> list:
    """Record every HeadFit the head fit returns; raise _Placed after it while stop[0] is True. The shells of one
    mesh are found once (the visibility pass takes seconds on ICT) and handed to every entry point that asks for
    the same arrays: what each does with them is under test, not the pass."""
    from scantalk_addon.mesh import shells

    fits = []
    real = headfit.fit_head
    found: dict[bytes, object] = {}
    real_shells = shells.find_inner_shells

    def find_once(vertices, triangles):
        key = np.ascontiguousarray(vertices, np.float64).tobytes() + np.ascontiguousarray(triangles, np.int64).tobytes()
        if key not in found:
            found[key] = real_shells(vertices, triangles)
        return found[key]

    monkeypatch.setattr(shells, "find_inner_shells", find_once)

    def spy(*args, **kwargs):
        fit = real(*args, **kwargs)
        fits.append(fit)
        if stop[0]:
            raise _Placed
        return fit

    monkeypatch.setattr(headfit, "fit_head", spy)
    return fits


def _files(head: dict, tmp: Path, short_wav: str) -> dict:
    v, f = head["vertices"], head["triangles"]
    trimesh.Trimesh(v, f, process=False).export(tmp / "head.ply")
    np.savez(tmp / "rig.npz", neutral=v, deltas=head["deltas"], names=np.array(head["names"]), triangles=f)
    np.save(tmp / "motion.npy", np.stack([v, v + 0.1 * head["deltas"][0]]).astype(np.float32))
    np.save(tmp / "vertices.npy", v.astype(np.float32))
    np.save(tmp / "triangles.npy", np.asarray(f, np.int64))
    np.save(tmp / "deltas.npy", np.asarray(head["deltas"], np.float32))
    return {"mesh": str(tmp / "head.ply"), "rig": str(tmp / "rig.npz"), "motion": str(tmp / "motion.npy"),
            "audio": short_wav}


def _every_entry_point(head: dict, tmp: Path, short_wav: str, oracle_dir: Path, monkeypatch) -> dict:
    """{entry point: the matrix it placed the head with}."""
    from scantalk_addon.batch import task as batch_task
    from scantalk_addon.batch.plan import Task
    from scantalk_addon.worker.child import run_job

    paths = _files(head, tmp, short_wav)
    ckpt = str(oracle_dir / "scantalk_random.pth.tar")
    monkeypatch.setenv("SCANTALK_CACHE_DIR", str(tmp / "cache"))
    monkeypatch.setattr(batch_task, "keep_freed_memory", lambda: None)  # the Dask worker's allocator setting
    stop = [False]
    fits = _spy(monkeypatch, stop)
    placed: dict[str, np.ndarray] = {}

    def record(name: str, run) -> None:
        before = len(fits)
        try:
            run()
        except _Placed:
            pass
        assert len(fits) == before + 1, f"{name} did not place the head through align/head.py"
        placed[name] = fits[-1].transform.matrix

    # align writes T.json; Show Alignment calls place_head with the object's arrays (no vertex group)
    record("align", lambda: main(["align", "--mesh", paths["mesh"], "--output", str(tmp / "T.json")]))
    written = np.array(json.loads((tmp / "T.json").read_text())["matrix"])
    np.testing.assert_allclose(written, placed["align"], rtol=0, atol=1e-12)
    mesh = trimesh.load(paths["mesh"], process=False)  # what Blender's object holds: the file's float32
    record("Show Alignment", lambda: place_head(np.asarray(mesh.vertices), np.asarray(mesh.faces), None))
    stop[0] = True  # the rest would go on to the network or the solve
    out = str(tmp / "out.npy")
    record("animate --align auto", lambda: main(["animate", "--mesh", paths["mesh"], "--audio", paths["audio"],
                                                 "--checkpoint", ckpt, "--align", "auto", "--output", out]))
    record("animate --rig", lambda: main(["animate", "--rig", paths["rig"], "--audio", paths["audio"], "--checkpoint",
                                          ckpt, "--align", "auto", "--output", str(tmp / "w.json")]))
    record("solve --align auto", lambda: main(["solve", "--rig", paths["rig"], "--motion", paths["motion"], "--fps",
                                               "30", "--align", "auto", "--output", str(tmp / "s.json")]))
    task = Task(id="row", line=2, mesh=paths["mesh"], audio=paths["audio"], style="vocaset", align="auto",
                strength=1.0, checkpoint=ckpt, output=out, output_name="out.npy", record=str(tmp / "rec.json"),
                input_hash="", group="")
    record("batch", lambda: batch_task.run_task(task))
    job = {"vertices": str(tmp / "vertices.npy"), "triangles": str(tmp / "triangles.npy"), "audio": paths["audio"],
           "checkpoint": ckpt, "output": str(tmp / "out.pc2"), "style": "vocaset", "align": "auto"}
    record("Blender's Animate (worker)", lambda: run_job(job, _Quiet()))
    record("Blender's solve (worker)", lambda: run_job({**job, "task": "solve", "rig_deltas": str(tmp / "deltas.npy"),
                                                         "rig_names": head["names"], "motion": paths["motion"],
                                                         "fps": 30, "output": str(tmp / "sw.json")}, _Quiet()))
    return placed


@pytest.fixture(scope="module")
def placements(request, tmp_path_factory, short_wav, oracle_dir) -> dict:
    """{head: {entry point: matrix}}, each head's entry points run once for the module."""
    out = {}
    for which in ("ict_character", "flame_character"):
        with pytest.MonkeyPatch.context() as monkeypatch:
            out[which] = _every_entry_point(request.getfixturevalue(which), tmp_path_factory.mktemp(which), short_wav,
                                            oracle_dir, monkeypatch)
    return out


@pytest.mark.parametrize("which", ["ict_character", "flame_character"])
def test_every_entry_point_places_a_head_with_the_same_transform(which, placements):
    placed = placements[which]
    reference = placed["align"]
    for name, matrix in placed.items():
        np.testing.assert_allclose(matrix, reference, rtol=0, atol=1e-9 * np.abs(reference).max(), err_msg=name)


def test_the_transform_align_writes_for_an_ict_character_is_its_skins(ict_character, placements):
    """The issue's figure: `align` put the whole ICT-based character 17.2 mm / 11.4 degrees from its skin alone."""
    v, f = ict_character["vertices"], ict_character["triangles"]
    written = placements["ict_character"]["align"]
    alone = headfit.fit_head(v, f, ict_character["skin"]).transform.matrix
    pts = v[ict_character["skin"] > 0]
    offset_mm = 1000 * np.linalg.norm((pts @ written[:3, :3].T + written[:3, 3]) - (pts @ alone[:3, :3].T + alone[:3, 3]),
                                      axis=1).mean()
    ra, rb = written[:3, :3], alone[:3, :3]
    ra, rb = ra / np.cbrt(np.linalg.det(ra)), rb / np.cbrt(np.linalg.det(rb))
    angle = np.degrees(np.arccos(np.clip((np.trace(ra.T @ rb) - 1) / 2, -1, 1)))
    print(f"\n[scantalk] ICT character (mm, Z up): align vs its skin alone {offset_mm:.3f} mm, {angle:.3f} deg")
    assert offset_mm <= 1.0 and angle <= 0.5


def test_show_alignments_placement_in_blenders_process_loads_no_torch(oracle_dir):
    """Show Alignment calls place_head inside Blender: the shells pass (numpy, scipy) must not pull torch in.
    FLAME with a strip added, so the pass looks into it rather than taking the quick way out."""
    import subprocess
    import sys

    code = ("import sys; import numpy as np; import trimesh; from scantalk_addon.align.head import place_head; "
            "m = trimesh.load(%r, process=False); v, f = np.asarray(m.vertices), np.asarray(m.faces); "
            "xs = np.linspace(0.02, 0.05, 12); "
            "s = np.concatenate([np.stack([xs, np.full(12, 0.035), np.full(12, 0.09)], 1), "
            "np.stack([xs, np.full(12, 0.036), np.full(12, 0.091)], 1)]); "
            "sf = np.array([[i, i + 1, 12 + i] for i in range(11)] + [[i + 1, 13 + i, 12 + i] for i in range(11)]); "
            "place_head(np.concatenate([v, s]), np.concatenate([f, sf + len(v)])); "
            "print('torch' in sys.modules)" % str(oracle_dir / "FLAME_sample.ply"))
    repo = Path(__file__).resolve().parents[3]
    proc = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"
