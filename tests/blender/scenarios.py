"""Scenarios that run INSIDE the bpy module (a subprocess started by the tests), one per call of
`driver.py NAME PARAMS_JSON`. Each asserts what it can see in Blender and returns a JSON-able
dict for the pytest side. BLENDER_USER_RESOURCES is set by the parent before bpy is imported.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import bpy  # noqa: I001  (bpy first: it puts addon_utils on sys.path)
import addon_utils
import numpy as np

ADDON = "bl_ext.user_default.scantalk"
TOL_MAX, TOL_RMS = 1e-5, 1e-6
MODEL_FPS = 30


# ----------------------------------------------------------------------------- helpers


def enable_addon() -> None:
    try:
        bpy.ops.scantalk.animate_from_audio.get_rna_type()
        return  # already registered
    except KeyError:
        pass
    addon_utils.enable(ADDON, default_set=True)
    bpy.ops.scantalk.animate_from_audio.get_rna_type()  # KeyError if not registered


def addon_module(name: str):
    import importlib

    return importlib.import_module(f"{ADDON}.{name}")


def read_ply(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Binary little-endian PLY with float x,y,z and uchar/int triangle lists (the oracle's)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    nv = int(next(ln.split()[2] for ln in header if ln.startswith("element vertex")))
    nf = int(next(ln.split()[2] for ln in header if ln.startswith("element face")))
    v = np.frombuffer(data, dtype="<f4", count=nv * 3, offset=end).reshape(nv, 3)
    f = np.frombuffer(data, dtype=np.dtype([("n", "u1"), ("i", "<i4", 3)]), count=nf, offset=end + nv * 12)
    assert (f["n"] == 3).all()
    return v.copy(), f["i"].astype(np.int64)


def make_mesh_object(name: str, verts: np.ndarray, tris: np.ndarray) -> bpy.types.Object:
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(verts))
    me.vertices.foreach_set("co", verts.astype(np.float32).ravel())
    me.loops.add(tris.size)
    me.loops.foreach_set("vertex_index", tris.astype(np.int32).ravel())
    me.polygons.add(len(tris))
    me.polygons.foreach_set("loop_start", np.arange(0, tris.size, 3, dtype=np.int32))
    me.polygons.foreach_set("loop_total", np.full(len(tris), 3, dtype=np.int32))
    me.update()
    me.validate(verbose=False)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def flame(p: dict, name: str = "Face") -> bpy.types.Object:
    v, t = read_ply(p["flame_ply"])
    ob = make_mesh_object(name, v, t)
    activate(ob)
    return ob


def activate(ob) -> None:
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = ob
    if ob is not None:
        ob.select_set(True)


def fresh_scene(fps: int = 30) -> bpy.types.Scene:
    bpy.ops.wm.read_homefile(use_empty=True)
    enable_addon()  # read_homefile keeps extensions registered; make sure
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = fps, 1.0
    sc.frame_start, sc.frame_end = 1, 10
    return sc


def evaluated(ob, frame: float) -> np.ndarray:
    sc = bpy.context.scene
    whole = int(np.floor(frame))
    sc.frame_set(whole, subframe=float(frame - whole))
    dg = bpy.context.evaluated_depsgraph_get()
    me = ob.evaluated_get(dg).data
    out = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", out)
    return out.reshape(-1, 3)


def expected_at(oracle: np.ndarray, frame: float, frame_start: float, scene_fps: float) -> np.ndarray:
    """Independent of the add-on: model frame m = (f - start) * 30 / scene_fps, lerp, clamp."""
    m = (frame - frame_start) * MODEL_FPS / scene_fps
    m = min(max(m, 0.0), oracle.shape[0] - 1)
    lo = int(np.floor(m))
    hi = min(lo + 1, oracle.shape[0] - 1)
    a = m - lo
    return (1 - a) * oracle[lo].astype(np.float64) + a * oracle[hi].astype(np.float64)


def compare(ob, oracle, frames, frame_start, scene_fps) -> list[dict]:
    rows = []
    for f in frames:
        d = evaluated(ob, f).astype(np.float64) - expected_at(oracle, f, frame_start, scene_fps)
        rows.append({"frame": f, "max": float(np.abs(d).max()), "rms": float(np.sqrt((d**2).mean()))})
    bad = [r for r in rows if not (r["max"] <= TOL_MAX and r["rms"] <= TOL_RMS)]
    assert not bad, f"evaluated mesh differs from the oracle: {bad}"
    return rows


def strips(scene):
    se = scene.sequence_editor
    if se is None:
        return []
    return list(se.strips_all if hasattr(se, "strips_all") else se.sequences_all)


def action_fcurves(id_data) -> dict[str, list]:
    ad = id_data.animation_data if id_data is not None else None
    if ad is None or ad.action is None:
        return {}
    act = ad.action
    if hasattr(act, "fcurve_ensure_for_datablock"):
        from bpy_extras import anim_utils

        bag = anim_utils.action_get_channelbag_for_slot(act, ad.action_slot)
        coll = bag.fcurves if bag is not None else []
    else:
        coll = act.fcurves
    out = {}
    for fc in coll:
        co = np.empty(len(fc.keyframe_points) * 2, np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[fc.data_path] = co.round(5).tolist()
    return out


def snapshot(ob=None) -> dict:
    """Everything a failed run must leave as it was (object, its data, the scene)."""
    sc = bpy.context.scene
    snap = {
        "objects": sorted(o.name for o in bpy.data.objects),
        "actions": sorted(a.name for a in bpy.data.actions),
        "scene": [sc.frame_start, sc.frame_end, sc.render.fps, sc.render.fps_base],
        "strips": sorted((s.name, s.channel, s.frame_final_start) for s in strips(sc)),
        "sounds": sorted(s.name for s in bpy.data.sounds),
    }
    if ob is not None and ob.type == "MESH":
        me = ob.data
        co = np.empty(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
        keys = []
        if me.shape_keys is not None:
            for kb in me.shape_keys.key_blocks:
                kco = np.empty(len(kb.data) * 3, np.float32)
                kb.data.foreach_get("co", kco)
                keys.append((kb.name, round(kb.value, 6), kb.relative_key.name, hashlib.sha1(kco.tobytes()).hexdigest()))
        snap.update({
            "verts": hashlib.sha1(co.tobytes()).hexdigest(),
            "nverts": len(me.vertices),
            "keys": keys,
            "key_fcurves": action_fcurves(me.shape_keys),
            "modifiers": [(m.name, m.type) for m in ob.modifiers],
            "settings_result": ob.scantalk.result_output,
        })
    return snap


def animate(p: dict, **props) -> None:
    """The operator on the active object; output defaults to the exact per-frame Shape Keys that these
    scenarios compare with the oracle at 1e-5 (output=None: the object's setting, i.e. Compact Shape Keys)."""
    args = {"audio_path": p["audio"], "checkpoint_path": p["checkpoint"], "style": "VOCASET", "align": "NONE",
            "output": "SHAPE_KEYS"}
    args.update(props)
    args = {k: v for k, v in args.items() if v is not None}
    bpy.ops.scantalk.animate_from_audio(**args)


def expect_refusal(fn, fragment: str) -> str:
    try:
        fn()
    except RuntimeError as exc:
        msg = str(exc)
        assert fragment.lower() in msg.lower(), f"expected {fragment!r} in {msg!r}"
        return msg
    raise AssertionError(f"expected a refusal mentioning {fragment!r}, the call succeeded")


def no_job_left() -> None:
    jobs = addon_module("scantalk_addon.worker.jobs")
    assert jobs.active_jobs() == [], jobs.active_jobs()
    assert addon_module("operators.request").busy_object() is None


def job_dirs_left() -> list[str]:
    import tempfile

    return sorted(str(p) for p in Path(tempfile.gettempdir()).glob("scantalk-job-*"))


class FakeLayout:
    """Records what a panel's draw() asks for; checks every prop() names a real property."""

    def __init__(self, log: list) -> None:
        self._log = log
        self.enabled = True
        self.alert = False

    def _child(self, *a, **k):
        return FakeLayout(self._log)

    row = column = box = split = _child

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, f"draw() shows a missing property {name!r}"
        self._log.append(("prop", name))

    def prop_search(self, data, name, search_data, search_name, **kw):
        assert name in data.bl_rna.properties, f"draw() shows a missing property {name!r}"
        assert hasattr(search_data, search_name), f"draw() searches a missing collection {search_name!r}"
        self._log.append(("prop", name))

    def label(self, text="", **kw):
        self._log.append(("label", text))

    def template_list(self, listtype, list_id, dataptr, propname, active_dataptr, active_propname, **kw):
        assert hasattr(bpy.types, listtype), f"draw() shows an unregistered UIList {listtype!r}"
        assert propname in dataptr.bl_rna.properties and active_propname in active_dataptr.bl_rna.properties
        self._log.append(("template_list", listtype))

    def operator(self, idname, **kw):
        getattr(bpy.ops, idname.split(".")[0]).__getattr__(idname.split(".")[1]).get_rna_type()
        self._log.append(("operator", idname))

    def progress(self, factor=0.0, text="", **kw):
        assert 0.0 <= factor <= 1.0
        self._log.append(("progress", text))

    def separator(self, **kw):
        pass


def draw_panel() -> list:
    log: list = []
    panel_cls = bpy.types.SCANTALK_PT_animate
    fake = type("FakePanel", (), {"layout": FakeLayout(log)})()
    panel_cls.draw(fake, bpy.context)
    return log


# ----------------------------------------------------------------------------- scenarios


def _lip_line_button(ob) -> None:
    """A run that found closed lips: the panel warns and Select Lip Line selects them in Edit Mode."""
    assert not bpy.ops.scantalk.select_lip_line.poll()
    lips = list(range(100, 140, 2))
    ob.scantalk.lip_line = json.dumps({"vertices": len(ob.data.vertices), "indices": lips})
    drawn = draw_panel()
    assert ("operator", "scantalk.select_lip_line") in drawn
    assert any(kind == "label" and text.startswith("Closed mouth") for kind, text in drawn), drawn
    assert bpy.ops.scantalk.select_lip_line() == {"FINISHED"}
    assert ob.mode == "EDIT"
    bpy.ops.object.mode_set(mode="OBJECT")
    sel = np.empty(len(ob.data.vertices), bool)
    ob.data.vertices.foreach_get("select", sel)
    assert np.flatnonzero(sel).tolist() == lips
    ob.scantalk.lip_line = json.dumps({"vertices": len(ob.data.vertices) + 1, "indices": lips})  # mesh edited since
    assert not bpy.ops.scantalk.select_lip_line.poll() and not bpy.ops.scantalk.cut_lip_slit.poll()
    assert ("operator", "scantalk.select_lip_line") not in draw_panel()
    ob.scantalk.lip_line = ""

    # Cut Lip Slit on a closed "mouth": a 9 x 5 grid whose middle row is the lip line.
    nx, ny = 9, 5
    gv = np.array([[x * 0.01, y * 0.01, 0.0] for y in range(ny) for x in range(nx)])
    quads = [(y * nx + x, y * nx + x + 1, (y + 1) * nx + x + 1) for y in range(ny - 1) for x in range(nx - 1)]
    quads += [(y * nx + x, (y + 1) * nx + x + 1, (y + 1) * nx + x) for y in range(ny - 1) for x in range(nx - 1)]
    grid = make_mesh_object("Lips", gv, np.array(quads))
    activate(grid)
    row = list(range(2 * nx + 1, 3 * nx - 1))  # the corners of the mouth are inside the grid
    grid.scantalk.lip_line = json.dumps({"vertices": len(gv), "indices": row})
    assert bpy.ops.scantalk.cut_lip_slit() == {"FINISHED"}
    assert len(grid.data.vertices) == len(gv) + len(row) - 2  # the lip vertices split, the corners kept
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(grid.data)
    boundary = sum(1 for e in bm.edges if e.is_boundary)
    bm.free()
    assert boundary == 2 * (nx - 1) + 2 * (ny - 1) + 2 * (len(row) - 1), boundary  # the rim, both lips of the slit
    assert grid.scantalk.lip_line == "" and not bpy.ops.scantalk.select_lip_line.poll()
    activate(ob)


def s_registered(p: dict) -> dict:
    enable_addon()
    assert "torch" not in sys.modules, "enabling the add-on imported torch"
    mod = sys.modules[ADDON]
    ops = {}
    for op in ("animate_from_audio", "clear", "cancel", "check", "show_alignment", "select_lip_line", "render_preview",
               "cancel_preview", "solve_to_shape_keys"):
        getattr(bpy.ops.scantalk, op).get_rna_type()
        ops[op] = True
    assert "SCANTALK_PT_animate" in dir(bpy.types)
    prefs = bpy.context.preferences.addons[ADDON].preferences
    for name in ("checkpoint_path", "threads", "default_output"):
        assert hasattr(prefs, name)
    props = bpy.ops.scantalk.animate_from_audio.get_rna_type().properties
    public = {"audio_path", "checkpoint_path", "style", "output", "align", "align_empty", "vertex_group", "strength",
              "proxy_vertices", "smoothing", "offset", "blend_frames", "frame_start", "add_sound_strip", "sound_strip"}
    assert public <= {pr.identifier for pr in props}
    assert set(addon_module("operators.request").PUBLIC_PROPERTIES) == public
    assert props["align"].default == "AUTO" and (props["strength"].hard_min, props["strength"].hard_max) == (0.0, 2.0)
    assert {e.identifier for e in props["style"].enum_items} == {"VOCASET", "MULTIFACE", "BIWI"}
    assert {e.identifier for e in props["output"].enum_items} == {"COMPACT_KEYS", "SHAPE_KEYS", "MESH_CACHE", "RIG"}
    assert {e.identifier for e in props["align"].enum_items} == {"AUTO", "NONE", "BLENDER", "EMPTY"}
    # poll messages (the sidebar variant also looks at the object's audio and the checkpoint)
    sc = fresh_scene()
    req = addon_module("operators.request")
    activate(None)
    assert "No active object" in req.disabled_reason(bpy.context)
    ob = flame(p)
    reason = req.disabled_reason(bpy.context)
    assert reason.startswith("No audio chosen"), reason
    ob.scantalk.audio_path = p["audio"]
    reason = req.disabled_reason(bpy.context)
    assert reason.startswith("No checkpoint configured"), reason
    prefs = bpy.context.preferences.addons[ADDON].preferences
    prefs.checkpoint_path = p["checkpoint"]
    assert req.disabled_reason(bpy.context) is None

    # The sidebar's draw(), with a recording layout: idle, running, after a run, broken cache.
    drawn = {"idle": draw_panel()}
    assert ("operator", "scantalk.animate_from_audio") in drawn["idle"]
    assert ("prop", "audio_path") in drawn["idle"] and ("prop", "output") in drawn["idle"]
    assert ob.scantalk.align == "AUTO" and ("operator", "scantalk.show_alignment") in drawn["idle"]
    assert {("prop", "vertex_group"), ("prop", "strength"), ("prop", "proxy_vertices"), ("prop", "smoothing"),
            ("prop", "offset"), ("prop", "blend_frames")} <= set(drawn["idle"])
    assert (props["proxy_vertices"].default, props["proxy_vertices"].hard_min) == (30000, 0)
    assert ob.scantalk.proxy_vertices == 30000  # scantalk_addon.mesh.proxy.AUTO_THRESHOLD, the CLI's --proxy auto
    assert ("prop", "align_empty") not in drawn["idle"]
    ob.scantalk.align = "EMPTY"
    assert ("prop", "align_empty") in draw_panel()
    assert req.disabled_reason(bpy.context).startswith("Alignment 'Empty' needs an Empty")
    ob.scantalk.align, ob.scantalk.vertex_group = "AUTO", "Nope"
    assert "has no vertex group 'Nope'" in req.disabled_reason(bpy.context)
    ob.scantalk.vertex_group = ""
    _lip_line_button(ob)
    req.set_busy(ob.name)
    st = bpy.context.window_manager.scantalk_job
    st.running, st.stage, st.progress, st.object_name = True, "network", 0.42, ob.name
    drawn["running"] = draw_panel()
    assert ("progress", "Running network: 42%") in drawn["running"], drawn["running"]
    assert ("operator", "scantalk.cancel") in drawn["running"]
    req.set_busy(None)
    st.running = False
    s = ob.scantalk
    s.last_frames, s.last_fps, s.last_seconds, s.result_output = 115, 30, 3.83, "SHAPE_KEYS"
    drawn["summary"] = draw_panel()
    assert ("label", "115 frames, 3.83 s at 30 fps") in drawn["summary"], drawn["summary"]
    assert ("operator", "scantalk.clear") in drawn["summary"]
    activate(None)
    drawn["no_object"] = draw_panel()
    assert ("label", "Select a mesh object") in drawn["no_object"]
    activate(ob)
    s.last_frames, s.result_output = 0, ""
    prefs.checkpoint_path = ""
    # Unregistered, but left in the preferences: default_set=True would make Blender delete the extension's
    # wheels (torch's 17,000 files) and the enable below extract them again, Blender's own wheel sync that
    # took 20-90 s of this scenario and protects nothing of ScanTalk's (the install fixture extracts them).
    addon_utils.disable(ADDON, default_set=False)
    try:
        bpy.ops.scantalk.animate_from_audio.get_rna_type()
        raise AssertionError("operator still registered after disabling")
    except KeyError:
        pass
    enable_addon()
    return {"module": mod.__name__, "ops": ops, "torch_loaded": "torch" in sys.modules, "scene": sc.name}


def s_oracle(p: dict) -> dict:
    """The FLAME case through the operator; the evaluated mesh against the oracle."""
    fps, output, fs = p["fps"], p["output"], p.get("frame_start")
    sc = fresh_scene(fps)
    if output == "MESH_CACHE" and p.get("save_blend"):
        os.makedirs(os.path.dirname(p["save_blend"]), exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=p["save_blend"])
    ob = flame(p)
    oracle = np.load(p["expected"])
    T = oracle.shape[0]
    before_fps = (sc.render.fps, sc.render.fps_base)
    t0 = time.perf_counter()
    animate(p, output=output, frame_start=fs)
    t_click = time.perf_counter() - t0
    start = sc.frame_start if fs is None else fs
    assert (sc.render.fps, sc.render.fps_base) == before_fps, "the scene frame rate changed"
    step = fps / MODEL_FPS
    last = start + (T - 1) * step
    assert sc.frame_end == int(np.ceil(last - 1e-6)), (sc.frame_end, last)
    frames = sorted({start, start + 1, start + 2, int(start + 30 * step), int(start + 57 * step), int(np.floor(last)),
                     int(np.ceil(last - 1e-6)), start + int(40 * step) + 0.5})
    rows = compare(ob, oracle, frames, start, fps)
    s = ob.scantalk
    info = {"frames": frames, "rows": rows, "t_click": t_click, "engine_s": s.last_engine_s,
            "write_s": s.last_write_s, "worker_s": s.last_worker_s, "total_s": s.last_total_s, "torch_loaded": "torch" in sys.modules}
    assert s.result_output == output and s.last_frames == T and s.last_fps == 30
    if output == "SHAPE_KEYS":
        key = ob.data.shape_keys
        ours = [kb for kb in key.key_blocks if kb.name.startswith("ScanTalk_")]
        assert len(ours) == T and ours[0].name == "ScanTalk_0000" and ours[-1].name == f"ScanTalk_{T - 1:04d}"
        assert all(kb.relative_key == key.reference_key for kb in ours)
        assert key.reference_key.name == "Basis"
        fcs = action_fcurves(key)
        assert len(fcs) == T
        info["key_names"] = [ours[0].name, ours[-1].name]
    else:
        mod = ob.modifiers[0]
        assert mod.name == "ScanTalk" and mod.type == "MESH_CACHE"
        assert (mod.cache_format, mod.time_mode, mod.play_mode, mod.interpolation) == ("PC2", "FRAME", "SCENE", "LINEAR")
        assert abs(mod.frame_scale - MODEL_FPS / fps) < 1e-6 and abs(mod.frame_start - start * MODEL_FPS / fps) < 1e-5
        # The note's rule, verified: sample index = frame_scale * scene_frame - frame_start
        info["mod"] = {"frame_start": mod.frame_start, "frame_scale": mod.frame_scale, "filepath": mod.filepath}
        if p.get("save_blend"):
            assert mod.filepath == "//scantalk/Face.pc2", mod.filepath
            assert Path(p["save_blend"]).parent.joinpath("scantalk", "Face.pc2").is_file()
        assert ob.data.shape_keys is None
    sound = [st for st in strips(sc) if st.type == "SOUND"]
    if bpy.app.build_options.audaspace:
        assert len(sound) == 1 and sound[0].frame_final_start == start and sound[0].get("scantalk_owned") == "Face"
        assert sound[0].channel == 1
        info["strip"] = [sound[0].name, sound[0].channel, sound[0].frame_final_start, sound[0].frame_final_end]
    else:
        assert sound == []
        info["strip"] = None
    assert "torch" not in sys.modules, "torch was imported into Blender's process"
    no_job_left()
    return info


def _artist_setup(p: dict):
    """A face the artist has already worked on: a shape key with its own animation, a modifier."""
    ob = flame(p)
    ob.shape_key_add(name="Basis", from_mix=False)
    smile = ob.shape_key_add(name="Smile", from_mix=False)
    co = np.empty(len(smile.data) * 3, np.float32)
    smile.data.foreach_get("co", co)
    smile.data.foreach_set("co", co + 0.001)
    key = ob.data.shape_keys
    smile.value = 0.0
    smile.keyframe_insert("value", frame=1)
    smile.keyframe_insert("value", frame=20)
    artist_action = key.animation_data.action.name
    mod = ob.modifiers.new("ArtistSmooth", "SMOOTH")
    mod.factor = 0.0  # keeps positions, so the oracle still applies after it
    return ob, artist_action


def s_rerun_and_clear(p: dict) -> dict:
    sc = fresh_scene(30)
    ob, artist_action = _artist_setup(p)
    initial = snapshot(ob)
    n_strips0 = len(strips(sc))

    animate(p, audio_path=p["short_audio"], output="SHAPE_KEYS")
    key = ob.data.shape_keys
    names = [kb.name for kb in key.key_blocks]
    ours = [n for n in names if n.startswith("ScanTalk_")]
    assert names[:2] == ["Basis", "Smile"] and len(ours) >= 1
    fcs = action_fcurves(key)
    assert key.animation_data.action.name == artist_action, "the artist's action was replaced"
    assert 'key_blocks["Smile"].value' in fcs and fcs['key_blocks["Smile"].value'] == initial["key_fcurves"]['key_blocks["Smile"].value']
    assert sum(1 for k in fcs if k.startswith('key_blocks["ScanTalk_')) == len(ours)
    assert [m.name for m in ob.modifiers] == ["ArtistSmooth"]
    after_sk = snapshot(ob)
    assert [k for k in after_sk["keys"] if not k[0].startswith("ScanTalk_")] == initial["keys"]

    # Re-run as Mesh Cache: the shape keys and their curves go, the artist's stay.
    animate(p, audio_path=p["short_audio"], output="MESH_CACHE")
    snap = snapshot(ob)
    assert [k[0] for k in snap["keys"]] == ["Basis", "Smile"], snap["keys"]
    assert snap["key_fcurves"] == initial["key_fcurves"]
    assert snap["modifiers"] == [("ScanTalk", "MESH_CACHE"), ("ArtistSmooth", "SMOOTH")]
    n_sound_1 = len([s for s in strips(sc) if s.type == "SOUND"])

    # Again: still exactly one modifier and one strip.
    animate(p, audio_path=p["short_audio"], output="MESH_CACHE")
    snap2 = snapshot(ob)
    assert snap2["modifiers"] == snap["modifiers"]
    assert len([s for s in strips(sc) if s.type == "SOUND"]) == n_sound_1 == (1 if bpy.app.build_options.audaspace else 0)

    # Clear restores the artist's object (frame_end stays extended: it is never shortened).
    bpy.ops.scantalk.clear()
    cleared = snapshot(ob)
    for k in ("keys", "key_fcurves", "modifiers", "verts", "objects", "actions"):
        assert cleared[k] == initial[k], (k, cleared[k], initial[k])
    assert len(strips(sc)) == n_strips0 and cleared["sounds"] == initial["sounds"]
    rest = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", rest)
    assert np.abs(evaluated(ob, 5) - rest.reshape(-1, 3)).max() < 1e-6
    expect_refusal(lambda: bpy.ops.scantalk.clear(), "has no ScanTalk result")

    # Clear on a plain object that got a Basis from ScanTalk removes that Basis too.
    plain = flame(p, "Plain")
    animate(p, audio_path=p["short_audio"], output="SHAPE_KEYS")
    assert plain.data.shape_keys is not None
    bpy.ops.scantalk.clear()
    assert plain.data.shape_keys is None and plain.animation_data is None
    assert not [a for a in bpy.data.actions if a.name.startswith("ScanTalk_")]
    no_job_left()
    return {"keys_after_sk": len(ours), "modifiers": snap["modifiers"]}


def s_bad_inputs(p: dict) -> dict:
    sc = fresh_scene(30)
    msgs = {}
    ob = flame(p)
    empty = bpy.data.objects.new("Empty", None)
    sc.collection.objects.link(empty)
    loose = make_mesh_object("Loose", np.random.default_rng(0).normal(size=(20, 3)), np.zeros((0, 3), np.int64))
    base = snapshot(ob)

    def refused(name, fragment, fn, target=None):
        before = snapshot(target)
        msgs[name] = expect_refusal(fn, fragment)
        after = snapshot(target)
        assert after == before, (name, before, after)
        no_job_left()

    activate(None)
    refused("no_active_object", "No active object", lambda: animate(p))
    activate(empty)
    refused("non_mesh", "not a mesh", lambda: animate(p))
    activate(loose)
    refused("no_faces", "has no faces", lambda: animate(p), loose)
    activate(ob)
    refused("missing_audio", "audio file not found", lambda: animate(p, audio_path=p["tmp"] + "/nope.wav"), ob)
    refused("no_audio", "no audio chosen", lambda: animate(p, audio_path=""), ob)
    bad_wav = Path(p["tmp"]) / "not_audio.wav"
    bad_wav.write_bytes(b"this is not a wav file at all" * 10)
    refused("unreadable_audio", "", lambda: animate(p, audio_path=str(bad_wav)), ob)
    refused("no_checkpoint", "Google Drive", lambda: animate(p, checkpoint_path=None), ob)
    refused("missing_checkpoint", "checkpoint not found", lambda: animate(p, checkpoint_path=p["tmp"] + "/none.pth.tar"), ob)
    bad_ckpt = Path(p["tmp"]) / "bad.pth.tar"
    bad_ckpt.write_bytes(b"\x80\x04garbage" * 100)
    refused("invalid_checkpoint", "checkpoint", lambda: animate(p, checkpoint_path=str(bad_ckpt)), ob)
    assert snapshot(ob) == base
    assert "AudioError" not in msgs["unreadable_audio"] and "Traceback" not in msgs["unreadable_audio"]

    # Vertex count changed after a Mesh Cache was written: detected and explained.
    animate(p, audio_path=p["short_audio"], output="MESH_CACHE")
    bpy.ops.scantalk.check()  # fine now
    results = addon_module("operators.results")
    assert results.cache_mismatch(ob) is None
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(ob.data)
    bm.verts.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.verts[i] for i in range(10)], context="VERTS")
    bm.to_mesh(ob.data)
    bm.free()
    ob.data.update()
    before = snapshot(ob)
    msgs["vertex_count_changed"] = expect_refusal(lambda: bpy.ops.scantalk.check(), "ScanTalk cache has 5023")
    assert results.cache_mismatch(ob).startswith("The mesh now has 5013 vertices")
    drawn = draw_panel()
    assert ("operator", "scantalk.check") in drawn and any(
        kind == "label" and text.startswith("The mesh now has 5013") for kind, text in drawn), drawn
    assert snapshot(ob) == before
    return {"messages": msgs, "job_dirs_left": job_dirs_left()}


def s_killed_and_cancelled(p: dict) -> dict:
    """Worker killed mid-run (blocking operator) and Cancel mid-run (the UI's cancel path)."""
    fresh_scene(30)
    jobs = addon_module("scantalk_addon.worker.jobs")
    ob = flame(p)
    before = snapshot(ob)
    seen = {}

    def killer():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            for job in jobs.active_jobs():
                if job.pid and job.stage not in ("starting",):
                    seen["dir"], seen["stage"] = str(job.dir), job.stage
                    os.kill(job.pid, signal.SIGKILL)
                    return
            time.sleep(0.01)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    msg = expect_refusal(lambda: animate(p), "stopped unexpectedly")
    th.join(5)
    assert "SIGKILL" in msg, msg
    assert snapshot(ob) == before
    assert not Path(seen["dir"]).exists(), "the killed job's temp files were left behind"
    no_job_left()

    # Cancel through the operator's machinery, as the sidebar's Cancel button / Esc do it.
    animate_mod = addon_module("operators.animate")
    request = addon_module("operators.request")
    reports = []
    req = request.gather(bpy.context, {"audio_path": p["audio"], "checkpoint_path": p["checkpoint"],
                                       "output": "COMPACT_KEYS"})  # the network's own motion, no keys made
    run = animate_mod.Run(req, lambda kind, text: reports.append((sorted(kind), text)))
    assert run.job.job["proxy_vertices"] == 30000  # the object's setting reaches the worker's job
    off = request.gather(bpy.context, {"audio_path": p["audio"], "checkpoint_path": p["checkpoint"], "proxy_vertices": 0})
    assert off.proxy_vertices == 0
    run.start(bpy.context)
    assert not bpy.ops.scantalk.animate_from_audio.poll(), "a second job could start"
    state = bpy.context.window_manager.scantalk_job
    deadline = time.monotonic() + 120
    status = None
    while state.stage in ("starting", "") and time.monotonic() < deadline:
        assert run.tick(bpy.context) is None
        time.sleep(0.02)
    stage_at_cancel = state.stage
    assert state.running and 0.0 <= state.progress <= 1.0
    bpy.ops.scantalk.cancel()
    t0 = time.monotonic()
    while status is None and time.monotonic() < deadline:
        status = run.tick(bpy.context)
        time.sleep(0.02)
    t_cancel = time.monotonic() - t0
    assert status == {"CANCELLED"}, status
    assert any(kind == ["WARNING"] and "cancelled" in text for kind, text in reports), reports
    assert not run.job.dir.exists()
    assert snapshot(ob) == before
    assert not state.running and bpy.ops.scantalk.animate_from_audio.poll()
    no_job_left()

    # Esc through the operator's own modal(): the bpy module has no event loop (INVOKE runs
    # execute()), so drive modal() with stand-in events, as Blender would on each timer tick.
    from types import SimpleNamespace

    op_cls = animate_mod.SCANTALK_OT_animate_from_audio
    reports2 = []
    run2 = animate_mod.Run(request.gather(bpy.context, {"audio_path": p["audio"], "checkpoint_path": p["checkpoint"],
                                                        "output": "COMPACT_KEYS"}),
                           lambda kind, text: reports2.append((sorted(kind), text)))
    run2.start(bpy.context)
    fake = SimpleNamespace(_run=run2, _timer=None, run_kind=op_cls.run_kind)  # the operator instance modal() runs on
    fake._end = lambda ctx: op_cls._end(fake, ctx)
    timer, esc = SimpleNamespace(type="TIMER", value="NOTHING"), SimpleNamespace(type="ESC", value="PRESS")
    mouse = SimpleNamespace(type="MOUSEMOVE", value="NOTHING")
    assert op_cls.modal(fake, bpy.context, mouse) == {"PASS_THROUGH"}
    assert op_cls.modal(fake, bpy.context, timer) == {"RUNNING_MODAL"}
    assert op_cls.modal(fake, bpy.context, esc) == {"RUNNING_MODAL"}
    assert state.cancel_requested
    status2 = {"RUNNING_MODAL"}
    deadline = time.monotonic() + 60
    while status2 == {"RUNNING_MODAL"} and time.monotonic() < deadline:
        time.sleep(0.1)
        status2 = op_cls.modal(fake, bpy.context, timer)
    assert status2 == {"CANCELLED"} and fake._run is None, status2
    assert any("cancelled" in text for _k, text in reports2), reports2
    assert snapshot(ob) == before and not run2.job.dir.exists()
    no_job_left()
    return {"kill_msg": msg, "killed_at": seen["stage"], "cancel_stage": stage_at_cancel,
            "cancel_s": t_cancel, "reports": reports, "esc_reports": reports2}


def s_make_batch_blend(p: dict) -> dict:
    fresh_scene(24)
    flame(p, "FaceA")
    flame(p, "FaceB")
    bpy.ops.wm.save_as_mainfile(filepath=p["blend"])
    return {"saved": p["blend"]}


def s_check_batch_blend(p: dict) -> dict:
    bpy.ops.wm.open_mainfile(filepath=p["blend"])
    enable_addon()
    out = {}
    for name, output in (("FaceA", "MESH_CACHE"), ("FaceB", "SHAPE_KEYS")):
        ob = bpy.data.objects[name]
        assert ob.scantalk.result_output == output, (name, ob.scantalk.result_output)
        if output == "MESH_CACHE":
            mod = ob.modifiers["ScanTalk"]
            assert mod.filepath == f"//scantalk/{name}.pc2"
            assert Path(bpy.path.abspath(mod.filepath)).is_file()
        else:
            assert ob.data.shape_keys.key_blocks[1].name == "ScanTalk_0000"
        rest = np.empty(len(ob.data.vertices) * 3, np.float32)
        ob.data.vertices.foreach_get("co", rest)
        moved = float(np.abs(evaluated(ob, 8) - rest.reshape(-1, 3)).max())
        assert moved > 1e-4, f"{name} does not move at frame 8"
        out[name] = {"output": output, "moved": moved, "frames": ob.scantalk.last_frames}
    assert bpy.context.scene.render.fps == 24
    return out


# ----------------------------------------------------------------------------- issue 6: region, alignment


def _rx90() -> np.ndarray:
    """Network (Y up, +Z forward) -> Blender (Z up, -Y forward): (x, y, z) -> (x, -z, y)."""
    return np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def _shell_box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    v = lo + corners * (hi - lo)
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    return v, np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], np.int64)


def _character(p: dict, name: str = "Character") -> tuple[bpy.types.Object, np.ndarray, np.ndarray]:
    """A FLAME head 1.6 m up on a body, with hair cards and a hat as separate shells, in centimetres,
    Z up, facing -Y (Blender's front view). Vertex group "Head": the FLAME vertices, weights falling
    to 0.25 at the bottom of the neck. Returns the object, the head's weights (V,) and the FLAME
    vertices in the network's space."""
    fv, ft = read_ply(p["flame_ply"])
    head = (fv.astype(np.float64) @ _rx90().T + [0.0, 0.0, 1.6]) * 100.0
    parts_v, parts_t, n = [head], [ft], len(head)
    body_v, body_t = _shell_box([-20, -12, 0], [20, 12, 150])  # the body, below the neck
    cards = []
    for x in (-6.0, 0.0, 6.0):  # hair cards behind the head
        cards.append(np.array([[x - 3, 8, 175], [x + 3, 8, 175], [x + 3, 9, 150], [x - 3, 9, 150]], float))
    hat_v, hat_t = _shell_box([-11, -11, 178], [11, 11, 190])  # a hat above the crown
    for v, t in [(body_v, body_t)] + [(c, np.array([[0, 1, 2], [0, 2, 3]])) for c in cards] + [(hat_v, hat_t)]:
        parts_v.append(v)
        parts_t.append(t + n)
        n += len(v)
    verts, tris = np.concatenate(parts_v).astype(np.float32), np.concatenate(parts_t)
    ob = make_mesh_object(name, verts, tris)
    y = fv[:, 1].astype(np.float64)
    weights = np.zeros(len(verts))
    weights[: len(fv)] = np.clip((y - y.min()) / 0.06, 0.25, 1.0)
    vg = ob.vertex_groups.new(name="Head")
    for w in np.unique(weights[: len(fv)]):
        vg.add(np.flatnonzero(weights == w).tolist(), float(w), "REPLACE")
    activate(ob)
    return ob, weights, fv


def _rest(ob) -> np.ndarray:
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    key = ob.data.shape_keys
    (key.reference_key.data if key is not None else ob.data.vertices).foreach_get("co", co)
    return co.reshape(-1, 3)


def _still_and_moving(ob, weights, frames) -> float:
    """Every vertex outside the group is bit-identical to rest at every frame; returns the largest motion inside."""
    rest = _rest(ob)
    outside = weights == 0
    moved = 0.0
    for f in frames:
        ev = evaluated(ob, f)
        assert np.array_equal(ev[outside], rest[outside]), f"vertices outside the group moved at frame {f}"
        moved = max(moved, float(np.abs(ev[~outside] - rest[~outside]).max()))
    return moved


def s_character(p: dict) -> dict:
    """The head of a full character: vertex group, EMPTY alignment (against the oracle), AUTO, Show Alignment."""
    sc = fresh_scene(30)
    info = {"not_a_head": _not_a_head(p)}
    ob, weights, fv = _character(p)
    ob.location, ob.rotation_euler, ob.scale = (1.0, 2.0, 0.0), (0.0, 0.0, np.radians(30)), (0.5, 0.5, 0.5)
    # The training space placed by hand: parented to the character, 1.6 m up, rotated X +90 deg (its
    # Y = the character's Z up, its +Z = the character's -Y forward), scale 100 (the mesh is in cm).
    em = bpy.data.objects.new("TrainingSpace", None)
    sc.collection.objects.link(em)
    em.parent = ob
    em.location, em.rotation_euler, em.scale = (0.0, 0.0, 160.0), (np.radians(90), 0.0, 0.0), (100.0, 100.0, 100.0)
    bpy.context.view_layer.update()

    # Refusals first: nothing may be written.
    before = snapshot(ob)
    info["no_empty"] = expect_refusal(lambda: animate(p, align="EMPTY", align_empty=""), "needs an Empty")
    em.scale = (100.0, 50.0, 100.0)
    info["uneven"] = expect_refusal(lambda: animate(p, align="EMPTY", align_empty=em.name), "scaled unevenly")
    em.scale = (100.0, 100.0, 100.0)
    info["bad_group"] = expect_refusal(lambda: animate(p, align="EMPTY", align_empty=em.name, vertex_group="Nope"),
                                       "has no vertex group 'Nope'")
    assert snapshot(ob) == before
    no_job_left()

    # EMPTY + vertex group, full oracle speech: the head moves like the oracle (scaled by the weights),
    # everything else stays bit-identical.
    animate(p, align="EMPTY", align_empty=em.name, vertex_group="Head", output="SHAPE_KEYS")
    oracle = np.load(p["expected"]).astype(np.float64)
    rest = _rest(ob).astype(np.float64)
    worst = 0.0
    for m in (0, 1, 30, 57, oracle.shape[0] - 1):
        expected = rest.copy()
        expected[: len(fv)] += weights[: len(fv), None] * 100.0 * ((oracle[m] - fv) @ _rx90().T)
        worst = max(worst, float(np.abs(evaluated(ob, 1 + m).astype(np.float64) - expected).max()))
    info["empty_vs_oracle_cm"] = worst
    info["empty_moved_cm"] = _still_and_moving(ob, weights, (1, 5, 30, 57))
    assert ob.scantalk.last_alignment == "", "only Auto records a fit"

    # AUTO on the group only, as the fit the engine computes for the group (numpy, in Blender's process).
    alignment = addon_module("scantalk_addon.align.alignment")
    verts, tris = addon_module("operators.request").mesh_arrays(ob)
    fit = alignment.fit_head(verts, tris, weights.astype(np.float32))
    animate(p, audio_path=p["short_audio"], align="AUTO", vertex_group="Head", output="MESH_CACHE")
    recorded = json.loads(ob.scantalk.last_alignment)
    np.testing.assert_allclose(np.array(recorded["matrix"]), fit.transform.matrix, rtol=0, atol=1e-9)
    info["auto_confidence"] = recorded["confidence"]
    info["auto_moved_cm"] = _still_and_moving(ob, weights, (1, 3, 8))
    auto_frames = [evaluated(ob, f) for f in (2, 6)]

    # Show Alignment: an Empty where AUTO put the training space; a second click updates it, not a new one.
    n_objects = len(bpy.data.objects)
    ob.scantalk.vertex_group = "Head"  # Show Alignment fits what the panel's settings say
    assert bpy.ops.scantalk.show_alignment() == {"FINISHED"}
    shown = bpy.data.objects[ob.scantalk.alignment_empty]
    assert shown.type == "EMPTY" and len(bpy.data.objects) == n_objects + 1
    placement = addon_module("scantalk_addon.align.placement")
    back = placement.from_empty(np.array(shown.matrix_world), np.array(ob.matrix_world))
    np.testing.assert_allclose(back.matrix, fit.transform.matrix, rtol=0, atol=1e-4 * fit.transform.scale)
    old = np.array(shown.matrix_world.translation)
    ob.location = (3.0, 0.0, 0.0)  # moved by (2, -2, 0)
    bpy.context.view_layer.update()
    assert bpy.ops.scantalk.show_alignment() == {"FINISHED"}
    assert bpy.data.objects[ob.scantalk.alignment_empty] == shown and len(bpy.data.objects) == n_objects + 1
    np.testing.assert_allclose(np.array(shown.matrix_world.translation) - old, [2.0, -2.0, 0.0], atol=1e-4)
    # ... and switching to EMPTY with it gives AUTO's result.
    animate(p, audio_path=p["short_audio"], align="EMPTY", align_empty=shown.name, vertex_group="Head",
            output="MESH_CACHE")
    info["show_vs_auto_cm"] = max(float(np.abs(evaluated(ob, f) - a).max()) for f, a in zip((2, 6), auto_frames))
    assert "torch" not in sys.modules, "torch was imported into Blender's process"
    no_job_left()
    return info


def s_auto_on_moved_flame(p: dict) -> dict:
    """AUTO on the whole of a moved FLAME against the oracle (the engine's fit, reached through Blender)."""
    fresh_scene(30)
    info = _auto_on_moved_flame(p)
    assert "torch" not in sys.modules, "torch was imported into Blender's process"
    no_job_left()
    return info


def _auto_on_moved_flame(p: dict) -> dict:
    """FLAME in millimetres, Z up, turned 35 degrees and far from the origin, under AUTO: distances (mm)
    of the vertices from the oracle moved the same way, mean and max over the vertices, worst checked frame."""
    fv, ft = read_ply(p["flame_ply"])
    c, s_ = np.cos(np.radians(35)), np.sin(np.radians(35))
    turn = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1.0]]) @ _rx90()
    offset = np.array([400.0, -900.0, 1600.0])

    def place(x):  # network space -> this mesh's millimetres
        return 1000.0 * np.asarray(x, np.float64) @ turn.T + offset

    ob = make_mesh_object("MovedFace", place(fv), ft)
    activate(ob)
    animate(p, align="AUTO", output="SHAPE_KEYS")
    oracle = np.load(p["expected"])
    dist = [np.linalg.norm(evaluated(ob, 1 + m).astype(np.float64) - place(oracle[m]), axis=1)
            for m in (0, 30, 57, oracle.shape[0] - 1)]
    return {"mean": max(float(d.mean()) for d in dist), "max": max(float(d.max()) for d in dist),
            "confidence": json.loads(ob.scantalk.last_alignment)["confidence"]}


def _not_a_head(p: dict) -> dict:
    """A head-sized UV sphere under AUTO: refused by Animate and Show Alignment, nothing changed."""
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.1, segments=32, ring_count=16)
    ob = bpy.context.active_object
    activate(ob)
    reason = addon_module("operators.request").disabled_reason(bpy.context, settings_too=False)
    assert reason is None, (reason, ob.mode, bpy.context.mode)
    ob.shape_key_add(name="Basis", from_mix=False)
    ob.shape_key_add(name="Bulge", from_mix=False).value = 0.3
    ob.modifiers.new("ArtistSmooth", "SMOOTH")
    before = snapshot(ob)
    msgs = {"animate": expect_refusal(lambda: animate(p, audio_path=p["short_audio"], align="AUTO"), "head"),
            "show": expect_refusal(lambda: bpy.ops.scantalk.show_alignment(), "head")}
    assert snapshot(ob) == before  # also: no new object (no Empty), the scene's frame range as it was
    no_job_left()
    return msgs


def s_check_checkpoint(p: dict) -> dict:
    """The preferences' Check button: the engine's inspect-checkpoint report from a child process;
    a hostile file is refused there and its code never runs; torch never loads into Blender."""
    prefs = bpy.context.preferences.addons[ADDON].preferences
    log: list = []

    class _Drawn:  # the preferences with a recording layout
        layout = FakeLayout(log)

        def __getattr__(self, name):
            return getattr(prefs, name)

    type(prefs).draw(_Drawn(), bpy.context)
    assert ("operator", "scantalk.check_checkpoint") in log, log
    prefs.checkpoint_path = ""
    disabled = not bpy.ops.scantalk.check_checkpoint.poll()
    out = {"disabled_without_checkpoint": disabled}
    prefs.checkpoint_path = p["checkpoint"]
    out["ok"] = sorted(bpy.ops.scantalk.check_checkpoint())
    msgs = {}
    prefs.checkpoint_path = p["hostile"]
    msgs["hostile"] = expect_refusal(lambda: bpy.ops.scantalk.check_checkpoint(), "refused to load")
    prefs.checkpoint_path = p["no_weights"]
    msgs["no_weights"] = expect_refusal(lambda: bpy.ops.scantalk.check_checkpoint(), "no weights found")
    prefs.checkpoint_path = ""
    assert "torch" not in sys.modules, "torch was imported into Blender's process"
    return {**out, "messages": msgs, "marker_exists": Path(p["marker"]).exists()}


def s_warm_worker(p: dict) -> dict:
    """Two clicks on one mesh run on one warm worker; disabling the add-on stops it."""
    fresh_scene(30)
    jobs = addon_module("scantalk_addon.worker.jobs")
    warm = addon_module("operators.warm")
    prefs = bpy.context.preferences.addons[ADDON].preferences
    assert prefs.keep_engine_loaded == 10.0, prefs.keep_engine_loaded  # the default: 10 minutes
    ob = flame(p)
    clicks = []
    for _ in range(2):
        t0 = time.perf_counter()
        animate(p, audio_path=p["short_audio"])
        w = jobs.current_warm()
        assert w is not None, "no warm worker after a click"
        clicks.append({"pid": w.pid, "s": round(time.perf_counter() - t0, 3),
                       "timings": json.loads(ob.scantalk.last_timings)})
        no_job_left()
    assert ob.scantalk.result_output == "SHAPE_KEYS" and ob.data.shape_keys is not None
    assert bpy.app.timers.is_registered(warm._tick)
    pid = clicks[0]["pid"]
    assert Path(f"/proc/{pid}").exists()
    addon_utils.disable(ADDON, default_set=False)
    deadline = time.monotonic() + 10
    while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    gone = not Path(f"/proc/{pid}").exists()
    left = jobs.current_warm()
    timer_left = bpy.app.timers.is_registered(warm._tick)
    # Enabled again: the tab's draw() asks for a worker ahead of the first click (its timer does not
    # run in the bpy module: run its function as the timer would); the click then runs on it. That
    # worker is left running when this process ends with os._exit (no atexit): the test checks
    # that it notices its stdin closing.
    enable_addon()
    jobs = addon_module("scantalk_addon.worker.jobs")
    warm = addon_module("operators.warm")
    fresh_scene(30)
    ob = flame(p)
    prefs = bpy.context.preferences.addons[ADDON].preferences
    prefs.checkpoint_path = p["checkpoint"]
    draw_panel()
    assert bpy.app.timers.is_registered(warm.prewarm), "showing the tab did not ask for a warm worker"
    bpy.app.timers.unregister(warm.prewarm)
    warm.prewarm()
    pre = jobs.current_warm()
    assert pre is not None and pre.pid != pid
    animate(p, audio_path=p["short_audio"])
    assert jobs.current_warm().pid == pre.pid
    prewarmed = json.loads(ob.scantalk.last_timings)
    prefs.checkpoint_path = ""
    return {"clicks": clicks, "gone_after_disable": gone, "warm_left": left is not None,
            "timer_left": timer_left, "left_running": pre.pid, "prewarmed_timings": prewarmed}


SCENARIOS = {name[2:]: fn for name, fn in globals().items() if name.startswith("s_")}
