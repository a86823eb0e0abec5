"""User interface: sidebar panels and UI lists.

The preferences (data the operators read) live in ``operators/preferences.py`` and register with
the operators; sidebar panels go into ``classes`` here, which registers after ``operators`` (see the
package ``__init__``) because panels draw operators and scene settings.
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
