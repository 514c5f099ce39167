"""Manual initial pose (the patent: the user may fit the model by hand).

1. "Add Body Model" builds an armature of the take's body model at the current
   frame (posed from the take when it has a pose there) and a camera that
   sees what the source camera saw, with the video behind it.
2. The user poses the armature over the video.
3. "Use as Initial Pose" writes the armature's pose into the take for this
   frame; the tracker starts from it.
The pose maths is in core.rig (tested without Blender).
"""
import os

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..core import double, motion_takes, native_loader, rig, views

ARMATURE_NAME = "KagemushaBody"
CAMERA_NAME = "KagemushaSourceCamera"


def _native(operator):
    status = native_loader.current_status()
    if status is None or not status.ok:
        operator.report({"ERROR"}, "Kagemusha: the native module is not loaded (see the Kagemusha panel)")
        return None
    import kagemusha_native  # loaded (and put on sys.path) by native_loader

    return kagemusha_native


def _take_dir(context):
    return bpy.path.abspath(context.scene.kagemusha.take_dir).rstrip("/\\")


def _read_take(operator, native, context):
    take = _take_dir(context)
    if not take or not os.path.isfile(os.path.join(take, "take.json")):
        operator.report({"ERROR"}, f"Kagemusha: '{take}' is not a take folder (set Take Folder in the panel)")
        return None, None
    try:
        return take, native.read_take(take)
    except native.Error as exc:
        operator.report({"ERROR"}, f"Kagemusha: {exc}")
        return None, None


def _native_and_take(operator, context):
    """(native module, take folder, manifest); manifest None after reporting why."""
    native = _native(operator)
    if native is None:
        return None, None, None
    take, manifest = _read_take(operator, native, context)
    return native, take, manifest


def _bone_axes(armature):
    return {b.name: np.array(b.matrix_local.to_3x3()) for b in armature.data.bones}


def _frame_record(manifest, frame):
    return next((f for f in manifest["frames"] if f["index"] == frame), None)


def build_armature(context, native, manifest):
    """Armature of the take's body model at rest, replacing an earlier one."""
    old = bpy.data.objects.get(ARMATURE_NAME)
    if old is not None:
        bpy.data.objects.remove(old, do_unlink=True)
    data = bpy.data.armatures.new(ARMATURE_NAME)
    obj = bpy.data.objects.new(ARMATURE_NAME, data)
    context.scene.collection.objects.link(obj)
    bones = rig.rest_bones_in_blender(native.body_rest_bones(manifest.get("body_model")))
    view_layer = context.view_layer
    previous_active = view_layer.objects.active
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    made = {}
    for b in bones:
        eb = data.edit_bones.new(b["name"])
        eb.head, eb.tail = Vector(b["head"]), Vector(b["tail"])
        if b["parent"]:
            eb.parent = made[b["parent"]]
        made[b["name"]] = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = previous_active or obj
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


def apply_pose(obj, manifest, pose):
    axes = _bone_axes(obj)
    head = np.array(obj.data.bones["torso"].head_local)
    transforms = rig.pose_to_bone_transforms(pose, axes, head, rig.blender_from_take_world(manifest))
    for name, (rotation, location) in transforms.items():
        pb = obj.pose.bones[name]
        pb.rotation_quaternion = Matrix(rotation.tolist()).to_quaternion()
        if location is not None:
            pb.location = Vector(location.tolist())


def read_pose(obj, manifest):
    axes = _bone_axes(obj)
    head = np.array(obj.data.bones["torso"].head_local)
    transforms = {pb.name: (np.array(pb.rotation_quaternion.to_matrix()), np.array(pb.location))
                  for pb in obj.pose.bones}
    return rig.bone_transforms_to_pose(transforms, axes, head, rig.blender_from_take_world(manifest))


def set_camera(obj, lens, shift_x, shift_y, matrix):
    """Give a Blender camera object a lens (36 mm sensor, horizontal fit), shift and camera-to-world."""
    obj.data.sensor_fit = "HORIZONTAL"
    obj.data.sensor_width = views.SENSOR_WIDTH_MM
    obj.data.lens = lens
    obj.data.shift_x, obj.data.shift_y = shift_x, shift_y
    obj.matrix_world = Matrix(np.asarray(matrix).tolist())


def lens_on_clip(clip, cam):
    """Blender's cameras have no lens distortion; a movie clip can carry one (its tracking camera), which
    the clip editor and the compositor's Movie Distortion node use. So the source video's clip gets the
    take camera's focal length, principal point and OpenCV lens as Blender's Brown model."""
    width, height = cam["image_size"]
    K = np.array(cam["K"], float)
    k1, k2, p1, p2, k3 = (list(np.ravel(cam.get("dist") or [])) + [0.0] * 5)[:5]
    lens = clip.tracking.camera
    lens.sensor_width = views.SENSOR_WIDTH_MM
    lens.units = "PIXELS"
    lens.focal_length_pixels = K[0, 0]
    lens.pixel_aspect = K[1, 1] / K[0, 0]
    # Blender's clip pixels have their origin at the bottom-left corner, OpenCV's pixel centres at integers
    # from the top-left.
    centre = (K[0, 2] + 0.5, height - (K[1, 2] + 0.5))
    if hasattr(lens, "principal_point_pixels"):  # Blender 3.5 and later
        lens.principal_point_pixels = centre
    else:
        lens.principal = centre
    lens.distortion_model = "BROWN"
    lens.brown_k1, lens.brown_k2, lens.brown_k3, lens.brown_k4 = k1, k2, k3, 0.0
    # libmv's p1 multiplies x's (r^2 + 2x^2), where OpenCV has p2; with y pointing up, OpenCV's p1 changes sign.
    lens.brown_p1, lens.brown_p2 = p2, -p1


def _camera_backdrop(data, source):
    """The camera's (first) background image, shown, of kind `source` ("MOVIE_CLIP" or "IMAGE")."""
    data.show_background_images = True
    bg = data.background_images[0] if data.background_images else data.background_images.new()
    bg.source = source
    return bg


def build_source_camera(context, manifest, take=None):
    """A Blender camera with the take camera's intrinsics and pose (its lens goes on the video's clip), the source
    video behind it - or the take's room without the person, where it has one, when the scene asks for it
    (Behind the Camera: Room) or the motion was not filmed (retargeted, retimed)."""
    cam = manifest["camera"]
    width, height = cam["image_size"]
    data = bpy.data.cameras.get(CAMERA_NAME) or bpy.data.cameras.new(CAMERA_NAME)
    obj = bpy.data.objects.get(CAMERA_NAME) or bpy.data.objects.new(CAMERA_NAME, data)
    if obj.name not in context.scene.collection.objects:
        context.scene.collection.objects.link(obj)
    set_camera(obj, *views.opencv_camera_in_blender(cam, rig.blender_from_take_world(manifest)))
    scene = context.scene
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.camera = obj
    video = manifest["source"]["path"]
    room = double.room_plate_path(take, manifest) if take else None
    wants_room = getattr(scene.kagemusha, "camera_backdrop", "VIDEO") == "ROOM" and room
    # A retargeted or retimed take was not filmed: its source is a BVH or another take, no plate.
    if os.path.isfile(video) and motion_takes.frames_follow_video(manifest) and not wants_room:
        clip = bpy.data.movieclips.load(video, check_existing=True)
        bg = _camera_backdrop(data, "MOVIE_CLIP")
        bg.clip = clip
        lens_on_clip(clip, cam)
        # Clip frame 1 is source frame 0.
        bg.clip_user.frame_current = scene.frame_current + 1
    elif room:
        _camera_backdrop(data, "IMAGE").image = bpy.data.images.load(room, check_existing=True)
    else:
        data.show_background_images = False
    return obj


class KAGEMUSHA_OT_add_body_model(bpy.types.Operator):
    bl_idname = "kagemusha.add_body_model"
    bl_label = "Add Body Model"
    bl_description = ("Add the take's body model as an armature at the current frame (posed from the take "
                      "if it has a pose there) and the source camera with the video behind it")
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        native, take, manifest = _native_and_take(self, context)
        if manifest is None:
            return {"CANCELLED"}
        scene = context.scene
        scene.frame_start, scene.frame_end = manifest["frame_range"]["begin"], manifest["frame_range"]["end"] - 1
        if not scene.frame_start <= scene.frame_current <= scene.frame_end:
            scene.frame_set(scene.frame_start)
        obj = build_armature(context, native, manifest)
        record = _frame_record(manifest, scene.frame_current)
        if record and record["pose"]:
            apply_pose(obj, manifest, record["pose"])
            what = f"posed from the take ({record['pose'].get('source', 'unknown')})"
        else:
            what = "at rest: pose it over the video"
        build_source_camera(context, manifest, take)
        self.report({"INFO"}, f"Kagemusha: body model for frame {scene.frame_current}, {what}")
        return {"FINISHED"}


class KAGEMUSHA_OT_use_initial_pose(bpy.types.Operator):
    bl_idname = "kagemusha.use_initial_pose"
    bl_label = "Use as Initial Pose"
    bl_description = ("Store the body model's pose as this frame's pose in the take (flag init_manual): the first "
                      "such frame is where tracking starts, every other one a key the track passes through")
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return bpy.data.objects.get(ARMATURE_NAME) is not None

    def execute(self, context):
        native, take, manifest = _native_and_take(self, context)
        if manifest is None:
            return {"CANCELLED"}
        obj = bpy.data.objects[ARMATURE_NAME]
        pose = read_pose(obj, manifest)
        frame = context.scene.frame_current
        try:
            native.set_take_frame_pose(take, frame, pose)
        except native.Error as exc:
            self.report({"ERROR"}, f"Kagemusha: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Kagemusha: frame {frame} now holds your pose ({take}); track again to use it")
        return {"FINISHED"}


CLASSES = (KAGEMUSHA_OT_add_body_model, KAGEMUSHA_OT_use_initial_pose)
