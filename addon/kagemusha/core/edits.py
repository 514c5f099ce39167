"""Joint-angle edits layered over a captured motion (plain Python).

An edit file (docs/motion.md, "Edit files"):

    {"format": "kagemusha-edits", "format_version": 1,
     "edits": [{"pose": "kneeling_left_hand_raised", "frames": [30, 90], "blend_frames": 10, "weight": 1.0},
               {"offsets_deg": {"head": [20, 0, 0]}, "frames": [0, 47]}]}

A `pose` (a name from the pose library, or an inline {"joints_deg": {...}, "ground": bool}) turns the
parts it lists towards its joint angles; `offsets_deg` adds rotations on top of the captured ones. Each
edit fades in and out over `blend_frames` at the ends of its `frames` range (take frame numbers,
inclusive; default: the whole take), scaled by `weight`. Joints are kept within their anatomical
limits. The captured take is never changed: headless, a new take is written; in Blender the same
result is an NLA strip over the captured action (blender/motion_ops.py).
"""
import json
import os

import numpy as np

from . import rig
from .json_files import load_json

FORMAT = "kagemusha-edits"
FORMAT_VERSION = 1
LIBRARY_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "poses",
                            "library.json")
GROUND_JOINTS = ("LeftLeg", "LeftFoot", "RightLeg", "RightFoot")   # knees and ankles


class EditError(ValueError):
    pass


def pose_library():
    with open(LIBRARY_PATH, "r", encoding="utf-8") as handle:
        return json.load(handle)["poses"]


def load_edits(path):
    return validate_edits(load_json(path, "edit file", EditError), path)


def validate_edits(data, origin="edits"):
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise EditError(f'{origin}: field \'format\': expected "{FORMAT}"')
    if not isinstance(data.get("format_version"), int) or data["format_version"] > FORMAT_VERSION:
        raise EditError(f"{origin}: field 'format_version': must be an integer up to {FORMAT_VERSION}")
    edits = data.get("edits")
    if not isinstance(edits, list) or not edits:
        raise EditError(f"{origin}: field 'edits': expected a non-empty list")
    library = pose_library()
    return [_validated_edit(edit, f"{origin}: field 'edits[{i}]", library) for i, edit in enumerate(edits)]


def _validated_edit(edit, where, library):
    if not isinstance(edit, dict):
        raise EditError(where + "': expected an object")
    out = {"frames": edit.get("frames"), "blend_frames": edit.get("blend_frames", 0),
           "weight": edit.get("weight", 1.0), "joints": {}, "offsets": {}, "ground": False,
           "name": edit.get("pose") if isinstance(edit.get("pose"), str) else edit.get("name", "edit")}
    if out["frames"] is not None and not (isinstance(out["frames"], list) and len(out["frames"]) == 2
                                          and all(isinstance(f, int) for f in out["frames"])
                                          and out["frames"][0] <= out["frames"][1]):
        raise EditError(where + ".frames': expected [first, last] frame numbers, first <= last")
    if not isinstance(out["blend_frames"], int) or out["blend_frames"] < 0:
        raise EditError(where + ".blend_frames': expected a whole number >= 0")
    if not isinstance(out["weight"], (int, float)) or not 0.0 <= out["weight"] <= 1.0:
        raise EditError(where + ".weight': expected a number in 0..1")
    pose = edit.get("pose")
    if isinstance(pose, str):
        if pose not in library:
            raise EditError(where + f".pose': unknown pose '{pose}'; the library has: " + ", ".join(sorted(library)))
        pose = library[pose]
    if pose is not None:
        if not isinstance(pose, dict) or not isinstance(pose.get("joints_deg"), dict):
            raise EditError(where + ".pose': expected a library name or {\"joints_deg\": {...}}")
        out["joints"] = _radians(pose["joints_deg"], where + ".pose.joints_deg")
        out["ground"] = bool(pose.get("ground", False))
    if "offsets_deg" in edit:
        out["offsets"] = _radians(edit["offsets_deg"], where + ".offsets_deg")
    if not out["joints"] and not out["offsets"]:
        raise EditError(where + "': give a 'pose' or 'offsets_deg'")
    return out


def _radians(table, where):
    parts = set(rig.PART_NAMES)
    out = {}
    for part, value in table.items():
        if part not in parts or part == "torso":
            raise EditError(f"{where}': unknown or unmovable part '{part}' (parts: "
                            + ", ".join(p for p in rig.PART_NAMES if p != "torso") + ")")
        if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) for v in value)):
            raise EditError(f"{where}.{part}': expected [x, y, z] degrees")
        out[part] = np.radians(np.asarray(value, float))
    return out


def edit_weight(edit, frame, first_frame, last_frame):
    """0..1: how much of `edit` applies at `frame` (fading over blend_frames at its ends)."""
    a, b = edit["frames"] if edit["frames"] is not None else (first_frame, last_frame)
    if frame < a or frame > b:
        return 0.0
    blend = edit["blend_frames"]
    if blend == 0:
        return edit["weight"]
    ramp = min(frame - a + 1, b - frame + 1, blend + 1) / (blend + 1)
    return edit["weight"] * ramp


def apply_to_pose(native, shape, pose, edits_with_weights, up):
    """One frame: the captured pose with the weighted edits on top, limits kept, grounded."""
    joints = {part: rig.rotation_matrix(v) for part, v in pose["joints"].items()}
    grounded = 0.0
    for edit, w in edits_with_weights:
        if w <= 0.0:
            continue
        for part, target in edit["joints"].items():
            current = joints.get(part, np.eye(3))
            joints[part] = current @ rig.rotation_matrix(w * rig.rotation_vector(current.T @ rig.rotation_matrix(target)))
        for part, offset in edit["offsets"].items():
            joints[part] = joints.get(part, np.eye(3)) @ rig.rotation_matrix(w * offset)
        if edit["ground"]:
            grounded = max(grounded, w)
    edited = dict(pose, joints={part: list(rig.rotation_vector(R)) for part, R in joints.items()})
    edited = native.clamp_pose_to_limits(edited)
    if grounded > 0.0:
        edited["root_position"] = list(np.asarray(edited["root_position"], float)
                                       + grounded * _ground_shift(native, shape, pose, edited, up) * up)
    return edited


def _ground_shift(native, shape, before, after, up):
    """Along `up`: what keeps the lowest knee or ankle as high as the capture had it."""
    names = native.cmu_joint_names()
    picks = [names.index(n) for n in GROUND_JOINTS]
    low = lambda pose: min(np.asarray(native.model_joints(pose, shape), float)[picks] @ up)  # noqa: E731
    return low(before) - low(after)


def apply_edits(native, manifest, edits, up):
    """{frame index: edited pose} for every posed frame that an edit touches."""
    shape = manifest["body_model"]
    posed = [f for f in manifest["frames"] if f.get("pose")]
    if not posed:
        raise EditError("the take has no poses to edit: run './kagemusha capture' first")
    first, last = posed[0]["index"], posed[-1]["index"]
    out = {}
    for frame in posed:
        weighted = [(e, edit_weight(e, frame["index"], first, last)) for e in edits]
        if any(w > 0 for _, w in weighted):
            out[frame["index"]] = apply_to_pose(native, shape, frame["pose"], weighted, up)
    if not out:
        raise EditError(f"no edit touches the take's frames {first}..{last}: check the edits' 'frames'")
    return out


# --- the same edit as a layer over the captured Action (Blender's NLA "Combine") --------

def delta_keys(captured_keys, captured_locations, edited_keys, edited_locations):
    """Per bone the rotation that turns the captured key into the edited one, q_c^-1 q_e
    (w x y z), and the torso's location offset: what an NLA strip in Combine mode adds on
    top of the captured motion (Blender multiplies quaternions and adds locations there)."""
    deltas = {}
    for bone, (frames, q_captured) in captured_keys.items():
        frames_edited, q_edited = edited_keys[bone]
        if not np.array_equal(frames, frames_edited):
            raise EditError("captured and edited motions have different frames")
        q = quaternion_multiply(quaternion_conjugate(q_captured), q_edited)
        q *= np.where(q[:, :1] < 0, -1.0, 1.0)   # the short way round (w >= 0)
        deltas[bone] = (frames, q)
    return deltas, np.asarray(edited_locations, float) - np.asarray(captured_locations, float)


def quaternion_conjugate(q):
    return np.asarray(q, float) * np.array([1.0, -1.0, -1.0, -1.0])


def quaternion_multiply(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)
