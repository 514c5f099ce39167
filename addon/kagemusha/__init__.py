"""Kagemusha: build a digital double of a person from video.

This file must stay importable without Blender (pytest imports
``kagemusha.core``), so ``bpy`` and the ``blender`` sub-package are only
imported inside register()/unregister().
"""

bl_info = {
    "name": "Kagemusha",
    "author": "Kagemusha developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar > Kagemusha",
    "description": "Import takes from the kagemusha video pipeline and build a digital double",
    "category": "Animation",
    "support": "COMMUNITY",
}

MIN_BLENDER = bl_info["blender"]


def register():
    import bpy

    if bpy.app.version < MIN_BLENDER:
        # Blender shows an exception from register() in the add-ons list, so
        # this text is what the user reads.
        wanted = ".".join(str(part) for part in MIN_BLENDER)
        raise RuntimeError(
            f"Kagemusha needs Blender {wanted} or newer; this is Blender {bpy.app.version_string}."
        )

    from . import blender

    blender.register()


def unregister():
    from . import blender

    blender.unregister()
