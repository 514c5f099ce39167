"""Manual initial pose inside a real Blender (run by tests/test_initial_pose.py).

    blender -b --factory-startup --python-exit-code 1 --python tests/blender/manual_init.py -- TAKE FRAME

Enables the add-on from the source checkout, adds the body model for FRAME of
TAKE (which has a pose there), checks the posed armature's joints against the
native model's joints of that pose, bends the left elbow and the root by hand,
stores the pose with "Use as Initial Pose", and checks the take now holds that
pose (joints within 1 mm of the armature). Prints "MANUAL OK" at the end.
"""
import os
import sys

import addon_utils
import bpy
import numpy as np
from mathutils import Quaternion, Vector

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
argv = sys.argv[sys.argv.index("--") + 1:]
take, frame = argv[0], int(argv[1])
sys.path.insert(0, os.path.join(REPO, "addon"))
addon_utils.enable("kagemusha", default_set=True, handle_error=None)
import kagemusha_native as kn  # noqa: E402  (found by the add-on's loader)

# Bone heads that are the CMU joints of the native model.
JOINT_OF_BONE = {"left_upper_arm": "LeftArm", "left_forearm": "LeftForeArm", "left_hand": "LeftHand",
                 "right_upper_arm": "RightArm", "right_forearm": "RightForeArm", "right_hand": "RightHand",
                 "left_thigh": "LeftUpLeg", "left_shin": "LeftLeg", "left_foot": "LeftFoot",
                 "right_thigh": "RightUpLeg", "right_shin": "RightLeg", "right_foot": "RightFoot"}


def joint_gap(obj, pose, shape):
    names = kn.cmu_joint_names()
    joints = dict(zip(names, np.array(kn.model_joints(pose, shape))))
    bpy.context.view_layer.update()
    gaps = [np.linalg.norm(np.array(obj.matrix_world @ obj.pose.bones[b].head) - joints[j])
            for b, j in JOINT_OF_BONE.items()]
    return max(gaps)


scene = bpy.context.scene
scene.kagemusha.take_dir = take
scene.frame_set(frame)
assert bpy.ops.kagemusha.add_body_model() == {"FINISHED"}
obj = bpy.data.objects["KagemushaBody"]
manifest = kn.read_take(take)
record = next(f for f in manifest["frames"] if f["index"] == frame)
gap = joint_gap(obj, record["pose"], manifest["body_model"])
print("MANUAL armature vs model joints: %.6f m" % gap)
assert gap < 1e-3, gap
assert scene.camera is not None and scene.camera.name == "KagemushaSourceCamera"

# The user's corrections: bend the left elbow and move the body.
elbow = obj.pose.bones["left_forearm"]
elbow.rotation_quaternion = Quaternion(Vector((1.0, 0.0, 0.0)), -1.2) @ elbow.rotation_quaternion
obj.pose.bones["torso"].location += Vector((0.05, 0.0, 0.02))
assert bpy.ops.kagemusha.use_initial_pose() == {"FINISHED"}

manifest = kn.read_take(take)
record = next(f for f in manifest["frames"] if f["index"] == frame)
assert record["pose"]["source"] == "manual", record["pose"]
assert "init_manual" in record["quality"]["flags"], record["quality"]
gap = joint_gap(obj, record["pose"], manifest["body_model"])
print("MANUAL stored pose vs armature joints: %.6f m" % gap)
assert gap < 1e-3, gap
assert kn.validate_take(take) == []
print("MANUAL OK")
