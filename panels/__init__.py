"""User interface: sidebar panels, UI lists and the preferences UI (``preferences.py``).

The preferences class is registered by ``operators`` together with the other classes, so there is
one place that orders registration; sidebar panels go into ``classes`` here, which registers after
``operators`` (see the package ``__init__``) because panels draw operators and scene settings.
"""

from __future__ import annotations

import bpy

from . import sidebar

classes: tuple[type, ...] = (
    *sidebar.classes,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    _register_classes()
    sidebar.register_properties()


def unregister() -> None:
    sidebar.unregister_properties()
    _unregister_classes()
