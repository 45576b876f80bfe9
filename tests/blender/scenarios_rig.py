"""Issue 19 scenarios inside the bpy module: Output Character's Shape Keys and scantalk.solve_to_shape_keys.

The character: the FLAME oracle with six relative keys of its own (smooth local pushes, ARKit-named but one),
an artist's action keying eyeBlink_L and a driver on Custom. Each scenario runs in its own bpy process.
"""

from __future__ import annotations

import os
import time

import bpy  # noqa: I001
import numpy as np

from scenarios import activate, animate, evaluated, expect_refusal, flame, fresh_scene, snapshot

NAMES = ["jawOpen", "mouthSmile_L", "mouthSmile_R", "eyeBlink_L", "eyeBlink_R", "Custom"]


def _rest(ob) -> np.ndarray:
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.shape_keys.reference_key.data.foreach_get("co", co)
    return co.reshape(-1, 3)


def _rest_of(ob) -> np.ndarray:
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def _rigged(p: dict, name: str = "Face", artist: bool = True):
    """FLAME with the six keys; the artist's action (eyeBlink_L 0 at frame 1, 1 at frame 10) and a driver."""
    ob = flame(p, name)
    v = np.array([vert.co for vert in ob.data.vertices], dtype=np.float32)
    rng = np.random.default_rng(0)
    centres = v[rng.choice(len(v), len(NAMES), replace=False)]
    falloff = np.exp(-((v[None] - centres[:, None]) ** 2).sum(axis=2) / 0.03 ** 2)
    deltas = (falloff[:, :, None] * rng.normal(scale=0.006, size=(len(NAMES), 1, 3))).astype(np.float32)
    ob.shape_key_add(name="Basis", from_mix=False)
    for n, d in zip(NAMES, deltas):
        kb = ob.shape_key_add(name=n, from_mix=False)
        kb.data.foreach_set("co", (v + d).ravel())
    key = ob.data.shape_keys
    if artist:
        blink = key.key_blocks["eyeBlink_L"]
        blink.value = 0.0
        blink.keyframe_insert("value", frame=1)
        blink.value = 1.0
        blink.keyframe_insert("value", frame=10)
        fc = key.key_blocks["Custom"].driver_add("value")
        fc.driver.expression = "0.25"
    return ob, v, deltas


def _track(ob):
    ad = ob.data.shape_keys.animation_data
    return [t for t in ad.nla_tracks if t.name == "ScanTalk"] if ad is not None else []


def _artist_state(ob) -> dict:
    bpy.context.scene.frame_set(1)
    key = ob.data.shape_keys
    ad = key.animation_data
    return {"action": ad.action.name if ad and ad.action else None,
            "drivers": sorted(d.data_path for d in ad.drivers) if ad else [],
            "values": {kb.name: round(kb.value, 6) for kb in key.key_blocks}}


def s_rig_output(p: dict) -> dict:
    """Animate with Output Character's Shape Keys: the weights on ScanTalk's own NLA track, the artist's action
    and driver untouched and still playing; re-run replaces, Clear removes only ScanTalk's; Keep Residual brings
    the evaluated mesh to the network's exact output; bad keys are refused and change nothing."""
    fresh_scene(30)
    exact_ob = flame(p, "Exact")  # the network's exact per-frame output, for Keep Residual
    animate(p, audio_path=p["short_audio"])
    ob, v, deltas = _rigged(p)
    activate(ob)
    before = _artist_state(ob)
    ob.scantalk.output = "RIG"
    animate(p, audio_path=p["short_audio"], output="RIG")
    s = ob.scantalk
    tracks = _track(ob)
    assert s.result_output == "RIG" and len(tracks) == 1 and len(tracks[0].strips) == 1, [t.name for t in tracks]
    strip = tracks[0].strips[0]
    ours = strip.action
    assert ours.get("scantalk_owned") and ours != ob.data.shape_keys.animation_data.action
    after = _artist_state(ob)
    assert after["action"] == before["action"] and after["drivers"] == before["drivers"] == ['key_blocks["Custom"].value']
    import json

    summary = json.loads(s.result_rig)
    assert summary["keys"] == 5 and summary["arkit"] == 5, summary  # Custom is driven: left out
    # Playback: the artist's action plays on top (eyeBlink_L keyed 1 at frame 10); our keys move.
    sc = bpy.context.scene
    moved = []
    for f in (2, 6, 12):
        sc.frame_set(f)
        moved.append({n: round(ob.data.shape_keys.key_blocks[n].value, 4) for n in ("jawOpen", "eyeBlink_L")})
    sc.frame_set(10)
    blink_at_10 = ob.data.shape_keys.key_blocks["eyeBlink_L"].value
    evaluated_mesh = evaluated(ob, 6)
    values = np.array([ob.data.shape_keys.key_blocks[n].value for n in NAMES])
    values[NAMES.index("Custom")] = 0.25  # the driver
    expected = _rest(ob) + np.einsum("k,kvc->vc", values, deltas)
    mesh_err = float(np.abs(evaluated_mesh - expected).max())

    # Re-run: one track, one action of ours; Clear: none, the artist's things as they were.
    animate(p, audio_path=p["short_audio"], output="RIG")
    rerun_tracks = len(_track(ob))
    ours_left = [a.name for a in bpy.data.actions if a.get("scantalk_owned") and a.name.startswith("ScanTalk_Face")]
    bpy.ops.scantalk.clear()
    cleared = {"tracks": len(_track(ob)), "ours": [a.name for a in bpy.data.actions if a.get("scantalk_owned") and a.name.startswith("ScanTalk_Face")],
               "artist": _artist_state(ob) == before, "keys": [kb.name for kb in ob.data.shape_keys.key_blocks]}

    # Keep Residual: corrective compact keys make up what six keys cannot say.
    s.keep_residual = True
    t0 = time.perf_counter()
    animate(p, audio_path=p["short_audio"], output="RIG")
    click_s = time.perf_counter() - t0
    residual_keys = [kb.name for kb in ob.data.shape_keys.key_blocks if kb.name.startswith("ScanTalk_")]
    ob.data.shape_keys.animation_data.action = None  # the artist's blink off, the driver to 0: only ScanTalk's
    ob.data.shape_keys.animation_data.drivers[0].driver.expression = "0.0"
    worst = 0.0
    exact_motion = max(float(np.abs(evaluated(exact_ob, f) - _rest_of(exact_ob)).max()) for f in (2, 5, 9, 14))
    for f in (2, 5, 9, 14):
        worst = max(worst, float(np.abs(evaluated(ob, f) - evaluated(exact_ob, f)).max()))

    # Refusals: absolute keys, no keys; nothing changes.
    ob.data.shape_keys.use_relative = False
    snap = snapshot(ob)
    absolute = expect_refusal(lambda: animate(p, audio_path=p["short_audio"], output="RIG"), "absolute shape keys")
    assert snapshot(ob) == snap
    ob.data.shape_keys.use_relative = True
    bare = flame(p, "Bare")
    activate(bare)
    bare.scantalk.rig_keys = "jawOpen"  # keys named but absent (with none named, issue 25 makes them: test_autorig)
    no_keys = expect_refusal(lambda: animate(p, audio_path=p["short_audio"], output="RIG"), "no shape keys")
    return {"moved": moved, "blink_at_10": blink_at_10, "mesh_err": mesh_err, "rerun_tracks": rerun_tracks,
            "ours_after_rerun": ours_left, "cleared": cleared, "residual_keys": residual_keys,
            "keep_residual_worst_m": worst, "exact_motion_m": exact_motion, "write_s": s.last_write_s, "click_s": click_s,
            "refusals": [absolute, no_keys]}


def s_solve_to_shape_keys(p: dict) -> dict:
    """scantalk.solve_to_shape_keys on a 300-frame .npy of known weights: the weights come back keyed; the write,
    300 frames of playback and the .blend's growth are timed; a motion of another vertex count and NaN are refused."""
    fresh_scene(30)
    ob, v, deltas = _rigged(p, artist=False)
    t = np.arange(300) / 30.0
    weights = np.clip(np.stack([0.5 + 0.5 * np.sin(2 * np.pi * (0.7 + 0.13 * k) * t + k) for k in range(6)], 1), 0, 1)
    weights[:, NAMES.index("Custom")] = 0.0
    motion = (v[None] + np.einsum("tk,kvc->tvc", weights, deltas)).astype(np.float32)
    tmp = p["tmp"]
    np.save(os.path.join(tmp, "motion.npy"), motion)
    blend0 = os.path.join(tmp, "before.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend0)
    ob = bpy.data.objects["Face"]
    activate(ob)
    ob.scantalk.align = "NONE"
    t0 = time.perf_counter()
    res = bpy.ops.scantalk.solve_to_shape_keys(motion_path=os.path.join(tmp, "motion.npy"), fps=30.0, frame_start=1)
    op_s = time.perf_counter() - t0
    assert res == {"FINISHED"}, res
    sc = bpy.context.scene
    got = np.zeros_like(weights)
    for f in range(1, 301, 37):
        sc.frame_set(f)
        got[f - 1] = [ob.data.shape_keys.key_blocks[n].value for n in NAMES]
    rows = list(range(0, 300, 37))
    err = float(np.abs(got[rows] - weights[rows]).max())
    t0 = time.perf_counter()
    for f in range(1, 301):
        sc.frame_set(f)
    step_s = time.perf_counter() - t0
    blend1 = os.path.join(tmp, "after.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend1)
    growth = os.path.getsize(blend1) - os.path.getsize(blend0)
    ob = bpy.data.objects["Face"]
    gltf = _gltf_round_trip(p, ob)
    activate(ob)
    snap = snapshot(ob)
    np.save(os.path.join(tmp, "short.npy"), motion[:, :100])
    other = expect_refusal(lambda: bpy.ops.scantalk.solve_to_shape_keys(motion_path=os.path.join(tmp, "short.npy")),
                           "moves 100 vertices")
    bad = motion.copy()
    bad[3, 7, 1] = np.nan
    np.save(os.path.join(tmp, "nan.npy"), bad)
    nan = expect_refusal(lambda: bpy.ops.scantalk.solve_to_shape_keys(motion_path=os.path.join(tmp, "nan.npy")), "NaN")
    assert snapshot(ob) == snap
    return {"weight_err": err, "operator_s": op_s, "write_s": ob.scantalk.last_write_s, "step_300_s": step_s,
            "blend_growth": growth, "refusals": [other, nan], "gltf": gltf}


def _gltf_round_trip(p: dict, ob) -> dict:
    """Blender's own glTF exporter on the solved object (ScanTalk's NLA track), then its importer: the
    re-imported key weights against the solved ones, frame by frame (glTF time t at scene frame 1 + t·fps)."""
    import addon_utils

    from scenarios import addon_module

    compat = addon_module("compat")
    addon_utils.enable("io_scene_gltf2", default_set=False)
    path = os.path.join(p["tmp"], "rig.glb")
    activate(ob)
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, 300
    modes = []
    for mode in ("NLA_TRACKS", "SCENE"):
        wanted = dict(filepath=path, export_format="GLB", use_selection=True, export_apply=False, export_morph=True,
                      export_morph_normal=False, export_morph_animation=True, export_animations=True,
                      export_animation_mode=mode, export_force_sampling=True, export_optimize_animation_size=False,
                      export_materials="NONE", export_normals=False, export_texcoords=False,
                      export_sampling_interpolation_fallback="LINEAR")
        kw, _missing = compat.operator_options(bpy.ops.export_scene.gltf, wanted)
        assert bpy.ops.export_scene.gltf(**kw) == {"FINISHED"}
        before = set(bpy.data.objects)
        ikw, _ = compat.operator_options(bpy.ops.import_scene.gltf, dict(filepath=path, merge_vertices=False))
        assert bpy.ops.import_scene.gltf(**ikw) == {"FINISHED"}
        imported = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
        assert len(imported) == 1, imported
        imp = imported[0]
        ikey = imp.data.shape_keys
        names = [n for n in NAMES[:-1]]
        assert ikey is not None and all(n in ikey.key_blocks for n in names), [kb.name for kb in ikey.key_blocks]
        iad = ikey.animation_data
        if iad is not None and iad.action is None and len(iad.nla_tracks):  # the importer stashes actions in NLA
            iad.action = iad.nla_tracks[0].strips[0].action
        worst, seen = 0.0, []
        for f in (1, 40, 113, 200, 299):
            sc.frame_set(f)
            ours = np.array([ob.data.shape_keys.key_blocks[n].value for n in names])
            theirs = np.array([ikey.key_blocks[n].value for n in names])
            worst = max(worst, float(np.abs(ours - theirs).max()))
            seen.append(ours)
        for o in [o for o in bpy.data.objects if o not in before]:
            bpy.data.objects.remove(o)
        bpy.context.view_layer.update()
        modes.append({"mode": mode, "worst": worst, "range": float(np.ptp(np.array(seen)))})
        if worst <= 1e-3:
            break
    activate(ob)
    return {"modes": modes, "worst": modes[-1]["worst"], "mode": modes[-1]["mode"], "range": modes[-1]["range"],
            "path": path}


SCENARIOS = {name[2:]: fn for name, fn in globals().items() if name.startswith("s_")}
