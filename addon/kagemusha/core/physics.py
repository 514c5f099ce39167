"""Plain-Python side of the physics re-simulation: retiming a motion and measuring what changed.

The simulation itself is native (kagemusha_native.simulate_motion, MuJoCo).
"""
import numpy as np

from . import bvh, double, rig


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


def summary(result):
    """Measures of a simulation from kagemusha_native.simulate_motion's per-frame diagnostics: joint
    error against the input (mean of the 14 joints), trunk lean (degrees, + forwards) and pelvis
    height above the floor, for the input and the simulated motion."""
    errors = np.asarray(result["joint_error_mm"], float)

    def mean(key, digits):
        return round(float(np.mean(result[key])), digits)

    return {"joint_error_mm_mean": round(float(errors.mean()), 2),
            "joint_error_mm_p95": round(float(np.percentile(errors, 95)), 2),
            "trunk_lean_deg_reference": mean("reference_trunk_lean_deg", 2),
            "trunk_lean_deg": mean("trunk_lean_deg", 2),
            "pelvis_height_m_reference": mean("reference_pelvis_height_m", 4),
            "pelvis_height_m": mean("pelvis_height_m", 4),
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
            grips = [joints[w] + 0.25 * hand_length * rig.unit(joints[w] - joints[e]) for w, e in ((4, 3), (7, 6))]
            size = np.array([max(np.linalg.norm(grips[0] - grips[1]), 0.1 * height), 0.14 * height, 0.14 * height])
            centre = 0.5 * (grips[0] + grips[1])
        frames.append(frame["index"])
        locations.append(centre)
        rotations.append(R)
    return {"site": site, "size": size, "frames": np.array(frames, float), "locations": np.array(locations),
            "rotations": np.array(rotations), "kg": float(stage["settings"]["load_kg"])}

