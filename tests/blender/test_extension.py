"""The installed extension inside Blender (every line): oracle, re-run, clear, bad input."""

import pytest

TOL_MAX, TOL_RMS = 1e-5, 1e-6

# The oracle on every line: Mesh Cache at 24 fps from frame 11 (the PC2 modifier's frame mapping, the saved
# file's `//` path) runs everywhere; the other three cases (the engine's frame maths, the same on every line)
# on the primary line. Exact Shape Keys against the oracle on every line: test_head_of_character (the EMPTY run).
ORACLE_CASES = [pytest.param("SHAPE_KEYS", 30, marks=pytest.mark.primary_line, id="SHAPE_KEYS-30"),
                pytest.param("MESH_CACHE", 30, marks=pytest.mark.primary_line, id="MESH_CACHE-30"),
                pytest.param("SHAPE_KEYS", 24, marks=pytest.mark.primary_line, id="SHAPE_KEYS-24"),
                pytest.param("MESH_CACHE", 24, id="MESH_CACHE-24")]


def test_install_register_and_poll_messages(blender, params):
    info = blender.run("registered", **params)
    assert info["module"] == "bl_ext.user_default.scantalk"
    assert info["torch_loaded"] is False


@pytest.mark.parametrize(("output", "fps"), ORACLE_CASES)
def test_flame_oracle_on_the_evaluated_mesh(blender, params, output, fps, session_dir):
    extra = {}
    if fps == 24:
        extra["frame_start"] = 11  # an explicit start frame, not the scene's
    if output == "MESH_CACHE":
        extra["save_blend"] = str(session_dir / f"saved-{fps}" / "scene.blend")
    info = blender.run("oracle", output=output, fps=fps, **params, **extra)
    assert len(info["rows"]) >= 6
    assert all(r["max"] <= TOL_MAX and r["rms"] <= TOL_RMS for r in info["rows"]), info["rows"]
    assert info["torch_loaded"] is False
    print(f"\n[scantalk] {output} @ {fps} fps: click->result {info['t_click']:.1f} s "
          f"(engine stages {info['engine_s']:.1f} s, worker process {info['worker_s']:.1f} s, "
          f"Blender write {info['write_s']:.2f} s); worst "
          f"{max(r['max'] for r in info['rows']):.2e} m; strip {info['strip']}")


def test_rerun_replaces_and_clear_restores(blender, params):
    info = blender.run("rerun_and_clear", **params)
    assert info["modifiers"] == [["ScanTalk", "MESH_CACHE"], ["ArtistSmooth", "SMOOTH"]]


def test_bad_inputs_are_refused_and_change_nothing(blender, params):
    info = blender.run("bad_inputs", **params)
    m = info["messages"]
    assert "No active object" in m["no_active_object"]
    assert "not a mesh" in m["non_mesh"]
    assert "has no faces" in m["no_faces"]
    assert "Google Drive" in m["no_checkpoint"] and "github.com/miccunifi/ScanTalk" in m["no_checkpoint"]
    assert "ScanTalk cache has 5023" in m["vertex_count_changed"]
    assert info["job_dirs_left"] == []


# The SIGKILL and the cancel file are the worker's (tests/engine/test_jobs.py, test_warm_worker.py); the operators'
# one modal loop (operators/modal.WorkerModal) is driven with Esc on every line by test_autorig's Make ARKit Keys.
@pytest.mark.primary_line
def test_worker_killed_and_cancel_mid_run(blender, params):
    info = blender.run("killed_and_cancelled", **params)
    assert "SIGKILL" in info["kill_msg"]  # (the scenario asserts the cancel itself; its cancel_s is no test's to time)

