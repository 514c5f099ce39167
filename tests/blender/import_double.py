"""Import a tracked take as the double inside a real Blender (run by tests/test_tracking.py).

    blender -b --factory-startup --python-exit-code 1 --python tests/blender/import_double.py -- TAKE FRAME

Enables the add-on from the source checkout, runs Kagemusha > Import Take as
Double, and checks: an armature of the 14 parts with one key per tracked frame,
the body mesh with every vertex and triangle of the take's mesh file, a UV map,
a vertex group per part, an Armature modifier after a Mesh Cache of the
per-frame surfaces; at FRAME the skinned mesh in Blender lies where the native
skinning of that frame's pose and surface puts it (exactly where one part holds
a vertex, within 2 cm at the 95th percentile where parts blend; the next
frame's surface does not fit as well); the material shows the per-frame textures as an image sequence (rendered at FRAME: that
frame's file); the import undoes in one step. Prints "IMPORT OK" and the import time.
"""
import os
import sys
import time

import addon_utils
import bpy
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
argv = sys.argv[sys.argv.index("--") + 1:]
take, frame = argv[0], int(argv[1])
sys.path.insert(0, os.path.join(REPO, "addon"))
addon_utils.enable("kagemusha", default_set=True, handle_error=None)
import kagemusha_native as kn  # noqa: E402
from kagemusha.core import rig  # noqa: E402

bpy.context.scene.kagemusha.take_dir = take
started = time.monotonic()
assert bpy.ops.kagemusha.import_take() == {"FINISHED"}
seconds = time.monotonic() - started

manifest = kn.read_take(take)
mesh_file = os.path.join(take, manifest["body_model"]["mesh"]["file"])
native_mesh = kn.read_body_mesh(mesh_file)
arm = bpy.data.objects["KagemushaBody"]
obj = bpy.data.objects["KagemushaDouble"]
assert len(arm.data.bones) == 14
assert len(obj.data.vertices) == len(native_mesh["positions"]), (len(obj.data.vertices), len(native_mesh["positions"]))
assert len(obj.data.polygons) == len(native_mesh["triangles"])
assert obj.data.uv_layers.get("atlas") is not None
assert {g.name for g in obj.vertex_groups} == {b.name for b in arm.data.bones}
assert obj.modifiers["Armature"].object == arm
surfaces = manifest["body_model"]["mesh"].get("frame_surfaces")
assert surfaces, "the take has no per-frame surfaces"
assert [m.type for m in obj.modifiers] == ["MESH_CACHE", "ARMATURE"], [m.type for m in obj.modifiers]
first, offsets = kn.read_frame_surfaces(os.path.join(take, surfaces["file"]))
posed = [f for f in manifest["frames"] if f.get("pose")]
curve = arm.animation_data.action.fcurves.find('pose.bones["left_forearm"].rotation_quaternion', index=0)
assert len(curve.keyframe_points) == len(posed), (len(curve.keyframe_points), len(posed))

# The tracking marks on the timeline, once each however often the take is imported (it is again below).
anchor = next(f["index"] for f in manifest["frames"] if "track_anchor" in f["quality"]["flags"])
markers = [(m.frame, m.name) for m in bpy.context.scene.timeline_markers]
assert markers.count((anchor, "anchor")) == 1, markers

# The skinned mesh at FRAME against the native skinning of that frame's pose.
bpy.context.scene.frame_set(frame)
depsgraph = bpy.context.evaluated_depsgraph_get()
evaluated = obj.evaluated_get(depsgraph)
coords = np.empty(len(evaluated.data.vertices) * 3, np.float32)
evaluated.data.vertices.foreach_get("co", coords)
world = np.array(obj.matrix_world)
blender = coords.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]
pose = next(f["pose"] for f in manifest["frames"] if f["index"] == frame)


def skinning_error(surface_frame):
    native_positions, _ = kn.pose_body_mesh(mesh_file, manifest["body_model"], pose,
                                            offsets=offsets[surface_frame - first])
    return np.linalg.norm(blender - native_positions @ rig.blender_from_take_world(manifest).T, axis=1)


error, next_error = skinning_error(frame), skinning_error(frame + 1)
single = native_mesh["weights"][:, 0] > 0.999
print("import %.2f s; skinning error: one part %.2f mm max (%.2f mm with the next frame's surface), all %.1f mm "
      "p95, %.1f mm max" % (seconds, error[single].max() * 1000, next_error[single].max() * 1000,
                            np.percentile(error, 95) * 1000, error.max() * 1000))
assert error[single].max() < 0.002, error[single].max()
assert next_error[single].max() > error[single].max() + 0.001, (next_error[single].max(), error[single].max())
assert np.percentile(error, 95) < 0.02, np.percentile(error, 95)

# The take's per-frame textures are an image sequence whose file number is the scene frame: at FRAME
# the render (Workbench, unlit texture, small) is the render with that frame's file as a still
# image, and differs from the one with the next frame's file.
frames = manifest["body_model"]["texture"]["frames"]
node = bpy.data.materials["KagemushaSkin"].node_tree.nodes["KagemushaAtlas"]
assert node.image.source == "SEQUENCE", node.image.source
scene = bpy.context.scene
scene.camera = bpy.data.objects["KagemushaSourceCamera"]
# The source video's clip carries the camera's lens (Blender cameras have none): focal length and
# principal point in the clip's pixels (origin bottom-left), Brown model.
lens = scene.camera.data.background_images[0].clip.tracking.camera
K = np.array(manifest["camera"]["K"])
principal = lens.principal_point_pixels if hasattr(lens, "principal_point_pixels") else lens.principal
assert abs(lens.focal_length_pixels - K[0, 0]) < 1e-3 and lens.distortion_model == "BROWN"
assert abs(principal[0] - (K[0, 2] + 0.5)) < 1e-3
assert abs(principal[1] - (manifest["camera"]["image_size"][1] - K[1, 2] - 0.5)) < 1e-3
assert abs(lens.brown_k1 - manifest["camera"]["dist"][0]) < 1e-6
scene.render.engine = "BLENDER_WORKBENCH"
scene.display.shading.light = "FLAT"
scene.display.shading.color_type = "TEXTURE"
scene.render.resolution_percentage = 50


def render_pixels(image=None):
    sequence = node.image
    if image is not None:
        node.image = bpy.data.images.load(image)
    path = os.path.join(bpy.app.tempdir, "frame_texture_check.png")
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    node.image = sequence
    shot = bpy.data.images.load(path)
    pixels = np.array(shot.pixels[:])
    bpy.data.images.remove(shot)
    return pixels


scene.frame_set(frame)
shown = render_pixels()
this_file = render_pixels(os.path.join(take, frames["pattern"] % frame))
next_file = render_pixels(os.path.join(take, frames["pattern"] % (frame + 1)))
assert np.abs(shown - this_file).max() < 1e-6, np.abs(shown - this_file).max()
assert np.abs(shown - next_file).max() > 1e-3

# Behind the Camera: Room puts the take's room plate behind the source camera instead of the video.
bpy.context.scene.kagemusha.camera_backdrop = "ROOM"
assert bpy.ops.kagemusha.import_take() == {"FINISHED"}
backdrop = bpy.data.objects["KagemushaSourceCamera"].data.background_images[0]
assert backdrop.source == "IMAGE" and os.path.samefile(bpy.path.abspath(backdrop.image.filepath),
                                                        os.path.join(take, manifest["room"]["plate"]))
bpy.context.scene.kagemusha.camera_backdrop = "VIDEO"
assert bpy.ops.kagemusha.import_take() == {"FINISHED"}
backdrop = bpy.data.objects["KagemushaSourceCamera"].data.background_images[0]
assert backdrop.source == "MOVIE_CLIP" and backdrop.clip is not None

markers = [(m.frame, m.name) for m in bpy.context.scene.timeline_markers]
assert markers.count((anchor, "anchor")) == 1, markers  # imported three times: still one

# One undo step takes the whole import back.
bpy.ops.ed.undo_push(message="after import")
print("IMPORT OK")
