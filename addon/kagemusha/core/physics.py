"""Plain-Python side of the physics re-simulation: retiming a motion and measuring what changed.

The simulation itself is native (kagemusha_native.simulate_motion, MuJoCo).
"""
import numpy as np

from . import bvh, double, rig

HIPS, NECK = (8, 11), 1   # CMU joint indices: the hip joints, the neck


def resample_poses(poses, speed):
    """The motion played `speed` times faster (fewer frames), interpolated between poses."""
    count = max(2, int(round((len(poses) - 1) / speed)) + 1)
    times = np.minimum(np.arange(count) * speed, len(poses) - 1)
    lo = np.floor(times).astype(int)
    hi = np.minimum(lo + 1, len(poses) - 1)
    frac = times - lo
    return [_blend(poses[a], poses[b], w) for a, b, w in zip(lo, hi, frac)]


def _blend(a, b, w):
    def slerp(u, v):
        q = bvh.slerp(double.quaternion_wxyz(rig.rotation_matrix(u)), double.quaternion_wxyz(rig.rotation_matrix(v)), w)
        return list(rig.rotation_vector(bvh.quaternion_to_matrix(q)))
    return {"root_position": list((1 - w) * np.asarray(a["root_position"], float) + w * np.asarray(b["root_position"], float)),
            "root_rotation": slerp(a["root_rotation"], b["root_rotation"]),
            "joints": {part: slerp(a["joints"].get(part, (0, 0, 0)), b["joints"].get(part, (0, 0, 0)))
                       for part in set(a["joints"]) | set(b["joints"])}}


def trunk_lean_deg(native, shape, poses, up):
    """Per frame: the hips-to-neck axis's tilt from `up`, degrees, + forwards (where the torso faces)."""
    out = []
    for pose in poses:
        joints = np.asarray(native.model_joints(pose, shape), float)
        axis = joints[NECK] - 0.5 * (joints[HIPS[0]] + joints[HIPS[1]])
        forward = rig.rotation_matrix(pose["root_rotation"])[:, 2]
        forward = forward - (forward @ up) * up
        forward /= max(np.linalg.norm(forward), 1e-12)
        out.append(np.degrees(np.arctan2(axis @ forward, axis @ up)))
    return np.array(out)


def pelvis_height_m(native, shape, poses, up):
    return np.array([0.5 * (np.asarray(native.model_joints(p, shape), float)[list(HIPS)].sum(axis=0)) @ up
                     for p in poses])


def joint_error_mm(native, shape, a, b):
    """Per frame: mean distance of the 14 joints between two motions, mm."""
    return np.array([np.linalg.norm(np.subtract(native.model_joints(p, shape), native.model_joints(q, shape)),
                                    axis=1).mean() * 1000 for p, q in zip(a, b)])


def summary(native, shape, reference, simulated, placement, result):
    up = placement.up
    lean_ref, lean_sim = trunk_lean_deg(native, shape, reference, up), trunk_lean_deg(native, shape, simulated, up)
    pelvis_ref, pelvis_sim = pelvis_height_m(native, shape, reference, up), pelvis_height_m(native, shape, simulated, up)
    errors = joint_error_mm(native, shape, reference, simulated)
    return {"joint_error_mm_mean": round(float(errors.mean()), 2),
            "joint_error_mm_p95": round(float(np.percentile(errors, 95)), 2),
            "trunk_lean_deg_reference": round(float(lean_ref.mean()), 2),
            "trunk_lean_deg": round(float(lean_sim.mean()), 2),
            "pelvis_height_m_reference": round(float(pelvis_ref.mean()), 4),
            "pelvis_height_m": round(float(pelvis_sim.mean()), 4),
            "masses_kg": result.get("masses_kg", {}),
            "mean_assist_force_n": result.get("mean_assist_force_n"),
            "simulation_seconds": round(float(result.get("seconds", 0.0)), 2)}


def carried_load(native, manifest):
    """The load of a simulated take, as a box to show in Blender, or None.

    {"site", "size" (3, metres: across, up, front-to-back), "frames", "locations" (n x 3) and
    "rotations" (n x 3 x 3, box axes = the torso's) in the take's world}. Same box and place as
    the simulation's (native/src/motion/physics.cpp): between the hands' grips, or against the
    upper back."""
    stage = next((s for s in manifest.get("stages", []) if s["name"] == "simulate"), None)
    if not stage or not stage["settings"].get("load_kg"):
        return None
    shape = manifest["body_model"]
    height = float(shape["height"])
    bones = {b["name"]: b for b in native.body_rest_bones(shape)}
    torso_length = float(np.linalg.norm(np.subtract(bones["torso"]["tail"], bones["torso"]["head"])))
    torso_depth = float(shape["parts"]["torso"]["radius_z"])
    hand_length = float(np.linalg.norm(np.subtract(bones["left_hand"]["tail"], bones["left_hand"]["head"])))
    site = stage["settings"].get("load_site", "hands")
    frames, locations, rotations = [], [], []
    for frame in manifest["frames"]:
        pose = frame.get("pose")
        if not pose:
            continue
        R = rig.rotation_matrix(pose["root_rotation"])
        if site == "back":
            size = np.array([0.18, 0.24, 0.10]) * height
            centre = np.asarray(pose["root_position"], float) + R @ [0.0, 0.62 * torso_length,
                                                                     -(torso_depth + size[2] / 2)]
        else:
            joints = np.asarray(native.model_joints(pose, shape), float)
            grips = [joints[w] + 0.25 * hand_length * _unit(joints[w] - joints[e]) for w, e in ((4, 3), (7, 6))]
            size = np.array([max(np.linalg.norm(grips[0] - grips[1]), 0.1 * height), 0.14 * height, 0.14 * height])
            centre = 0.5 * (grips[0] + grips[1])
        frames.append(frame["index"])
        locations.append(centre)
        rotations.append(R)
    return {"site": site, "size": size, "frames": np.array(frames, float), "locations": np.array(locations),
            "rotations": np.array(rotations), "kg": float(stage["settings"]["load_kg"])}


def _unit(v):
    return v / max(np.linalg.norm(v), 1e-12)
