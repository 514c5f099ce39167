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
    video_path: bpy.props.StringProperty(
        name="Video", description="Video file to capture (any FFmpeg codec)", subtype="FILE_PATH")
    calibration_path: bpy.props.StringProperty(
        name="Calibration", description="Optional calibration JSON ({cameras: [...]}); poses then come in its world",
        subtype="FILE_PATH")
    camera_name: bpy.props.StringProperty(name="Camera", description="Camera name in the calibration file")
    frames: bpy.props.StringProperty(name="Frames", description="Source frames A:B (end excluded); empty: all")
    smoothing: bpy.props.FloatProperty(
        name="Smoothing", description="Temporal smoothing of the tracked motion, in frames (0: off)",
        default=1.0, min=0.0, max=10.0)


CLASSES = (KagemushaSceneSettings,)


def attach():
    bpy.types.Scene.kagemusha = bpy.props.PointerProperty(type=KagemushaSceneSettings)


def detach():
    # hasattr: a failed register() may not have attached it.
    if hasattr(bpy.types.Scene, "kagemusha"):
        del bpy.types.Scene.kagemusha
