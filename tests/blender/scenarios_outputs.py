"""Issue 8 scenarios inside the bpy module: Compact Shape Keys, motion controls, glTF round trip, preview movie.

Each runs in its own bpy process (driver.py); one process per test keeps the four Blender lines fast.
"""

from __future__ import annotations

import os
import sys
import time

import bpy  # noqa: I001
import numpy as np

from scenarios import (_artist_setup, activate, addon_module, animate, draw_panel, evaluated, expect_refusal, flame,
                       fresh_scene, no_job_left, snapshot, strips)

GLTF_TOL_M = 5e-4  # the target: positions within 0.5 mm of the engine output
COMPACT_TOL_M = 2e-4  # the compact target: 0.2 mm at every vertex of every frame
ORACLE_TOL_M = 1e-5  # the engine vs the reference network (test_oracle's tolerance)


def _rest(ob) -> np.ndarray:
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    key = ob.data.shape_keys
    (key.reference_key.data if key is not None else ob.data.vertices).foreach_get("co", co)
    return co.reshape(-1, 3)


def _keyframes(fc) -> np.ndarray:
    co = np.empty(len(fc.keyframe_points) * 2, np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def _fcurve_objects(id_data) -> dict:
    ad = id_data.animation_data
    act = ad.action
    if hasattr(act, "fcurve_ensure_for_datablock"):
        from bpy_extras import anim_utils

        bag = anim_utils.action_get_channelbag_for_slot(act, ad.action_slot)
        return {fc.data_path: fc for fc in bag.fcurves}
    return {fc.data_path: fc for fc in act.fcurves}


# ----------------------------------------------------------------------------- compact keys + motion + glTF


def s_compact_keys(p: dict) -> dict:
    """FLAME oracle as Compact Shape Keys (chosen as the preferences' default output) on an artist's object; the
    glTF exporter/importer round trip; Clear; the motion settings as job keys (blend_frames end to end: s_preview)."""
    fresh_scene(30)
    info: dict = {}
    props = bpy.ops.scantalk.animate_from_audio.get_rna_type().properties
    assert props["output"].default == "RIG", props["output"].default  # issue 25: ARKit weights by default
    prefs = bpy.context.preferences.addons[addon_module("settings").ADDON_ID].preferences
    assert prefs.default_output == "RIG" and prefs.compact_max_k == 64
    prefs.default_output = "COMPACT_KEYS"  # the exact per-vertex output, picked in the preferences
    ob, artist_action = _artist_setup(p)
    initial = snapshot(ob)
    assert ob.scantalk.output == "DEFAULT"  # -> the preference's default: now Compact Shape Keys
    # The oracle's checkpoint has random weights: its motion is far less low-rank than speech from the real
    # weights (64 keys leave 1.25 mm), so the cap goes up to reach the 0.2 mm target (K <= T always does).
    prefs.compact_max_k = 128
    t0 = time.perf_counter()
    animate(p, output=None)  # not given: the object's setting (Default) -> the preference -> Compact Shape Keys
    info["click_s"] = time.perf_counter() - t0
    s = ob.scantalk
    oracle = np.load(p["expected"]).astype(np.float64)
    T = oracle.shape[0]
    K = s.result_compact_k
    assert s.result_output == "COMPACT_KEYS" and s.last_frames == T and 1 <= K <= T, (s.result_output, K)
    assert not s.result_compact_capped and s.result_compact_max_error <= COMPACT_TOL_M
    key = ob.data.shape_keys
    names = [kb.name for kb in key.key_blocks]
    assert names[:2] == ["Basis", "Smile"], names[:3]
    ours = names[2:]
    # K basis keys, then the offset key that carries the constant part (its weight is 1 over the clip)
    assert ours == [f"ScanTalk_B{k:02d}" for k in range(K)] + ["ScanTalk_Offset"], ours
    assert all(key.key_blocks[n].relative_key == key.reference_key for n in ours)
    # every weight lies in [0, 1]: Blender's default sliders, left as they are
    assert all((key.key_blocks[n].slider_min, key.key_blocks[n].slider_max) == (0.0, 1.0) for n in ours)
    assert key.animation_data.action.name == artist_action, "the artist's action was replaced"
    fcs = _fcurve_objects(key)
    assert fcs['key_blocks["Smile"].value'] is not None
    linear = {kp.interpolation for n in ours for kp in fcs[f'key_blocks["{n}"].value'].keyframe_points}
    assert linear == {"LINEAR"}, linear
    keyed = {n: _keyframes(fcs[f'key_blocks["{n}"].value']) for n in ours}
    for n in ours:  # a keyframe at every output frame
        np.testing.assert_allclose(keyed[n][:, 0], 1 + np.arange(T), atol=1e-4)
    values = np.stack([keyed[n][:, 1] for n in ours[:K]])
    assert values.min() == 0.0 and values.max() == 1.0, (values.min(), values.max())
    assert np.all(keyed["ScanTalk_Offset"][:, 1] == 1.0)
    assert [m.name for m in ob.modifiers] == ["ArtistSmooth"]

    # The evaluated mesh reproduces the engine's output at every output frame (all T of them).
    worst = 0.0
    for m in range(T):
        worst = max(worst, float(np.abs(evaluated(ob, 1 + m).astype(np.float64) - oracle[m]).max()))
    half = float(np.abs(evaluated(ob, 1 + 40.5).astype(np.float64) - (oracle[40] + oracle[41]) / 2).max())
    # outside the clip the mesh holds the first and the last frame, as for the other outputs (the curves,
    # the offset's included, hold their end values)
    before = float(np.abs(evaluated(ob, 0).astype(np.float64) - oracle[0]).max())
    after = float(np.abs(evaluated(ob, T + 6).astype(np.float64) - oracle[-1]).max())
    assert max(before, after) <= COMPACT_TOL_M + ORACLE_TOL_M, (before, after)
    assert worst <= COMPACT_TOL_M + ORACLE_TOL_M, worst
    assert half <= COMPACT_TOL_M + ORACLE_TOL_M, half  # between frames: the linear blend, as the other outputs
    assert abs(s.result_compact_max_error_m - s.result_compact_max_error) < 1e-12  # a head in metres, scale 1
    assert worst <= s.result_compact_max_error + ORACLE_TOL_M, (worst, s.result_compact_max_error)
    info.update(k=K, worst_m=worst, half_m=half, outside_m=max(before, after), reported_max_m=s.result_compact_max_error,
                reported_rms_m=s.result_compact_rms_error, write_s=s.last_write_s)
    drawn = draw_panel()
    label = f"{K} keys, max error {s.result_compact_max_error_m * 1000:.3f} mm"
    assert ("label", label) in drawn, drawn
    assert ("operator", "scantalk.render_preview") in drawn

    info["gltf"] = _gltf_round_trip(p, ob, oracle)
    prefs.compact_max_k = 64

    # Clear gives the artist's object back: their key, its animation, their modifier, the rest mesh.
    bpy.ops.scantalk.clear()
    cleared = snapshot(ob)
    for k in ("keys", "key_fcurves", "modifiers", "verts", "actions"):
        assert cleared[k] == initial[k], (k, cleared[k], initial[k])
    assert s.result_compact_k == 0 and s.result_output == ""

    # The object's settings (what the panel sets) become the job's keys.
    plain = flame(p, "Plain")
    plain.scantalk.smoothing, plain.scantalk.offset, plain.scantalk.blend_frames = 2.5, 2, 4
    req = addon_module("operators.request").gather(bpy.context, {"audio_path": p["short_audio"],
                                                                 "checkpoint_path": p["checkpoint"]})
    run = addon_module("operators.animate").Run(req, lambda kind, text: None)
    job = run.job.job
    assert (job["smoothing"], job["offset"], job["blend_frames"], job["strength"]) == (2.5, 2, 4, 1.0), job
    assert job["output_format"] == "compact" and job["compact_max_k"] == 64 and job["output"].endswith(".npz")
    run.job.cleanup()
    # The operator's own range is the engine's (a script cannot pass a value the engine refuses).
    op = bpy.ops.scantalk.animate_from_audio.get_rna_type().properties
    motion = addon_module("scantalk_addon.motion.controls")
    assert (op["smoothing"].hard_max, op["offset"].hard_min, op["blend_frames"].hard_max) == (
        motion.SMOOTHING_MAX, -motion.OFFSET_MAX, motion.BLEND_MAX)
    assert "torch" not in sys.modules
    no_job_left()
    return info


def _gltf_round_trip(p: dict, ob, oracle: np.ndarray) -> dict:
    """Blender's glTF exporter (morph targets + weights animation) and importer on the compact result;
    every original vertex is matched by position (the exporter may split or reorder vertices)."""
    import addon_utils
    from mathutils import kdtree

    compat = addon_module("compat")
    addon_utils.enable("io_scene_gltf2", default_set=False)
    path = os.path.join(p["tmp"], "face.glb")
    activate(ob)
    wanted = dict(filepath=path, export_format="GLB", use_selection=True, export_apply=False, export_morph=True,
                  export_morph_normal=False, export_morph_animation=True, export_animations=True,
                  export_animation_mode="ACTIONS", export_force_sampling=True, export_optimize_animation_size=False,
                  export_materials="NONE", export_normals=False, export_texcoords=False,
                  export_sampling_interpolation_fallback="LINEAR")
    kw, missing = compat.operator_options(bpy.ops.export_scene.gltf, wanted)
    t0 = time.perf_counter()
    assert bpy.ops.export_scene.gltf(**kw) == {"FINISHED"}
    t_export = time.perf_counter() - t0
    before = set(bpy.data.objects)
    ikw, imissing = compat.operator_options(bpy.ops.import_scene.gltf, dict(filepath=path, merge_vertices=False,
                                                                             import_shading="NORMALS"))
    assert bpy.ops.import_scene.gltf(**ikw) == {"FINISHED"}
    new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    assert len(new) == 1, new
    imp = new[0]
    ikey = imp.data.shape_keys
    k = ob.scantalk.result_compact_k
    assert ikey is not None and len(ikey.key_blocks) - 1 >= k, (ikey, k)
    # Used as the importer leaves it: its sliders are 0..1, which clamp nothing since every weight is in [0, 1].
    sliders = sorted({(kb.slider_min, kb.slider_max) for kb in ikey.key_blocks[1:]})
    assert "ScanTalk_Offset" in ikey.key_blocks, [kb.name for kb in ikey.key_blocks]

    # Match the imported vertices to the original ones by rest position (world space).
    bpy.context.view_layer.update()
    rest_w = _world(ob, _rest(ob))
    tree = kdtree.KDTree(len(rest_w))
    for i, co in enumerate(rest_w):
        tree.insert(co, i)
    tree.balance()
    imp_rest = _world(imp, _rest(imp))
    match = np.empty(len(imp_rest), np.int64)
    dist = np.empty(len(imp_rest))
    for j, co in enumerate(imp_rest):
        _c, match[j], dist[j] = tree.find(co)
    assert dist.max() <= 1e-6, f"imported vertices not at any original rest position (max {dist.max():.2e} m)"
    assert len(np.unique(match)) == len(rest_w), "some original vertices have no imported counterpart"

    T = oracle.shape[0]
    rows = []
    for m in (0, 1, 17, 40, 77, T - 1):
        got = _world(imp, evaluated(imp, 1 + m))  # the importer puts glTF time t at scene frame 1 + t * fps
        want = _world(ob, oracle[m])[match]
        rows.append({"frame": m, "max": float(np.linalg.norm(got - want, axis=1).max())})
    worst = max(r["max"] for r in rows)
    assert worst <= GLTF_TOL_M, rows
    imp_action = ikey.animation_data.action if ikey.animation_data is not None else None
    imp_mesh = imp.data
    bpy.data.objects.remove(imp)
    bpy.data.meshes.remove(imp_mesh)
    if imp_action is not None and imp_action.users == 0:
        bpy.data.actions.remove(imp_action)
    bpy.context.view_layer.update()
    activate(ob)
    return {"rows": rows, "worst_m": worst, "export_s": t_export, "imported_sliders": sliders, "split": len(imp_rest) - len(rest_w),
            "options_missing": missing + imissing, "bytes": os.path.getsize(path)}


def _world(ob, co: np.ndarray) -> np.ndarray:
    m = np.array(ob.matrix_world, dtype=np.float64)
    return np.asarray(co, np.float64) @ m[:3, :3].T + m[:3, 3]


# ----------------------------------------------------------------------------- panel advice


def s_long_clip_advice(p: dict) -> dict:
    """Above 600 frames the panel recommends Compact Shape Keys or Mesh Cache before a Shape Keys run."""
    import wave

    fresh_scene(30)
    ob = flame(p)
    long_wav = os.path.join(p["tmp"], "long.wav")
    with wave.open(p["audio"], "rb") as src:
        params, data = src.getparams(), src.readframes(src.getnframes())
    with wave.open(long_wav, "wb") as dst:  # 7 copies of the 3.8 s oracle speech: about 800 frames at 30 fps
        dst.setparams(params)
        for _ in range(7):
            dst.writeframes(data)
    s = ob.scantalk

    def advice() -> str:
        text = " ".join(t for kind, t in draw_panel() if kind == "label")
        return text[text.index("About "):] if "plays slowly" in text else ""

    s.audio_path = long_wav
    shown = {}
    for output in ("SHAPE_KEYS", "COMPACT_KEYS", "MESH_CACHE", "DEFAULT"):
        s.output = output
        shown[output] = advice()
    s.audio_path, s.output = p["short_audio"], "SHAPE_KEYS"
    shown["short"] = advice()
    assert shown["SHAPE_KEYS"] and not shown["COMPACT_KEYS"] and not shown["MESH_CACHE"] and not shown["short"], shown
    assert not shown["DEFAULT"], shown  # the default output is Character's Shape Keys
    # The estimate is the audio's duration at the style's rate: 7 x 3.83 s at 30 fps, at 25 fps for BIWI.
    with wave.open(long_wav, "rb") as w:
        seconds = w.getnframes() / w.getframerate()
    assert shown["SHAPE_KEYS"].startswith(f"About {int(round(seconds * 30))} frames"), shown
    s.style, s.audio_path, s.output = "BIWI", long_wav, "SHAPE_KEYS"
    shown["biwi"] = advice()
    assert shown["biwi"].startswith(f"About {int(round(seconds * 25))} frames"), shown
    return {"advice": shown["SHAPE_KEYS"], "biwi": shown["biwi"], "expected": int(round(seconds * 30))}


# ----------------------------------------------------------------------------- preview movie


def _camera_sees(cam, ob, points_local: np.ndarray) -> tuple[float, float]:
    """(min, max) of the normalised image coordinates of the points (all in [0, 1]: inside the frame)."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    sc = bpy.context.scene
    w = _world(ob, points_local)
    uv = np.array([tuple(world_to_camera_view(sc, cam, Vector(v)))[:2] for v in w])
    return float(uv.min()), float(uv.max())


def s_preview(p: dict) -> dict:
    """render_preview on a short clip: the movie, the camera, restored settings, cancel; save a .blend
    for tools/render_preview.py."""
    sc = fresh_scene(30)
    ob = flame(p)
    ob.rotation_euler = (np.radians(90), 0.0, np.radians(20))  # stood up in Blender's Z-up, turned 20 degrees
    ob.location = (0.3, -0.2, 1.5)
    art_data = bpy.data.cameras.new("ArtistCam")
    art = bpy.data.objects.new("ArtistCam", art_data)
    sc.collection.objects.link(art)
    art.location = (5.0, -5.0, 3.0)
    sc.camera = art
    sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 1920, 1080, 50
    sc.render.engine = addon_module("compat").render_engine("EEVEE")  # the artist's; the preview uses Workbench
    sc.render.filepath = "//artist_render_"
    sc.render.image_settings.file_format = "JPEG"
    sc.frame_current = 7
    expect_refusal(lambda: bpy.ops.scantalk.render_preview(), "no ScanTalk result")
    animate(p, audio_path=p["short_audio"], align="BLENDER", output="COMPACT_KEYS", blend_frames=4)
    s = ob.scantalk
    # blend_frames reached the engine: the clip eases in from the rest pose (frame 0 is the rest mesh).
    assert float(np.abs(evaluated(ob, s.last_frame_start) - _rest(ob)).max()) <= 1e-6
    assert max(float(np.abs(evaluated(ob, f) - _rest(ob)).max()) for f in range(s.last_frame_start + 4,
                                                                                 s.last_frame_end - 4)) > 1e-5
    settings = _render_settings(sc)
    art_before = (tuple(art.matrix_world.translation), art.data.lens, art.name)
    n_scenes, n_sounds = len(bpy.data.scenes), len(bpy.data.sounds)

    movie = os.path.join(p["tmp"], "out", "face_preview.mp4")
    reports = []
    expect_refusal(lambda: bpy.ops.scantalk.render_preview(filepath=os.path.join(p["tmp"], "face.mov")), ".mp4")
    t0 = time.perf_counter()
    assert bpy.ops.scantalk.render_preview(filepath=movie, resolution=(320, 240), engine="WORKBENCH") == {"FINISHED"}
    t_render = time.perf_counter() - t0
    assert os.path.isfile(movie) and not [n for n in os.listdir(os.path.dirname(movie)) if n.startswith(".scantalk")]
    assert _render_settings(sc) == settings, "render settings were not restored"
    assert sc.camera == art and (tuple(art.matrix_world.translation), art.data.lens, art.name) == art_before
    assert len(bpy.data.scenes) == n_scenes and len(bpy.data.sounds) == n_sounds
    cam = bpy.data.objects["ScanTalk Preview Camera"]
    assert cam.type == "CAMERA" and cam.get("scantalk_owned") == ob.name
    lo, hi = _camera_sees(cam, ob, _rest(ob))
    assert 0.0 <= lo and hi <= 1.0 and hi - lo > 0.5, (lo, hi)  # the whole head in the frame, filling it
    # The camera is in front of the face: network +Z (the face's front) of a BLENDER-aligned head is local -Y.
    front = np.array(ob.matrix_world.to_3x3()) @ np.array([0.0, -1.0, 0.0])
    to_cam = np.array(cam.matrix_world.translation) - np.array(ob.matrix_world.translation)
    assert float(front @ to_cam) / np.linalg.norm(to_cam) > 0.95

    # Reused as the artist left it: moved by hand, it is not re-framed.
    cam.location.x += 0.05
    moved = tuple(cam.location)
    assert bpy.ops.scantalk.render_preview(filepath=movie, resolution=(160, 120)) == {"FINISHED"}
    assert tuple(cam.location) == moved and len([o for o in bpy.data.objects if o.type == "CAMERA"]) == 2

    # Cancel in the UI's modal path (stand-in events, as Blender would deliver them).
    from types import SimpleNamespace

    prev = addon_module("operators.preview")
    cancelled_movie = os.path.join(p["tmp"], "out", "cancelled.mp4")
    job = prev.PreviewRender(bpy.context, ob, cancelled_movie, (160, 120), "WORKBENCH",
                             lambda kind, text: reports.append((sorted(kind), text)))
    job.start(bpy.context)
    assert not bpy.ops.scantalk.render_preview.poll() and bpy.ops.scantalk.cancel_preview.poll()
    op_cls = prev.SCANTALK_OT_render_preview
    fake = SimpleNamespace(_job=job, _timer=None)
    fake._end = lambda ctx: op_cls._end(fake, ctx)
    timer, esc = SimpleNamespace(type="TIMER", value="NOTHING"), SimpleNamespace(type="ESC", value="PRESS")
    assert op_cls.modal(fake, bpy.context, timer) == {"RUNNING_MODAL"}
    progress = bpy.context.window_manager.scantalk_job.preview_progress
    assert 0.0 < progress < 1.0 and ("progress", f"Rendering '{ob.name}': {progress * 100:.0f}%") in draw_panel()
    assert op_cls.modal(fake, bpy.context, esc) == {"RUNNING_MODAL"}
    assert op_cls.modal(fake, bpy.context, timer) == {"CANCELLED"}
    assert any("cancelled" in t for _k, t in reports), reports
    assert not os.path.exists(cancelled_movie) and not os.path.exists(job.dir)
    assert _render_settings(sc) == settings and sc.camera == art and bpy.ops.scantalk.render_preview.poll()

    blend = os.path.join(p["tmp"], "preview.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    return {"movie": movie, "frames": [s.last_frame_start, s.last_frame_end], "render_s": t_render,
            "blend": blend, "audio": bool(bpy.app.build_options.audaspace), "fps": sc.render.fps,
            "strips": [st.name for st in strips(sc)]}


def _render_settings(sc) -> dict:
    r = sc.render
    ims = r.image_settings
    out = {n: getattr(r, n) for n in ("engine", "resolution_x", "resolution_y", "resolution_percentage", "filepath",
                                      "use_sequencer", "use_compositing", "film_transparent", "use_file_extension")}
    out.update({f"ims.{n}": getattr(ims, n) for n in ("file_format", "color_mode", "color_depth", "quality")})
    out.update(camera=sc.camera.name if sc.camera else None, frame=sc.frame_current, aa=sc.display.render_aa,
               scenes=sorted(s.name for s in bpy.data.scenes))
    return out


SCENARIOS = {name[2:]: fn for name, fn in globals().items() if name.startswith("s_")}
