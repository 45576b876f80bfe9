"""Run one scenario inside the bpy module: `python driver.py NAME PARAMS_JSON_FILE`.

The parent sets BLENDER_USER_RESOURCES (where the extension was installed) before this
process imports bpy. Prints `SCANTALK_RESULT <json>` on success; any exception -> exit 1.
"""

import json
import os
import sys
import traceback

assert os.environ.get("BLENDER_USER_RESOURCES"), "BLENDER_USER_RESOURCES must be set before importing bpy"
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main() -> int:
    name, params_file = sys.argv[1], sys.argv[2]
    with open(params_file, encoding="utf-8") as fh:
        params = json.load(fh)
    if name == "install":
        import bpy

        res = bpy.ops.extensions.package_install_files(filepath=params["zip"], repo="user_default",
                                                       enable_on_install=True)
        assert res == {"FINISHED"}, res
        bpy.ops.wm.save_userpref()
        import addon_utils

        assert addon_utils.check("bl_ext.user_default.scantalk") == (True, True)
        result = {"installed": True, "torch_loaded": "torch" in sys.modules, "version": list(bpy.app.version)}
    elif name == "install_wrong_line":  # a zip built for the other Python line: Blender must refuse it
        import bpy
        import addon_utils

        try:
            res = sorted(bpy.ops.extensions.package_install_files(filepath=params["zip"], repo="user_default",
                                                                  enable_on_install=True))
        except RuntimeError as exc:  # older lines raise, newer ones print the reason and finish
            res = [f"RuntimeError: {exc}"]
        ext_dir = os.path.join(bpy.utils.user_resource("EXTENSIONS"), "user_default", "scantalk")
        result = {"result": res, "enabled": addon_utils.check("bl_ext.user_default.scantalk")[0],
                  "unpacked": os.path.exists(ext_dir), "version": list(bpy.app.version)}
    else:
        import audio_scenarios
        import scenarios
        import scenarios_outputs
        import scenarios_liveliness
        import scenarios_moods
        import scenarios_platform
        import scenarios_rig
        import scenarios_autorig

        scenarios.enable_addon()
        scenarios.SCENARIOS.update(scenarios_rig.SCENARIOS)
        scenarios.SCENARIOS.update(scenarios_platform.SCENARIOS)
        scenarios.SCENARIOS.update(scenarios_outputs.SCENARIOS)
        scenarios.SCENARIOS.update(scenarios_liveliness.SCENARIOS)
        scenarios.SCENARIOS.update(scenarios_moods.SCENARIOS)
        scenarios.SCENARIOS.update(scenarios_autorig.SCENARIOS)  # issue 25
        result = {**audio_scenarios.SCENARIOS, **scenarios.SCENARIOS}[name](params)
    print("SCANTALK_RESULT " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    try:
        code = main()
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # skip bpy's atexit teardown: faster, and a failure there must not mask the result
