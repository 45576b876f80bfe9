"""Scenarios for the Blender-line and interpreter plumbing (issue 10), run like scenarios.py:
the compatibility module on the running line, and the Engine Python preference (a foreign
interpreter runs the worker isolated; a wrong one is refused with a specific message, nothing changed)."""

from __future__ import annotations

import importlib
import os
import sys

import bpy  # noqa: I001
import numpy as np

from scenarios import (ADDON, FakeLayout, addon_module, animate, expect_refusal, flame, fresh_scene, job_dirs_left,
                       no_job_left, snapshot)


def _prefs():
    return bpy.context.preferences.addons[ADDON].preferences


def _preferences_labels() -> list[str]:
    """The texts of the labels the add-on's preferences draw() shows (recording layout)."""
    prefs = _prefs()
    log: list = []

    class Drawn:  # the preferences, with a recording layout
        layout = FakeLayout(log)

        def __getattr__(self, name):
            return getattr(prefs, name)

    type(prefs).draw(Drawn(), bpy.context)
    return [text for kind, text in log if kind == "label"]


def _record_popen():
    """Wrap the jobs module's Popen to record (argv, PYTHONPATH) of every worker started."""
    jobs = addon_module("scantalk_addon.worker.jobs")
    real = jobs.subprocess.Popen
    calls: list = []

    def spy(cmd, *a, **kw):
        calls.append((list(cmd), kw["env"]["PYTHONPATH"], "PYTHONHOME" in kw["env"]))
        return real(cmd, *a, **kw)

    jobs.subprocess.Popen = spy
    return calls, lambda: setattr(jobs.subprocess, "Popen", real)


def s_compat(p: dict) -> dict:
    """Each compat helper on this line, against what the line's RNA says it has."""
    compat = importlib.import_module(f"{ADDON}.compat")
    props = bpy.types.Property.bl_rna.properties
    out = {"version": list(bpy.app.version)}
    # 1. blend-relative paths: the option is used exactly where the RNA flag exists, and it took effect.
    audio = bpy.types.Object.bl_rna.properties["scantalk"].fixed_type.properties["audio_path"]
    has_flag = "is_path_supports_blend_relative" in props
    assert (compat.PATH_OPTIONS == {"PATH_SUPPORTS_BLEND_RELATIVE"}) == has_flag
    if has_flag:
        assert audio.is_path_supports_blend_relative
    out["path_options"] = sorted(compat.PATH_OPTIONS)
    # 2. the extension's user folder: inside this session's BLENDER_USER_RESOURCES, created.
    d = compat.extension_user_dir(ADDON, "cache")
    assert d is not None and os.path.isdir(d) and d.startswith(os.environ["BLENDER_USER_RESOURCES"]), d
    assert compat.extension_user_dir("not_an_extension_module", "cache") is None
    # 3. F-curves through the line's action API: ensure, count, remove only the prefix.
    sc = fresh_scene(30)
    ob = flame(p)
    ob.shape_key_add(name="Basis", from_mix=False)
    ob.shape_key_add(name="Mine", from_mix=False)
    ob.shape_key_add(name="ScanTalk_0000", from_mix=False)
    key = ob.data.shape_keys
    ad = key.animation_data_create()
    ad.action = bpy.data.actions.new("A")
    fa = compat.ensure_fcurve(ad.action, key, 'key_blocks["Mine"].value')
    fb = compat.ensure_fcurve(ad.action, key, 'key_blocks["ScanTalk_0000"].value', group="ScanTalk")
    assert compat.ensure_fcurve(ad.action, key, 'key_blocks["Mine"].value') == fa  # found, not duplicated
    assert fb.group is not None and fb.group.name == "ScanTalk"
    assert compat.fcurve_count(ad.action, key) == 2 == compat.fcurve_count(ad.action)
    assert compat.remove_fcurves(ad.action, key, 'key_blocks["ScanTalk_') == 1
    assert list(compat.data_paths(ad.action, key)) == ['key_blocks["Mine"].value']
    out["slotted_actions"] = hasattr(ad.action, "fcurve_ensure_for_datablock")
    # 4. the Sequencer: a strip through compat.strips(), seen by strips_all / scene_strips, its frames.
    se = sc.sequence_editor_create()
    coll = compat.strips(se)
    span = {"length": 10} if "length" in coll.bl_rna.functions["new_effect"].parameters else {"frame_end": 15}  # 5.0+
    strip = coll.new_effect(name="C", type="COLOR", channel=2, frame_start=5, **span)
    assert compat.strips_all(se).get("C") == strip and [s.name for s in compat.scene_strips(sc)] == ["C"]
    content, left, right = compat.strip_frames(strip)
    assert (content, left, right) == (5.0, 5, 15), (content, left, right)
    if hasattr(strip, "frame_final_start"):  # the old names, where they still exist, agree
        assert (strip.frame_start, strip.frame_final_start, strip.frame_final_end) == (content, left, right)
    compat.strips(se).remove(strip)
    assert compat.scene_strips(sc) == []
    out["strip_api"] = "strips" if hasattr(se, "strips") else "sequences"
    return out


def s_engine_python_refusals(p: dict) -> dict:
    """Every wrong Engine Python: a specific poll message and execute() refusal, nothing changed."""
    request = addon_module("operators.request")
    fresh_scene(30)
    ob = flame(p)
    ob.scantalk.audio_path = p["short_audio"]
    prefs = _prefs()
    prefs.checkpoint_path = p["checkpoint"]
    before = snapshot(ob)
    cases = {"missing": (os.path.join(p["tmp"], "no", "python"), "does not exist"),
             "folder": (p["tmp"], "is a folder, not a Python executable"),
             "not_python": (p["not_python"], "is not a working Python"),
             "old_python": (p["old_python"], "but ScanTalk's engine needs Python 3.11 or newer"),
             "no_torch": (p["bare_python"], "has no torch, numpy, scipy")}
    messages, polls = {}, {}
    labels = {}
    for name, (path, fragment) in cases.items():
        prefs.engine_python = path
        polls[name] = request.disabled_reason(bpy.context) or ""
        labels[name] = [t for t in _preferences_labels() if "Engine Python" in t]
        messages[name] = expect_refusal(lambda: animate(p, audio_path=p["short_audio"]), fragment)
        assert snapshot(ob) == before, f"{name}: the object or scene changed"
        no_job_left()
    prefs.engine_python = ""
    os.environ["SCANTALK_ENGINE_PYTHON"] = cases["missing"][0]
    messages["env_missing"] = expect_refusal(lambda: animate(p, audio_path=p["short_audio"]),
                                             "from $SCANTALK_ENGINE_PYTHON) does not exist")
    del os.environ["SCANTALK_ENGINE_PYTHON"]
    # Blender's own interpreter: refused only where it has no torch (the linux py313 zip without torch).
    own_has_torch = importlib.util.find_spec("torch") is not None
    if not own_has_torch:
        messages["own_no_torch"] = expect_refusal(lambda: animate(p, audio_path=p["short_audio"]),
                                                  "Blender's own Python")
        polls["own_no_torch"] = request.disabled_reason(bpy.context) or ""
    assert snapshot(ob) == before
    assert "torch" not in sys.modules
    return {"messages": messages, "polls": polls, "labels": labels, "own_has_torch": own_has_torch,
            "job_dirs_left": job_dirs_left()}


def s_engine_python_runs(p: dict) -> dict:
    """The preference set to a foreign interpreter: the worker runs under it, isolated, and animates."""
    fresh_scene(30)
    ob = flame(p)
    _prefs().engine_python = p["engine_python"]
    os.environ.pop("SCANTALK_ENGINE_PYTHON", None)  # the preference alone
    calls, restore = _record_popen()
    try:
        animate(p, audio_path=p["short_audio"], output="MESH_CACHE")
    finally:
        restore()
    (argv, pythonpath, has_home), = [c for c in calls if "scantalk_addon.worker" in c[0]]
    ext_root = os.path.dirname(os.path.dirname(os.path.dirname(addon_module("scantalk_addon.worker.jobs").__file__)))
    rest = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", rest)
    from scenarios import evaluated

    moved = float(np.abs(evaluated(ob, 8) - rest.reshape(-1, 3)).max())
    return {"argv0": argv[0], "pythonpath": pythonpath, "ext_root": ext_root, "pythonhome": has_home,
            "frames": ob.scantalk.last_frames, "moved": moved, "torch_loaded": "torch" in sys.modules}


SCENARIOS = {name[2:]: fn for name, fn in globals().items() if name.startswith("s_")}
