"""Property groups stored in .blend files.

Scene.kagemusha holds the per-scene settings of the add-on; the take import
that comes next reads its folder from here.
"""

import bpy


class KagemushaSceneSettings(bpy.types.PropertyGroup):
    take_dir: bpy.props.StringProperty(
        name="Take Folder",
        description="Folder of a kagemusha take (take.json and its images)",
        subtype="DIR_PATH",
    )


CLASSES = (KagemushaSceneSettings,)


def attach():
    bpy.types.Scene.kagemusha = bpy.props.PointerProperty(type=KagemushaSceneSettings)


def detach():
    # hasattr: a failed register() may not have attached it.
    if hasattr(bpy.types.Scene, "kagemusha"):
        del bpy.types.Scene.kagemusha
