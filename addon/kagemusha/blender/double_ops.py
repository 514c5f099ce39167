"""Import a take as the digital double: armature with the take's motion, the
take's body mesh skinned to it (vertex groups per part, ready for cloth
collision), a material, and the source camera with the video behind it.

The data work is in core.double (no bpy); this module only makes Blender
objects from it. Undo-safe (one undo step), progress on the window's cursor.
"""
import time

import bpy
import numpy as np

from ..core import double, physics, rig, views
from .initial_pose_ops import (ARMATURE_NAME, _bone_axes, _native_and_take, build_armature, build_source_camera,
                               set_camera)

MESH_NAME = "KagemushaDouble"
ACTION_NAME = "KagemushaMotion"
MATERIAL_NAME = "KagemushaSkin"


def build_mesh(context, native, take, manifest, armature):
    positions, normals, mesh = double.rest_mesh(native, take, manifest)
    old = bpy.data.objects.get(MESH_NAME)
    if old is not None:
        bpy.data.objects.remove(old, do_unlink=True)
    data = bpy.data.meshes.new(MESH_NAME)
    data.from_pydata(positions.tolist(), [], mesh["triangles"].tolist())
    uv = data.uv_layers.new(name="atlas")
    uv.data.foreach_set("uv", np.asarray(mesh["corner_uv"], np.float32).ravel())
    data.polygons.foreach_set("use_smooth", np.ones(len(data.polygons), bool))
    data.update()
    obj = bpy.data.objects.new(MESH_NAME, data)
    context.scene.collection.objects.link(obj)
    obj.parent = armature
    names = [b.name for b in armature.data.bones]
    part_names = _part_order(native)
    for name, (indices, weights) in double.vertex_groups(mesh, part_names).items():
        group = obj.vertex_groups.new(name=name)
        for index, weight in zip(indices.tolist(), weights.tolist()):
            group.add([index], weight, "REPLACE")
    if getattr(context.scene.kagemusha, "use_frame_surfaces", True):
        _use_frame_surfaces(obj, native, take, manifest, positions)
    modifier = obj.modifiers.new("Armature", "ARMATURE")
    modifier.object = armature
    use_frames = getattr(context.scene.kagemusha, "use_frame_textures", True)
    obj.data.materials.append(_skin_material(double.texture_path(take, manifest),
                                             double.frame_textures(take, manifest) if use_frames else None))
    assert set(part_names) <= set(names), "armature bones and mesh parts differ"
    return obj


def _use_frame_surfaces(obj, native, take, manifest, positions):
    """Each frame's own surface as a Mesh Cache ahead of the Armature: at scene frame f the rest
    mesh takes the shape of source frame f's surface (cache frame f - first; held at the ends),
    and the armature then poses it."""
    cache = double.surface_cache(native, take, manifest, positions)
    if cache is None:
        return None
    path, first = cache
    modifier = obj.modifiers.new("Surface per frame", "MESH_CACHE")
    modifier.cache_format = "PC2"
    modifier.filepath = path
    modifier.frame_start = first
    modifier.interpolation = "NONE"  # one surface per video frame: nothing between them
    return modifier


def _part_order(native):
    """Part names in the model's index order (the mesh's weight_parts refer to it)."""
    return [bone["name"] for bone in native.body_rest_bones(None)]


def _skin_material(texture_path=None, frame_textures=None):
    """The double's material: the take's per-frame atlases (an image sequence, frame for frame with
    the scene) or its baked atlas when it has one, else a plain skin tone."""
    material = bpy.data.materials.get(MATERIAL_NAME) or bpy.data.materials.new(MATERIAL_NAME)
    material.use_nodes = True
    nodes = material.node_tree.nodes
    bsdf = nodes.get("Principled BSDF")
    if bsdf is None:
        return material
    bsdf.inputs["Base Color"].default_value = (0.72, 0.55, 0.45, 1.0)
    if texture_path:
        node = nodes.get("KagemushaAtlas") or nodes.new("ShaderNodeTexImage")
        node.name = "KagemushaAtlas"
        node.image = bpy.data.images.load(texture_path, check_existing=True)
        if frame_textures:
            _use_frame_textures(node, frame_textures)
        node.interpolation = "Linear"
        material.node_tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
        bsdf.inputs["Roughness"].default_value = 0.8
        # The atlas holds the skin's and clothes' own sheen as filmed: no second, white, highlight on it.
        specular = bsdf.inputs.get("Specular") or bsdf.inputs.get("Specular IOR Level")  # 3.x / 4.x
        if specular is not None:
            specular.default_value = 0.0
    return material


def _use_frame_textures(node, frames):
    """Scene frame f shows the atlas file numbered f: Blender takes file number
    (f - frame_start + 1) + frame_offset of a sequence, held at the ends of its duration."""
    image = bpy.data.images.load(frames["first_path"], check_existing=True)
    image.source = "SEQUENCE"
    node.image = image
    user = node.image_user
    user.frame_start = frames["first"]
    user.frame_offset = frames["first"] - 1
    user.frame_duration = frames["last"] - frames["first"] + 1
    user.use_auto_refresh = True


def build_action(armature, manifest, name=ACTION_NAME, assign=True):
    """The take's motion as an Action (a key per posed frame), replacing one of the same name."""
    keys, locations = double.motion_keys(manifest, _bone_axes(armature), np.array(armature.data.bones["torso"].head_local))
    return action_from_keys(armature, keys, locations, name, assign), keys["torso"][0]


def action_from_keys(armature, keys, locations, name, assign=False):
    armature.animation_data_create()
    old = bpy.data.actions.get(name)
    if old is not None:
        bpy.data.actions.remove(old)
    action = bpy.data.actions.new(name)
    for bone, (frames, quaternions) in keys.items():
        path = f'pose.bones["{bone}"].rotation_quaternion'
        for axis in range(4):
            _fcurve(action, path, axis, bone, frames, quaternions[:, axis])
    if len(locations):
        frames = keys["torso"][0]
        for axis in range(3):
            _fcurve(action, 'pose.bones["torso"].location', axis, "torso", frames, locations[:, axis])
    if assign:
        armature.animation_data.action = action
    return action


def _fcurve(action, path, index, group, frames, values):
    curve = action.fcurves.new(path, index=index, action_group=group)
    curve.keyframe_points.add(len(frames))
    curve.keyframe_points.foreach_set("co", np.column_stack([frames, values]).astype(np.float32).ravel())
    for point in curve.keyframe_points:
        point.interpolation = "LINEAR"
    curve.update()


LOAD_NAME = "KagemushaLoad"


def build_load(context, native, manifest):
    """The carried load of a simulated take as an animated box (none for other takes)."""
    old = bpy.data.objects.get(LOAD_NAME)
    if old is not None:
        bpy.data.objects.remove(old, do_unlink=True)
    load = physics.carried_load(native, manifest)
    if load is None:
        return None
    data = bpy.data.meshes.new(LOAD_NAME)
    x, y, z = load["size"] / 2          # body axes: across, up, front-to-back
    corners = [(sx * x, sy * y, sz * z) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    data.from_pydata(corners, [], faces)
    obj = bpy.data.objects.new(LOAD_NAME, data)
    context.scene.collection.objects.link(obj)
    material = bpy.data.materials.get(LOAD_NAME) or bpy.data.materials.new(LOAD_NAME)
    material.diffuse_color = (0.55, 0.4, 0.25, 1.0)     # cardboard, also in Workbench's material colour
    material.use_nodes = True
    bsdf = material.node_tree.nodes.get("Principled BSDF")
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (0.55, 0.4, 0.25, 1.0)
    data.materials.append(material)
    world = rig.blender_from_take_world(manifest)
    obj.rotation_mode = "QUATERNION"
    action = bpy.data.actions.new(LOAD_NAME)
    obj.animation_data_create().action = action
    quaternions = double.continuous_quaternions(
        np.array([double.quaternion_wxyz(world @ R) for R in load["rotations"]]))
    for axis in range(3):
        _fcurve(action, "location", axis, LOAD_NAME, load["frames"], (load["locations"] @ world.T)[:, axis])
    for axis in range(4):
        _fcurve(action, "rotation_quaternion", axis, LOAD_NAME, load["frames"], quaternions[:, axis])
    return obj


def add_tracking_markers(scene, manifest):
    """Timeline markers on the take's anchor, keys, restarts and lost stretches (double.tracking_markers),
    replacing the ones an earlier import put there."""
    for marker in [m for m in scene.timeline_markers if m.name in double.TRACKING_MARKER_NAMES]:
        scene.timeline_markers.remove(marker)
    for frame, name in double.tracking_markers(manifest):
        scene.timeline_markers.new(name, frame=frame)


class KAGEMUSHA_OT_import_take(bpy.types.Operator):
    bl_idname = "kagemusha.import_take"
    bl_label = "Import Take as Double"
    bl_description = ("Import the take: armature with its tracked motion, the body mesh skinned to it, "
                      "a material, and the source camera with the video behind it")
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        started = time.monotonic()
        native, take, manifest = _native_and_take(self, context)
        if manifest is None:
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, 4)
        try:
            armature = build_armature(context, native, manifest)
            wm.progress_update(1)
            mesh = build_mesh(context, native, take, manifest, armature)
            wm.progress_update(2)
            action, frames = build_action(armature, manifest)
            build_load(context, native, manifest)
            wm.progress_update(3)
            build_source_camera(context, manifest, take)
        except (ValueError, native.Error) as exc:
            self.report({"ERROR"}, f"Kagemusha: {exc}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        scene = context.scene
        if len(frames):
            scene.frame_start, scene.frame_end = int(frames.min()), int(frames.max())
        add_tracking_markers(scene, manifest)
        self.report({"INFO"}, "Kagemusha: imported %s: %d vertices, %d posed frames in %.1f s"
                    % (ARMATURE_NAME, len(mesh.data.vertices), len(frames), time.monotonic() - started))
        return {"FINISHED"}


VIEW_CAMERA_NAME = "KagemushaViewCamera"


def add_view_camera(context, native, manifest, orbit=0.0, elevation=0.0, distance=0.0, calibration="", camera_name=""):
    """A camera for re-filming: a calibration's named camera, or `orbit` degrees around the person
    from the source camera's side, `elevation` degrees up, `distance` metres away (0: the source's)."""
    cam = manifest["camera"]
    world = rig.blender_from_take_world(manifest)
    if calibration:
        cam = views.calibration_camera(native, calibration, camera_name)
        lens, shift_x, shift_y, matrix = views.opencv_camera_in_blender(cam, world)
    else:
        lens, _, _, source = views.opencv_camera_in_blender(cam, world)
        matrix = views.orbit_camera(views.person_centre(manifest), source[:3, 3], orbit, elevation, distance or None)
        shift_x = shift_y = 0.0
    data = bpy.data.cameras.get(VIEW_CAMERA_NAME) or bpy.data.cameras.new(VIEW_CAMERA_NAME)
    obj = bpy.data.objects.get(VIEW_CAMERA_NAME) or bpy.data.objects.new(VIEW_CAMERA_NAME, data)
    if obj.name not in context.scene.collection.objects:
        context.scene.collection.objects.link(obj)
    set_camera(obj, lens, shift_x, shift_y, matrix)
    context.scene.render.resolution_x, context.scene.render.resolution_y = cam["image_size"]
    context.scene.camera = obj
    return obj


class KAGEMUSHA_OT_add_view_camera(bpy.types.Operator):
    bl_idname = "kagemusha.add_view_camera"
    bl_label = "Add View Camera"
    bl_description = "Add a camera to re-film the take from: around the person, or a calibration's named camera"
    bl_options = {"REGISTER", "UNDO"}

    orbit: bpy.props.FloatProperty(name="Orbit", description="Degrees around the person from the source camera",
                                   default=60.0, min=-360.0, max=360.0)
    elevation: bpy.props.FloatProperty(name="Elevation", description="Degrees above the person's centre",
                                       default=10.0, min=-80.0, max=80.0)
    distance: bpy.props.FloatProperty(name="Distance", description="Metres from the person (0: the source camera's)",
                                      default=0.0, min=0.0, max=100.0)
    calibration: bpy.props.StringProperty(name="Calibration", description="Calibration JSON (else orbit)",
                                          subtype="FILE_PATH")
    camera_name: bpy.props.StringProperty(name="Camera", description="Camera name in the calibration")

    def execute(self, context):
        native, take, manifest = _native_and_take(self, context)
        if manifest is None:
            return {"CANCELLED"}
        try:
            add_view_camera(context, native, manifest, self.orbit, self.elevation, self.distance,
                            bpy.path.abspath(self.calibration) if self.calibration else "", self.camera_name)
        except (ValueError, native.Error) as exc:
            self.report({"ERROR"}, f"Kagemusha: {exc}")
            return {"CANCELLED"}
        return {"FINISHED"}


CLASSES = (KAGEMUSHA_OT_import_take, KAGEMUSHA_OT_add_view_camera)
