"""The motion operators inside a real Blender (run by tests/test_motion.py).

    blender -b --factory-startup --python-exit-code 1 --python tests/blender/motion_ops.py -- TAKE EDITED BVH RETARGETED

TAKE is a captured take, EDITED the same take after `./kagemusha edit`, RETARGETED
after `./kagemusha retarget --bvh BVH`. Checks, after Import Take as Double:
* Apply Pose Edit with the library pose of the edit file puts the captured
  action on the NLA track "KM Capture" (untouched) and a Combine strip above it,
  and the evaluated bones then stand where EDITED's poses put the joints (<= 2 mm);
* Retarget BVH reads the clip with Blender's own importer and gives the same
  motion as the headless command (joints within 5 mm), as a Replace strip,
  and leaves no imported BVH armature behind;
* Simulate (20 kg on the back) adds its Replace strip on "KM Physics".
Prints "MOTION OK".
"""
import json
import os
import sys

import addon_utils
import bpy
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
take, edited_take, bvh_path, retargeted_take = sys.argv[sys.argv.index("--") + 1:][:4]
sys.path.insert(0, os.path.join(REPO, "addon"))
addon_utils.enable("kagemusha", default_set=True, handle_error=None)
import kagemusha_native as kn  # noqa: E402
from kagemusha.core import rig  # noqa: E402

JOINT_BONES = {"LeftArm": ("left_upper_arm", "head"), "LeftForeArm": ("left_forearm", "head"),
               "LeftHand": ("left_hand", "head"), "RightHand": ("right_hand", "head"),
               "LeftLeg": ("left_shin", "head"), "LeftFoot": ("left_foot", "head"),
               "RightLeg": ("right_shin", "head"), "RightFoot": ("right_foot", "head")}


def bone_joints(armature, frame):
    """World positions of some CMU joints from the evaluated armature at `frame`."""
    bpy.context.scene.frame_set(frame)
    out = {}
    for joint, (bone, end) in JOINT_BONES.items():
        pose_bone = armature.pose.bones[bone]
        out[joint] = np.array(armature.matrix_world @ getattr(pose_bone, end))
    return out


def model_joints(manifest, frame):
    pose = next(f["pose"] for f in manifest["frames"] if f["index"] == frame)
    names = kn.cmu_joint_names()
    joints = np.array(kn.model_joints(pose, manifest["body_model"])) @ rig.blender_from_take_world(manifest).T
    return {name: joints[names.index(name)] for name in JOINT_BONES}


def worst_mm(a, b):
    return max(np.linalg.norm(a[k] - b[k]) for k in a) * 1000


settings = bpy.context.scene.kagemusha
settings.take_dir = take
assert bpy.ops.kagemusha.import_take() == {"FINISHED"}
armature = bpy.data.objects["KagemushaBody"]
captured_action = armature.animation_data.action
manifest = kn.read_take(take)

# --- a library pose as an NLA layer --------------------------------------------------
edited = kn.read_take(edited_take)
edit_stage = next(s for s in edited["stages"] if s["name"] == "edit")
edit_file = json.load(open(edit_stage["settings"]["edits"]))
edit = edit_file["edits"][0]
settings.edit_pose = edit["pose"]
settings.edit_first, settings.edit_last = edit["frames"]
settings.edit_blend_frames = edit.get("blend_frames", 0)
assert bpy.ops.kagemusha.apply_edits() == {"FINISHED"}
tracks = armature.animation_data.nla_tracks
assert [t.name for t in tracks] == ["KM Capture", "KM Edits"], [t.name for t in tracks]
assert tracks["KM Capture"].strips[0].action == captured_action
assert tracks["KM Edits"].strips[0].blend_type == "COMBINE"
inside = (edit["frames"][0] + edit["frames"][1]) // 2
outside = manifest["frames"][0]["index"]
error_inside = worst_mm(bone_joints(armature, inside), model_joints(edited, inside))
error_outside = worst_mm(bone_joints(armature, outside), model_joints(manifest, outside))
assert error_inside < 2.0, error_inside
assert error_outside < 2.0, error_outside
moved = worst_mm(model_joints(edited, inside), model_joints(manifest, inside))
assert moved > 200, moved  # the edit does change the pose there
print("edit layer: %.2f mm inside, %.2f mm outside the edit (the edit moves joints %.0f mm)"
      % (error_inside, error_outside, moved))

# --- another person's motion through Blender's BVH importer ------------------------------------
objects_before = len(bpy.data.objects)
settings.bvh_path = bvh_path
assert bpy.ops.kagemusha.retarget_bvh() == {"FINISHED"}
assert len(bpy.data.objects) == objects_before, "the imported BVH armature was left behind"
strip = tracks["KM Retarget"].strips[0]
assert strip.blend_type == "REPLACE"
tracks["KM Edits"].mute = True
camera = bpy.data.objects["KagemushaSourceCamera"].data
assert camera.show_background_images and camera.background_images[0].clip is not None  # the captured video
retargeted = kn.read_take(retargeted_take)
errors = [worst_mm(bone_joints(armature, f), model_joints(retargeted, f))
          for f in range(0, len(retargeted["frames"]), 10)]
print("retarget via Blender's importer vs headless: worst %.2f mm over %d frames" % (max(errors), len(errors)))
assert max(errors) < 5.0, errors
# --- a retargeted take imports as a double of its own, without a video behind the camera: ------
# --- the room without the person is there instead -----------------------------------------------
movie_clips = len(bpy.data.movieclips)
settings.take_dir = retargeted_take
assert bpy.ops.kagemusha.import_take() == {"FINISHED"}
assert len(bpy.data.movieclips) == movie_clips
assert retargeted.get("room"), "the retargeted take carries its person's room"
assert camera.show_background_images and camera.background_images[0].source == "IMAGE"
assert os.path.samefile(bpy.path.abspath(camera.background_images[0].image.filepath),
                        os.path.join(retargeted_take, retargeted["room"]["plate"]))
armature = bpy.data.objects["KagemushaBody"]
# --- physics: the operator runs the native simulation (blocking under -b) ----------------------
settings.load_kg = 20.0
settings.load_site = "back"
assert bpy.ops.kagemusha.simulate() == {"FINISHED"}
tracks = armature.animation_data.nla_tracks
assert [t.name for t in tracks] == ["KM Capture", "KM Physics"], [t.name for t in tracks]
physics = tracks["KM Physics"].strips[0]
assert physics.blend_type == "REPLACE" and physics.action.name == "KM Physics"
print("physics strip: %d..%d" % tuple(physics.action.frame_range))
print("MOTION OK")
