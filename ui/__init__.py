# SPDX-License-Identifier: GPL-3.0-or-later
"""UI: the sidebar (panels.py). The settings it shows are defined in ../settings.py."""

from . import panels


def register() -> None:
    panels.register()


def unregister() -> None:
    panels.unregister()
