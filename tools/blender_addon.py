"""What the headless tools (batch_animate.py, render_preview.py) share: their own arguments, and the
installed ScanTalk extension, enabled.

One copy of what both tools need: they run as scripts (`blender --python …` or
the bpy module), so this sits beside them and each puts its own folder on sys.path.
"""

from __future__ import annotations

import os
import sys

import bpy  # noqa: I001  (bpy first: it puts addon_utils on sys.path)
import addon_utils


def script_args() -> list[str]:
    """The tool's own arguments: after "--" under `blender --python`, or after the script's path
    under the bpy module (`python tools/X.py ...`); none for `blender --python X.py` without "--"."""
    argv = sys.argv
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    if argv and argv[0].endswith(".py"):
        return argv[1:]
    return []


def ensure_addon() -> str:
    """Enable the ScanTalk extension if it is installed but not enabled; returns its module."""
    try:
        bpy.ops.scantalk.animate_from_audio.get_rna_type()
        return next(m for m in bpy.context.preferences.addons.keys() if m.endswith(".scantalk"))
    except KeyError:
        pass
    for repo in bpy.context.preferences.extensions.repos:
        # Only a repository that holds the extension: enabling a missing one makes Blender re-sync every
        # extension's wheels (measured: 79 s of removing and re-extracting torch on bpy 4.2).
        if not os.path.isdir(os.path.join(repo.directory, "scantalk")):
            continue
        name = f"bl_ext.{repo.module}.scantalk"
        if addon_utils.check(name)[0] is False and addon_utils.enable(name, default_set=True) is not None:
            return name
    raise SystemExit("the ScanTalk extension is not installed: install the zip (Edit > Preferences > Get Extensions > "
                     "Install from Disk, or `blender -c extension install-file -r user_default -e scantalk-*.zip`)")
