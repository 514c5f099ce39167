"""Property groups stored in .blend files.

Scene.kagemusha holds the per-scene settings of the add-on; the take import
that comes next reads its folder from here.
"""

import bpy

from ..core import edits


def _pose_items(self, context):
    # Blender keeps only references to the strings: cache the list.
    if not _POSE_ITEMS:
        for name, pose in sorted(edits.pose_library().items()):
            _POSE_ITEMS.append((name, name.replace("_", " ").capitalize(), pose["description"]))
    return _POSE_ITEMS


_POSE_ITEMS = []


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
    clean_plate_path: bpy.props.StringProperty(
        name="Clean Plate", description="Optional image or clip of the empty scene from the same camera",
        subtype="FILE_PATH")
    mask_mode: bpy.props.EnumProperty(
        name="Masks", description="How the person's mask is found in every frame",
        items=(("auto", "Auto", "Background subtraction when the person moves about; for someone who stays on one "
                                "spot the learned segmenter on key frames (optional model) or colour propagation"),
               ("fast", "Fast", "Background subtraction only (median background or the clean plate)"),
               ("quality", "Quality", "The learned segmenter outlines every frame, and the keypoint network's "
                                      "person segmentation adds back body parts it left out (best masks, about "
                                      "3 s a frame; needs the optional model from tools/setup_isnet.py)")),
        default="auto")
    smoothing: bpy.props.FloatProperty(
        name="Smoothing", description="Temporal smoothing of the tracked motion, Gaussian sigma in frames "
        "(0: off; 4 is a fifteenth of a second at 60 fps, the command line's default there)",
        default=4.0, min=0.0, max=10.0)
    pose_prior: bpy.props.FloatProperty(
        name="Pose Prior", description="Draw the joint angles one camera cannot see (limbs turned towards or away "
        "from it) towards those of everyday motion capture (0: off; default 10)",
        default=10.0, min=0.0, max=100.0)
    use_keypoints: bpy.props.BoolProperty(
        name="Keypoints", description="Find the person's labelled 2D joints with the keypoint network and let them "
        "choose the initial poses and pull the track (tells the left leg from the right one; needs the model "
        "tools/setup_keypoints.py installs, else capture runs on the silhouette alone)",
        default=True)
    fit_surface: bpy.props.BoolProperty(
        name="Fit Surface", description="Fit the body mesh's surface to the person's masks after tracking, so the "
        "double has their outline (clothes, hair), not the part solids', and give every frame its own surface "
        "fitted to its mask (docs/body-mesh.md)",
        default=True)
    use_frame_surfaces: bpy.props.BoolProperty(
        name="Per-Frame Surface", description="Import the take's surface of every frame (the body mesh fitted to "
        "that frame's mask, within 4.5 cm) as a Mesh Cache before the Armature; off: one surface for the whole clip",
        default=True)
    use_frame_textures: bpy.props.BoolProperty(
        name="Per-Frame Texture", description="Import the take's texture of every frame (gathered from the frames "
        "around it: the folds and shading of the moment) as an image sequence; off: the whole clip's atlas",
        default=True)
    camera_backdrop: bpy.props.EnumProperty(
        name="Behind the Camera", description="What the source camera shows behind the double",
        items=[("VIDEO", "Video", "The source video (its movie clip, with the camera's lens)"),
               ("ROOM", "Room", "The room without the person (the take's room plate): for an edited motion, "
                "where the video would still show the original person")],
        default="VIDEO")

    # Motion: edits
    edit_file: bpy.props.StringProperty(
        name="Edit File", description="Edit file (docs/motion.md); empty: use the pose below", subtype="FILE_PATH")
    edit_pose: bpy.props.EnumProperty(name="Pose", description="Pose from the library", items=_pose_items)
    edit_first: bpy.props.IntProperty(name="From", description="First frame of the edit", default=0, min=0)
    edit_last: bpy.props.IntProperty(name="To", description="Last frame of the edit (0: every frame)", default=0, min=0)
    edit_blend_frames: bpy.props.IntProperty(
        name="Blend", description="Frames to fade the edit in and out", default=8, min=0, max=500)
    edit_weight: bpy.props.FloatProperty(name="Weight", description="How far towards the pose", default=1.0,
                                         min=0.0, max=1.0)
    # Motion: retargeting
    bvh_path: bpy.props.StringProperty(name="BVH", description="Recorded motion to put on the double",
                                       subtype="FILE_PATH")
    mapping_path: bpy.props.StringProperty(
        name="Skeleton Map", description="Skeleton map JSON for skeletons kagemusha does not know (empty: detect)",
        subtype="FILE_PATH")
    in_place: bpy.props.BoolProperty(name="In Place", description="No travel: the root stays over its start")
    # Motion: physics
    load_kg: bpy.props.FloatProperty(name="Load (kg)", description="Carried load", default=0.0, min=0.0, max=200.0)
    load_site: bpy.props.EnumProperty(name="Carried", items=(("hands", "In the Hands", "split between the hands"),
                                                               ("back", "On the Back", "a backpack")))
    mass_part: bpy.props.StringProperty(name="Part", description="Body part whose mass to change (e.g. left_forearm)")
    mass_kg: bpy.props.FloatProperty(name="Mass (kg)", description="New mass of that part (0: unchanged)",
                                     default=0.0, min=0.0, max=200.0)
    speed: bpy.props.FloatProperty(name="Speed", description="Play the motion this much faster", default=1.0,
                                   min=0.25, max=4.0)


CLASSES = (KagemushaSceneSettings,)


def attach():
    bpy.types.Scene.kagemusha = bpy.props.PointerProperty(type=KagemushaSceneSettings)


def detach():
    # hasattr: a failed register() may not have attached it.
    if hasattr(bpy.types.Scene, "kagemusha"):
        del bpy.types.Scene.kagemusha
