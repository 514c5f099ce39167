"""Blender-facing half of the add-on (everything that imports ``bpy``).

Classes are registered in dependency order: property groups before the
preferences and panels that use them, and unregistered in reverse so that
enable/disable/enable cycles leave nothing behind.
"""

import bpy

from . import operators, panels, preferences, properties

_MODULES = (properties, preferences, operators, panels)


def register():
    for module in _MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
    properties.attach()
    # Load once now so the panel's first draw only reads a cached status.
    preferences.reload_native(bpy.context)


def unregister():
    properties.detach()
    for module in reversed(_MODULES):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
