"""Blender-facing half of the add-on (everything that imports ``bpy``).

Classes are registered in dependency order: property groups before the
preferences and panels that use them, and unregistered in reverse so that
enable/disable/enable cycles leave nothing behind.
"""

import bpy

from . import (capture_ops, double_ops, initial_pose_ops, motion_ops, operators, panels, preferences,
               properties)

_MODULES = (properties, preferences, operators, capture_ops, initial_pose_ops, double_ops, motion_ops, panels)


def _classes():
    return [cls for module in _MODULES for cls in module.CLASSES]


def register():
    registered = []
    try:
        for cls in _classes():
            bpy.utils.register_class(cls)
            registered.append(cls)
    except Exception:
        # Roll back, so a failed enable does not leave half the classes
        # behind to break the next attempt with "already registered".
        for cls in reversed(registered):
            bpy.utils.unregister_class(cls)
        raise
    properties.attach()
    # Load once now so the panel's first draw only reads a cached status.
    preferences.reload_native(bpy.context)


def unregister():
    properties.detach()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
