"""Add-on preferences: where to look for the native module."""

import bpy

from ..core import native_loader
from . import status_ui

# "kagemusha" when installed as a legacy add-on, "bl_ext.<repo>.kagemusha"
# as a Blender 4.2+ extension: preferences are keyed by this name.
ADDON_ID = __package__.rpartition(".")[0]


def _native_path_changed(self, context):
    # Re-run the loader at once so the user sees whether the path works.
    reload_native(context)


class KagemushaPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    native_path: bpy.props.StringProperty(
        name="Native Module Folder",
        description=(
            "Folder containing kagemusha_native*.so; only needed when it is not "
            "bundled with the add-on or found in a source checkout"
        ),
        subtype="DIR_PATH",
        update=_native_path_changed,
    )

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "native_path")
        status_ui.draw_status(layout, context, native_loader.current_status())


CLASSES = (KagemushaPreferences,)


def native_path_setting(context) -> str:
    """The preferences' path, or "" while the preferences are unavailable."""
    try:
        addon = context.preferences.addons.get(ADDON_ID)
        return bpy.path.abspath(addon.preferences.native_path) if addon else ""
    except (AttributeError, KeyError):
        return ""


def reload_native(context) -> native_loader.NativeStatus:
    return native_loader.load_native(preferences_path=native_path_setting(context))
