"""Issue 19 in Blender: Output Character's Shape Keys and scantalk.solve_to_shape_keys (scenarios_rig.py)."""

import numpy as np
import pytest

from scantalk_addon.solve.rigfile import load_rig
from scantalk_addon.solve.solver import solve


def test_rig_output_keeps_the_artists_animation_and_clears_only_its_own(blender, params):
    info = blender.run("rig_output", **params)
    assert info["blink_at_10"] == 1.0, "the artist's action no longer plays on top"
    assert len({m["jawOpen"] for m in info["moved"]}) > 1, "the solved jawOpen does not move"
    assert info["mesh_err"] < 1e-6
    assert info["rerun_tracks"] == 1 and len(info["ours_after_rerun"]) == 1, info
    assert info["cleared"] == {"tracks": 0, "ours": [], "artist": True, "keys": ["Basis", "jawOpen", "mouthSmile_L",
                               "mouthSmile_R", "eyeBlink_L", "eyeBlink_R", "Custom"]}, info["cleared"]
    assert info["residual_keys"], "Keep Residual added no corrective keys"
    assert info["exact_motion_m"] > 1e-3, "the network's output does not move: the comparison protects nothing"
    assert info["keep_residual_worst_m"] <= 2e-4 + 1e-5, info
    assert "absolute shape keys" in info["refusals"][0] and "no shape keys" in info["refusals"][1]
    print(f"\n[scantalk] rig output: Blender write {info['write_s']:.3f} s (Keep Residual click {info['click_s']:.1f} s), "
          f"Keep Residual worst {info['keep_residual_worst_m'] * 1000:.4f} mm of a motion of "
          f"{info['exact_motion_m'] * 1000:.2f} mm")


@pytest.fixture(scope="module")
def solved(blender, oracle, short_audio):
    """One run of the solve_to_shape_keys scenario for the tests below (a bpy process is slow to start)."""
    return blender.run("solve_to_shape_keys", **dict(oracle, short_audio=short_audio))


def test_solve_to_shape_keys_recovers_keyed_weights_and_refuses_bad_motions(solved):
    info = solved
    assert info["weight_err"] <= 0.02, info
    assert info["gltf"]["worst"] <= 1e-3, info["gltf"]  # Blender's glTF exporter carries the solved animation
    assert info["gltf"]["range"] > 0.5, "the sampled weights do not move: the round trip protects nothing"
    assert "moves 100 vertices" in info["refusals"][0] and "NaN" in info["refusals"][1]
    assert info["blend_growth"] <= 5 * 2**20, info  # its write and stepping times are printed, not asserted
    print(f"\n[scantalk] solve_to_shape_keys, 300 frames: operator {info['operator_s']:.2f} s, Blender write "
          f"{info['write_s']:.3f} s, stepping 300 frames {info['step_300_s']:.3f} s, .blend +"
          f"{info['blend_growth'] / 2**20:.2f} MiB; glTF round trip ({info['gltf']['mode']}) worst "
          f"{info['gltf']['worst']:.2e}")


def test_the_engine_reads_a_rig_from_blenders_own_gltf_exporter(solved):
    """The .glb Blender's exporter wrote (vertices split at seams, targetNames in mesh.extras) as a `solve` rig."""
    rig_file = load_rig(solved["gltf"]["path"])
    names = list(rig_file.rig.names)
    assert names == ["jawOpen", "mouthSmile_L", "mouthSmile_R", "eyeBlink_L", "eyeBlink_R", "Custom"], names
    assert rig_file.triangles is not None and np.abs(rig_file.rig.deltas).max(axis=(1, 2)).min() > 0
    weights = np.linspace(0.0, 1.0, 12)[:, None] * np.array([1.0, 0.5, 0.5, 0.2, 0.2, 0.0])
    motion = rig_file.rig.neutral + np.einsum("tk,kvc->tvc", weights, rig_file.rig.deltas)
    got = solve(rig_file.rig, motion.astype(np.float32), fps=30)
    assert np.abs(got.weights - weights).max() < 0.05
