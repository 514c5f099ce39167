"""Write armature-space pose matrices as keyframes and read joints back (bpy)."""
import bpy
import numpy as np
from mathutils import Matrix


def pose_basis(rig, bone, pose, pose_parent):
    """matrix_basis from an armature-space pose matrix (Blender: M = M_p @ rel @ basis)."""
    rel = rig.rest_relative[bone]
    if pose_parent is None:
        return np.linalg.inv(rel) @ pose
    return np.linalg.inv(rel) @ np.linalg.inv(pose_parent) @ pose


def keyframe_poses(arm, rig, poses, first_frame=0):
    """poses: (n_frames, n_bones, 4, 4) in rig.bones order; one key per output frame."""
    index = {b: i for i, b in enumerate(rig.bones)}
    for pb in arm.pose.bones:
        pb.rotation_mode = "QUATERNION"
    for f, frame_poses in enumerate(poses):
        for i, bone in enumerate(rig.bones):
            parent = rig.parents[bone]
            parent_pose = None if parent is None else frame_poses[index[parent]]
            basis = Matrix(pose_basis(rig, bone, frame_poses[i], parent_pose).tolist())
            loc, rot, _ = basis.decompose()
            pb = arm.pose.bones[bone]
            pb.rotation_quaternion = rot
            pb.keyframe_insert("rotation_quaternion", frame=first_frame + f)
            if parent is None:
                pb.location = loc
                pb.keyframe_insert("location", frame=first_frame + f)
    _make_constant(arm)


def _make_constant(obj):
    # Every output frame has its own key: no interpolation between keys is wanted.
    if obj.animation_data and obj.animation_data.action:
        for curve in obj.animation_data.action.fcurves:
            for key in curve.keyframe_points:
                key.interpolation = "CONSTANT"


def joint_positions(arm, bones, tail_joints):
    """World positions of bone heads, plus tails named in tail_joints {name: bone}."""
    world = np.array(arm.matrix_world)
    points = [world @ np.append(np.array(arm.pose.bones[b].head), 1.0) for b in bones]
    points += [world @ np.append(np.array(arm.pose.bones[b].tail), 1.0) for b in tail_joints.values()]
    return np.array(points)[:, :3]


def lowest_vertex_z(obj):
    """Lowest world z of the evaluated (deformed) mesh at the current frame."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    evaluated.to_mesh_clear()
    co = co.reshape(-1, 3) @ np.array(obj.matrix_world)[:3, :3].T + np.array(obj.matrix_world)[:3, 3]
    return float(co[:, 2].min())
