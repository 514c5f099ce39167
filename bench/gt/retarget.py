"""Retarget BVH motion onto the CMU-MB rig (numpy only, no bpy).

Per rig bone b driven by BVH joint j:
  W_b(t) = C G_j(t) C^T R_ref_b          (world rotation; C = BVH->Blender axes)
where R_ref_b is the rig bone's orientation in the BVH's zero-rotation pose:
the rig's T-pose orientation, swung so that the bone points like the BVH bone
in that zero pose (CMU zero poses have splayed legs, the 3ds Max variant has
hanging arms).  Limb bones are then swung once more so that they point exactly
along the BVH bone at time t (position based), which keeps hands and feet where
the mocap puts them even where the rest poses of the two skeletons differ.
Bones without a BVH counterpart (fingers, toes, the hip joints) follow their
parent rigidly.  Bone lengths stay the rig's; root translation is scaled by the
leg-length ratio.
"""
import numpy as np

from kagemusha.core import bvh as bvhlib  # render_gt.py puts addon/ on sys.path
from geometry import BVH_TO_BLENDER, normalized, swing

# rig bone -> (BVH joint candidates, direction-target candidates or None)
_SIDES = (("Left", "L", "l", "left"), ("Right", "R", "r", "right"))


def _mb_and_3dsmax_map():
    table = {
        "Hips": (["Hips"], None),
        "LowerBack": (["LowerBack", "lowerback"], None),
        "Spine": (["Spine", "Chest"], None),
        "Spine1": (["Spine1", "Chest2"], None),
        "Neck": (["lowerneck", "Neck"], None),  # 3ds Max: lowerneck/Neck = MB Neck/Neck1
        "Neck1": (["Neck1", "Neck"], None),
        "Head": (["Head"], None),
    }
    for side, s, _, _ in _SIDES:
        table.update({
            side + "Shoulder": ([side + "Collar", side + "Shoulder"], None),  # 3ds Max names
            side + "Arm": ([side + "Arm", side + "Shoulder"], [side + "ForeArm", side + "Elbow"]),
            side + "ForeArm": ([side + "ForeArm", side + "Elbow"], [side + "Hand", side + "Wrist"]),
            side + "Hand": ([side + "Hand", side + "Wrist"],
                            [side + "HandIndex1", s + "Fingers", s.lower() + "hand"]),
            side + "UpLeg": ([side + "UpLeg", side + "Hip"], [side + "Leg", side + "Knee"]),
            side + "Leg": ([side + "Leg", side + "Knee"], [side + "Foot", side + "Ankle"]),
            side + "Foot": ([side + "Foot", side + "Ankle"], [side + "ToeBase", side + "Toe"]),
        })
    return table


def _daz_map():
    table = {
        "Hips": (["hip"], None), "LowerBack": (["abdomen"], None), "Spine": (["abdomen"], None),
        "Spine1": (["chest"], None), "Neck": (["neck"], None), "Neck1": (["neck"], None),
        "Head": (["head"], None),
    }
    for side, _, s, _ in _SIDES:
        table.update({
            side + "Shoulder": ([s + "Collar"], None),
            side + "Arm": ([s + "Shldr"], [s + "ForeArm"]),
            side + "ForeArm": ([s + "ForeArm"], [s + "Hand"]),
            side + "Hand": ([s + "Hand"], [s + "Mid1"]),
            side + "UpLeg": ([s + "Thigh"], [s + "Shin"]),
            side + "Leg": ([s + "Shin"], [s + "Foot"]),
            side + "Foot": ([s + "Foot"], [s + "Foot:end"]),
        })
    return table


def bone_map(motion):
    """Resolve the table for this BVH: rig bone -> (joint index, target or None)."""
    names = motion.names()
    table = _daz_map() if "hip" in names and "Hips" not in names else _mb_and_3dsmax_map()
    resolved = {}
    for bone, (joints, targets) in table.items():
        joint = next((n for n in joints if n in names), None)
        if joint is None:
            continue
        target = None
        for candidate in targets or []:
            if candidate.endswith(":end") and candidate[:-4] in names:
                target = candidate
                break
            if candidate in names:
                target = candidate
                break
        resolved[bone] = (names.index(joint), target)
    return resolved


def _target_position(motion, world_rot, world_pos, target):
    """World position of a BVH joint, or of a joint's End Site ("name:end")."""
    if target.endswith(":end"):
        j = motion.index(target[:-4])
        end = motion.joints[j].end_offset
        return world_pos[:, j] + world_rot[:, j] @ (end if end is not None else np.zeros(3))
    return world_pos[:, motion.index(target)]


def zero_pose(motion):
    identity = np.tile(np.eye(3), (1, len(motion.joints), 1, 1))
    return bvhlib.forward_kinematics(motion, identity, np.zeros((1, 3)))


def leg_length_bvh(motion, mapping):
    _, pos = zero_pose(motion)
    total = []
    for side in ("Left", "Right"):
        up, leg = mapping.get(side + "UpLeg"), mapping.get(side + "Leg")
        foot = mapping.get(side + "Foot")
        if up and leg and foot:
            total.append(np.linalg.norm(pos[0, leg[0]] - pos[0, up[0]])
                         + np.linalg.norm(pos[0, foot[0]] - pos[0, leg[0]]))
    if not total:
        raise ValueError("BVH has no recognisable legs")
    return float(np.mean(total))


def reference_rotations(motion, mapping, rig):
    """R_ref_b: rig T-pose orientation swung onto the BVH zero-pose bone direction."""
    zero_rot, zero_pos = zero_pose(motion)
    ref = {}
    for bone, (j, target) in mapping.items():
        t_rot = rig.tpose_rot[bone]
        if target is not None:
            bvh_dir = _target_position(motion, zero_rot, zero_pos, target)[0] - zero_pos[0, j]
            if np.linalg.norm(bvh_dir) > 1e-6:
                t_rot = swing(t_rot[:, 1], BVH_TO_BLENDER @ bvh_dir) @ t_rot
        ref[bone] = t_rot
    return ref


def retarget(motion, rig, times):
    """Armature-space 4x4 pose matrices (n_out, n_bones, 4, 4) for rig.bones."""
    mapping = bone_map(motion)
    local, root = bvhlib.local_transforms(motion)
    local, root = bvhlib.resample(local, root, times)
    world_rot, world_pos = bvhlib.forward_kinematics(motion, local, root)
    scale = rig.leg_length / leg_length_bvh(motion, mapping)
    ref = reference_rotations(motion, mapping, rig)
    C = BVH_TO_BLENDER
    n_out = len(times)
    hips_path = (world_pos[:, mapping["Hips"][0]] @ C.T) * scale
    out = np.zeros((n_out, len(rig.bones), 4, 4))
    index = {b: i for i, b in enumerate(rig.bones)}
    for i, bone in enumerate(rig.bones):
        parent = rig.parents[bone]
        rel = rig.rest_relative[bone]
        if parent is None:
            head = hips_path
        else:
            head = (out[:, index[parent]] @ rel)[:, :3, 3]
        if bone in mapping:
            j, target = mapping[bone]
            rot = np.einsum("ab,nbc,cd,de->nae", C, world_rot[:, j], C.T, ref[bone])
            if target is not None:
                bvh_dir = (_target_position(motion, world_rot, world_pos, target) - world_pos[:, j]) @ C.T
                rot = np.stack([swing(r[:, 1], d) @ r if np.linalg.norm(d) > 1e-9 else r
                                for r, d in zip(rot, bvh_dir)])
        else:
            # follow the parent rigidly with the T-pose relative orientation
            rel_rot = rig.tpose_rot[parent].T @ rig.tpose_rot[bone]
            rot = out[:, index[parent], :3, :3] @ rel_rot
        out[:, i, :3, :3] = rot
        out[:, i, :3, 3] = head
        out[:, i, 3, 3] = 1.0
    return out, scale
