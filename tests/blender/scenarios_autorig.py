"""Issue 25 in Blender: Make ARKit Keys, and Output Character's Shape Keys on a raw scan that has none.

The head is the oracle's decimated FLAME (2,533 vertices, small enough for a suite), written as an OBJ in
millimetres, moved off the origin, and brought in with Blender's own OBJ importer: a raw scan, no keys.
Each scenario runs in its own bpy process.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import SimpleNamespace

import bpy  # noqa: I001
import numpy as np

from scenarios import (ADDON, action_fcurves, activate, addon_module, draw_panel, evaluated, expect_refusal,
                       fresh_scene, job_dirs_left, make_mesh_object, no_job_left, read_ply, snapshot)

LIVE_TRACK, RIG_TRACK = "ScanTalk Liveliness", "ScanTalk"


def _raw_scan(p: dict, name: str = "scan", raw: bool = True) -> bpy.types.Object:
    """The decimated FLAME as an OBJ in millimetres, 30 cm off the origin (`raw`; else in metres, in place),
    imported with wm.obj_import (which turns its Y up into Blender's Z up)."""
    v, t = read_ply(p["mesh"])
    mm = v.astype(np.float64) * 1000.0 + np.array([300.0, -50.0, 120.0]) if raw else v.astype(np.float64)
    path = Path(p["tmp"]) / f"{name}.obj"
    with open(path, "w", encoding="ascii") as fh:
        fh.write("".join(f"v {x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in mm))
        fh.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in t))
    before = set(bpy.data.objects)
    assert bpy.ops.wm.obj_import(filepath=str(path)) == {"FINISHED"}
    (ob,) = set(bpy.data.objects) - before
    activate(ob)
    return ob


def _strip_curves(id_data, track_name: str) -> dict[str, np.ndarray]:
    """{data path: (N, 2) keyframes} of the one strip of the track named `track_name` on `id_data`."""
    ad = id_data.animation_data
    (track,) = [t for t in ad.nla_tracks if t.name == track_name]
    act = track.strips[0].action
    if hasattr(act, "layers") and len(act.layers):
        coll = [fc for layer in act.layers for st in layer.strips for bag in st.channelbags for fc in bag.fcurves]
    else:
        coll = act.fcurves
    out = {}
    for fc in coll:
        co = np.empty(len(fc.keyframe_points) * 2, np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[fc.data_path] = co.reshape(-1, 2)
    return out


def _key_name(path: str) -> str:
    return path.split('"')[1]


def _box() -> bpy.types.Object:
    """A closed box: no head for the head fit."""
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32) * 0.1
    t = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                  [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return make_mesh_object("Box", v, t)


def s_autorig_one_click(p: dict) -> dict:
    """A raw scan, no keys, every setting at its default (the output too: Character's Shape Keys): one Animate from
    Audio makes its ARKit keys, solves the motion onto them, and blinks and looks around on them, in one undo step.
    The same default on a mesh that is no head: refused with the head fit's reason, nothing changed."""
    sc = fresh_scene(30)
    sc.frame_end = 10
    prefs = bpy.context.preferences.addons[ADDON].preferences
    prefs.checkpoint_path = p["checkpoint"]
    op_default = bpy.ops.scantalk.animate_from_audio.get_rna_type().properties["output"].default
    box = _box()
    activate(box)
    box.scantalk.audio_path = p["audio"]
    before_box = snapshot(box)
    no_head = expect_refusal(lambda: bpy.ops.scantalk.animate_from_audio(), "head")
    box_unchanged = snapshot(box) == before_box and box.data.shape_keys is None
    no_job_left()
    ob = _raw_scan(p)
    assert ob.data.shape_keys is None
    rest = np.array([v.co for v in ob.data.vertices])
    s = ob.scantalk
    defaults = {"output": s.output, "default_output": prefs.default_output, "operator_output": op_default,
                "align": s.align, "blinks": s.blinks, "gaze": s.gaze, "style": s.style,
                "vertex_group": s.vertex_group}
    s.audio_path = p["audio"]
    log = draw_panel()
    offered = ("operator", "scantalk.make_arkit_keys") in [(k, n) for k, n in log]
    said_first = "No ARKit keys yet: Animate makes them first" in " ".join(n for k, n in log if k == "label")
    bpy.ops.ed.undo_push(message="before the click")  # the bpy module starts without an undo stack
    t0 = time.perf_counter()
    status = bpy.ops.scantalk.animate_from_audio("EXEC_DEFAULT", True)  # True: its undo step, as a click pushes
    click_s = time.perf_counter() - t0
    key = ob.data.shape_keys
    names = [kb.name for kb in key.key_blocks]
    made = json.loads(s.made_keys)
    solved = _strip_curves(key, RIG_TRACK)
    live = _strip_curves(key, LIVE_TRACK)
    blink = live['key_blocks["eyeBlinkLeft"].value']
    peak = float(blink[int(np.argmax(blink[:, 1])), 0])
    at_peak = evaluated(ob, peak)
    (live_track,) = [t for t in key.animation_data.nla_tracks if t.name == LIVE_TRACK]
    live_track.mute = True  # the same frame without the blinks and the gaze: what they add is theirs
    without = evaluated(ob, peak)
    live_track.mute = False
    lid_travel_mm = float(np.linalg.norm(at_peak - without, axis=1).max())
    looks = {_key_name(k): float(np.abs(c[:, 1]).max()) for k, c in live.items() if "eyeLook" in k}
    jaw = solved['key_blocks["jawOpen"].value'][:, 1]
    after_panel = [(k, n) for k, n in draw_panel()]
    no_job_left()
    out = {"status": sorted(status), "defaults": defaults, "offered_before": offered, "said_first": said_first,
           "offered_after": ("operator", "scantalk.make_arkit_keys") in after_panel,
           "keys": names, "made": made, "result_output": s.result_output, "rig": json.loads(s.result_rig),
           "solved_keys": sorted(_key_name(k) for k in solved), "jaw_range": float(jaw.max() - jaw.min()),
           "blink_max": float(blink[:, 1].max()), "blink_keys": sorted(_key_name(k) for k in live if "Blink" in k),
           "looks": looks, "lid_travel_mm": lid_travel_mm, "click_s": click_s, "frames": s.last_frames,
           "timings": json.loads(s.last_timings or "{}"), "engine_s": s.last_engine_s,
           "worker_s": s.last_worker_s, "write_s": s.last_write_s, "n_vertices": len(rest),
           "frame_end": sc.frame_end, "no_head": no_head, "no_head_unchanged": box_unchanged}
    # One undo takes the whole click back: the keys, the solved and lively tracks, the result (memfile undo
    # reloads the data: look the object up again)
    name = ob.name
    bpy.ops.ed.undo()
    ob = bpy.data.objects[name]
    out["undone"] = {"keys": ob.data.shape_keys is not None, "result_output": ob.scantalk.result_output,
                     "made_keys": ob.scantalk.made_keys, "frame_end": bpy.context.scene.frame_end,
                     "more_to_undo": bpy.ops.ed.undo.poll()}
    return out


def _artist_keys(ob) -> None:
    """The artist's own things the operator must leave alone: a key with a driver, a keyed key, an action."""
    ob.shape_key_add(name="Basis", from_mix=False)
    for name in ("Fat", "Custom"):
        kb = ob.shape_key_add(name=name, from_mix=False)
        co = np.empty(len(kb.data) * 3, np.float32)
        kb.data.foreach_get("co", co)
        kb.data.foreach_set("co", co + np.float32(1.0))
    key = ob.data.shape_keys
    fat = key.key_blocks["Fat"]
    fat.value = 0.0
    fat.keyframe_insert("value", frame=1)
    fat.value = 0.7
    fat.keyframe_insert("value", frame=20)
    key.key_blocks["Custom"].driver_add("value").driver.expression = "0.25"


def _key_state(ob) -> dict:
    key = ob.data.shape_keys
    ad = key.animation_data if key is not None else None
    state = snapshot(ob)
    state["drivers"] = sorted(d.data_path for d in ad.drivers) if ad else []
    state["action"] = ad.action.name if ad and ad.action else None
    return state


def s_make_arkit_keys(p: dict) -> dict:
    """The operator: adds the keys beside the artist's, in one go; refuses names already there unless Replace;
    Esc and Cancel mid-way add nothing; a mesh that is no head and a group without a face are refused."""
    fresh_scene(30)
    out: dict = {}
    ob = _raw_scan(p)
    _artist_keys(ob)
    artist_before = {n: _co(ob, n) for n in ("Basis", "Fat", "Custom")}
    fat_curve = action_fcurves(ob.data.shape_keys)
    out["poll"] = bpy.ops.scantalk.make_arkit_keys.poll()
    t0 = time.perf_counter()
    assert bpy.ops.scantalk.make_arkit_keys() == {"FINISHED"}
    out["make_s"] = time.perf_counter() - t0
    key = ob.data.shape_keys
    out["keys"] = [kb.name for kb in key.key_blocks]
    out["artist_same"] = all(np.array_equal(_co(ob, n), c) for n, c in artist_before.items())
    out["artist_curves_same"] = action_fcurves(key) == fat_curve
    out["drivers"] = sorted(d.data_path for d in key.animation_data.drivers)
    out["values"] = {kb.name: kb.value for kb in key.key_blocks[3:]}
    out["relative"] = sorted({kb.relative_key.name for kb in key.key_blocks[3:]})
    jaw = _co(ob, "jawOpen") - _co(ob, "Basis")
    out["jaw_open_mm"] = float(np.linalg.norm(jaw, axis=1).max())
    out["made"] = json.loads(ob.scantalk.made_keys)

    # Again, without Replace: refused, nothing changed
    state = _key_state(ob)
    out["refused_again"] = expect_refusal(lambda: bpy.ops.scantalk.make_arkit_keys(), "already has shape keys")
    out["refused_unchanged"] = _key_state(ob) == state
    # With Replace: an edited key gets the made shape back; no duplicate names
    edited = _co(ob, "jawOpen") + np.float32(5.0)
    key.key_blocks["jawOpen"].data.foreach_set("co", edited.ravel())
    assert bpy.ops.scantalk.make_arkit_keys(replace=True) == {"FINISHED"}
    out["keys_after_replace"] = [kb.name for kb in key.key_blocks]
    out["replaced_jaw_err"] = float(np.abs((_co(ob, "jawOpen") - _co(ob, "Basis")) - jaw).max())
    out["artist_same_after_replace"] = all(np.array_equal(_co(ob, n), c) for n, c in artist_before.items())

    # Cancel mid-way through the operator's own modal() (stand-in events: the bpy module has no event loop)
    fresh = _raw_scan(p, "scan2")
    before = _key_state(fresh)
    autorig = addon_module("operators.autorig")
    op_cls = autorig.SCANTALK_OT_make_arkit_keys
    reports: list = []
    run = autorig.MakeKeysRun(bpy.context, False, lambda kind, text: reports.append((sorted(kind), text)))
    fake = SimpleNamespace(_run=run, _timer=None, run_kind=op_cls.run_kind)  # the operator instance modal() runs on
    fake._end = lambda ctx: op_cls._end(fake, ctx)
    timer, esc = SimpleNamespace(type="TIMER", value="NOTHING"), SimpleNamespace(type="ESC", value="PRESS")
    state = bpy.context.window_manager.scantalk_job
    deadline = time.monotonic() + 300
    while state.stage in ("starting", "", "shells") and time.monotonic() < deadline:
        assert op_cls.modal(fake, bpy.context, timer) == {"RUNNING_MODAL"}
        time.sleep(0.05)
    out["cancel_stage"] = state.stage
    out["busy_poll"] = bpy.ops.scantalk.animate_from_audio.poll()
    assert op_cls.modal(fake, bpy.context, esc) == {"RUNNING_MODAL"}
    status = {"RUNNING_MODAL"}
    t0 = time.monotonic()
    while status == {"RUNNING_MODAL"} and time.monotonic() < deadline:
        time.sleep(0.05)
        status = op_cls.modal(fake, bpy.context, timer)
    out["cancel_s"] = time.monotonic() - t0
    out["cancel_status"] = sorted(status)
    out["cancel_reports"] = reports
    out["cancel_unchanged"] = _key_state(fresh) == before and fresh.data.shape_keys is None
    out["cancel_dirs_left"] = job_dirs_left()
    no_job_left()

    # A mesh that is no head: the head fit's reason; no Basis added
    box = _box()
    activate(box)
    out["no_head"] = expect_refusal(lambda: bpy.ops.scantalk.make_arkit_keys(), "head")
    out["no_head_unchanged"] = box.data.shape_keys is None

    # A vertex group of the back of the skull only: it holds no face; refused, no key
    placed = _raw_scan(p, "placed", raw=False)  # in metres: the importer's Z up, facing -Y
    v, _t = read_ply(p["mesh"])  # the importer keeps the vertex order: pick the vertices in FLAME's own frame
    y, z = v[:, 1], v[:, 2]  # Y up, facing +Z: the back of the skull is high Y, low Z
    back = np.flatnonzero((y > np.quantile(y, 0.7)) & (z < np.quantile(z, 0.3)))
    assert len(placed.data.vertices) == len(v)
    placed.vertex_groups.new(name="Back").add([int(i) for i in back], 1.0, "REPLACE")
    placed.scantalk.vertex_group = "Back"
    before = _key_state(placed)
    out["no_face"] = expect_refusal(lambda: bpy.ops.scantalk.make_arkit_keys(), "region")
    out["no_face_unchanged"] = _key_state(placed) == before and placed.data.shape_keys is None
    no_job_left()
    return out


def s_make_arkit_keys_one_undo_step(p: dict) -> dict:
    """Make ARKit Keys is one undo step: one Undo leaves the artist's keys, their action and driver, and no new
    key or Basis; there is no second step to undo; one Redo brings every made key back."""
    fresh_scene(30)
    ob = _raw_scan(p)
    _artist_keys(ob)
    name = ob.name
    sc = bpy.context.scene
    sc.frame_set(sc.frame_current)  # the driver and the curve write their values, as they do after the undo
    before = dict(_key_state(ob), made_keys=ob.scantalk.made_keys)
    bpy.ops.ed.undo_push(message="before Make ARKit Keys")  # the bpy module starts without an undo stack
    assert bpy.ops.scantalk.make_arkit_keys("EXEC_DEFAULT", True) == {"FINISHED"}  # True: its undo step
    made = [kb.name for kb in ob.data.shape_keys.key_blocks]
    bpy.ops.ed.undo()
    ob = bpy.data.objects[name]  # memfile undo reloads the data: look the object up again
    sc = bpy.context.scene
    sc.frame_set(sc.frame_current)
    undone = dict(_key_state(ob), made_keys=ob.scantalk.made_keys)
    out = {"made": made, "undone_diff": {k: (before[k], undone[k]) for k in before if before[k] != undone[k]},
           "undone_keys": [kb.name for kb in ob.data.shape_keys.key_blocks],
           "more_to_undo": bpy.ops.ed.undo.poll()}
    bpy.ops.ed.redo()
    ob = bpy.data.objects[name]
    out["redone_keys"] = [kb.name for kb in ob.data.shape_keys.key_blocks]
    out["redone_made"] = json.loads(ob.scantalk.made_keys or "{}").get("keys")
    no_job_left()
    return out


def _co(ob, name: str) -> np.ndarray:
    kb = ob.data.shape_keys.key_blocks[name]
    co = np.empty(len(kb.data) * 3, np.float32)
    kb.data.foreach_get("co", co)
    return co.reshape(-1, 3)


def _raises(fn, fragment: str) -> str:
    """The message of the exception `fn()` raises (any kind: these call the add-on's functions directly)."""
    try:
        fn()
    except Exception as exc:  # noqa: BLE001
        assert fragment in str(exc), f"expected {fragment!r} in {exc!r}"
        return str(exc)
    raise AssertionError(f"expected a failure mentioning {fragment!r}, the call succeeded")


class _FailsAfter:
    """Made keys whose shapes run out after `n` keys (a write that fails part-way)."""

    def __init__(self, deltas: np.ndarray, n: int) -> None:
        self.deltas, self.n, self.shape = deltas, n, deltas.shape

    def __iter__(self):
        for i, d in enumerate(self.deltas):
            if i == self.n:
                raise RuntimeError("out of memory, as it might be, part-way through the keys")
            yield d


def s_made_keys_all_or_nothing(p: dict) -> dict:
    """A write of the made keys that fails part-way leaves the object as it was (new keys, replaced keys, the
    Basis); so does a Character's Shape Keys result that cannot be read after the keys were written."""
    fresh_scene(30)
    arkitkeys = addon_module("operators.arkitkeys")
    madekeys = addon_module("scantalk_addon.worker.madekeys")
    out: dict = {}
    ob = _raw_scan(p)
    n = len(ob.data.vertices)
    rng = np.random.default_rng(0)
    names = ["eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthClose"]
    deltas = rng.normal(scale=0.5, size=(len(names), n, 3)).astype(np.float32)
    # no keys at all: a failure after two keys leaves no key and no Basis
    keys = madekeys.MadeKeys(names, _FailsAfter(deltas, 2))
    out["fresh"] = _raises(lambda: arkitkeys.write_made_keys(ob, keys), "part-way")
    out["fresh_unchanged"] = ob.data.shape_keys is None
    # the artist's keys, one of a made name, with Replace: the failure restores it and removes the new ones
    _artist_keys(ob)
    taken = ob.shape_key_add(name="jawOpen", from_mix=False)
    co = np.empty(n * 3, np.float32)
    taken.data.foreach_get("co", co)
    taken.data.foreach_set("co", co + np.float32(2.0))
    taken.relative_key = ob.data.shape_keys.key_blocks["Fat"]
    before = _key_state(ob)
    keys = madekeys.MadeKeys(["jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "mouthClose"],
                             _FailsAfter(deltas, 3))
    out["replace"] = _raises(lambda: arkitkeys.write_made_keys(ob, keys, replace=True), "part-way")
    out["replace_unchanged"] = _key_state(ob) == before
    # the whole thing, then a solve result that cannot be read: the made keys are taken back
    plain = _raw_scan(p, "plain")
    autorig = addon_module("operators.autorig")
    request = addon_module("operators.request")
    jobs = addon_module("scantalk_addon.worker.jobs")
    made = SimpleNamespace(names=names, deltas=deltas, not_made={}, warnings=[], report={})
    madekeys.save_made_keys(Path(p["tmp"]) / "made.npz", made)
    done = jobs.Done(frames=3, vertices=n, fps=30, output=str(Path(p["tmp"]) / "missing.npz"),
                     made_keys={"file": str(Path(p["tmp"]) / "made.npz"), "keys": len(names)})
    pending = request.RigKeys([], np.zeros((0, n, 3), np.float32), None, False, [])
    before = _key_state(plain)
    out["solve_lost"] = _raises(lambda: autorig.apply_with_made_keys(plain, done, pending, 1, 30.0),
                                       "cannot read the worker's solve")
    out["solve_lost_unchanged"] = _key_state(plain) == before and plain.data.shape_keys is None
    return out


SCENARIOS = {"autorig_one_click": s_autorig_one_click, "make_arkit_keys": s_make_arkit_keys,
             "made_keys_all_or_nothing": s_made_keys_all_or_nothing,
             "make_arkit_keys_one_undo_step": s_make_arkit_keys_one_undo_step}
