"""User interface: sidebar panels, UI lists and the preferences UI (``preferences.py``).

The preferences class is registered by ``operators`` together with the other classes, so there is
one place that orders registration; sidebar panels go into ``classes`` here, which registers after
``operators`` (see the package ``__init__``) because panels draw operators and scene settings.
"""

from __future__ import annotations

import bpy

classes: tuple[type, ...] = ()

register, unregister = bpy.utils.register_classes_factory(classes)
