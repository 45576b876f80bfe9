# SPDX-License-Identifier: GPL-3.0-or-later
"""ScanTalk for Blender: animate any 3D face mesh from speech.

Registration only: no I/O, no subprocess, no torch here. The network runs in a child
process (`scantalk_addon.worker.child`) started by the operators.
"""

from . import operators, settings, ui


def register() -> None:
    settings.register()
    operators.register()
    ui.register()


def unregister() -> None:
    ui.unregister()
    operators.unregister()
    settings.unregister()
