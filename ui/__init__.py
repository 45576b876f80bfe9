# SPDX-License-Identifier: GPL-3.0-or-later
"""UI: preferences, per-object settings, job state (properties.py) and the sidebar (panels.py)."""

from . import properties, panels


def register_properties() -> None:
    properties.register()


def unregister_properties() -> None:
    properties.unregister()


def register_panels() -> None:
    panels.register()


def unregister_panels() -> None:
    panels.unregister()
