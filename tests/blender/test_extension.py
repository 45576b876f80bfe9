"""The installed extension inside Blender (bpy 5.0.1 and 4.2 LTS): oracle, re-run, clear, bad input."""

import pytest

TOL_MAX, TOL_RMS = 1e-5, 1e-6


def test_install_register_and_poll_messages(blender, params):
    info = blender.run("registered", **params)
    assert info["module"] == "bl_ext.user_default.scantalk"
    assert info["torch_loaded"] is False


@pytest.mark.parametrize("output", ["SHAPE_KEYS", "MESH_CACHE"])
@pytest.mark.parametrize("fps", [30, 24])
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


def test_worker_killed_and_cancel_mid_run(blender, params):
    info = blender.run("killed_and_cancelled", **params)
    assert "SIGKILL" in info["kill_msg"]  # (the scenario asserts the cancel itself; its cancel_s is no test's to time)


def test_click_to_result_timing(blender, params):
    """Not a speed target: records engine time vs Blender write time for the FLAME case (pytest -s)."""
    info = blender.run("timing", **params)
    for r in info["runs"]:
        w = r["worker"]
        print(f"\n[scantalk] timing {r['output']} ({r['cache']} operator cache): click->result {r['click_to_result_s']:.2f} s"
              f" = worker process {r['worker_process_s']:.2f} s (imports {w.get('imports', 0):.2f}, load {w['load']:.2f},"
              f" audio {w['audio']:.2f}, operators {w['operators']:.2f}, network {w['network']:.2f},"
              f" write {w['write']:.2f}) + Blender write {r['blender_write_s']:.3f} s + the rest")
