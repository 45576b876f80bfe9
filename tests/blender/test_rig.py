"""Issue 19 in Blender: Output Character's Shape Keys and scantalk.solve_to_shape_keys (scenarios_rig.py)."""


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


def test_solve_to_shape_keys_recovers_keyed_weights_and_refuses_bad_motions(blender, params):
    info = blender.run("solve_to_shape_keys", **params)
    assert info["weight_err"] <= 0.02, info
    assert "moves 100 vertices" in info["refusals"][0] and "NaN" in info["refusals"][1]
    assert info["write_s"] <= 1.0 and info["step_300_s"] <= 1.0 and info["blend_growth"] <= 5 * 2**20, info
    print(f"\n[scantalk] solve_to_shape_keys, 300 frames: operator {info['operator_s']:.2f} s, Blender write "
          f"{info['write_s']:.3f} s, stepping 300 frames {info['step_300_s']:.3f} s, .blend +"
          f"{info['blend_growth'] / 2**20:.2f} MiB")
