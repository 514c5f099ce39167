"""Recorded motion of another person: a BVH clip as joint tracks for retargeting.

Both ways into retargeting end here: the command line reads the BVH with
kagemusha.core.bvh, the Blender operator with Blender's own importer and
samples the armature (blender/motion_ops.py); either gives a MocapClip.
"""
import os
from dataclasses import dataclass, field

import numpy as np

from . import bvh, skeletons


class MocapError(ValueError):
    pass


@dataclass
class MocapClip:
    path: str
    fps: float
    mapping: dict
    joints: np.ndarray            # (F,14,3) CMU joints, source units and axes
    toes: np.ndarray              # (F,2,3) left, right
    # Per body part (F,3,3) world rotations in the source axes; only from the
    # BVH reader (the naive rotation-copy baseline needs them).
    rotations: dict = field(default_factory=dict)
    zero_joints: np.ndarray = None   # (14,3) joints with all rotations zero (BVH reader only)
    zero_toes: np.ndarray = None     # (2,3)
    zero_directions: dict = field(default_factory=dict)   # part -> bone direction with all rotations zero

    @property
    def frames(self):
        return len(self.joints)


def load_bvh(path, fps=None, mapping=None, first=0, stop=None):
    """Read PATH, resample it to `fps` (default: its own) and pick the mapped joints."""
    if not os.path.isfile(path):
        raise MocapError(f"{path}: BVH file not found")
    try:
        motion = bvh.load(path)
    except (ValueError, IndexError) as error:
        raise MocapError(f"{path}: not a readable BVH file ({error})") from None
    if len(motion.frames) < 2:
        raise MocapError(f"{path}: the BVH holds {len(motion.frames)} frame(s); retargeting needs at least 2")
    if not motion.frame_time > 0:
        raise MocapError(f"{path}: 'Frame Time' must be positive")
    mapping = mapping or skeletons.detect_map(motion.names())
    skeletons.check_map_fits(mapping, motion.names())
    stop = len(motion.frames) if stop is None else min(stop, len(motion.frames))
    out_fps = fps or motion.fps
    times = bvh.source_times(first, stop - 1, motion.fps, out_fps)
    local, root = bvh.resample(*bvh.local_transforms(motion), times)
    world_rot, world_pos = bvh.forward_kinematics(motion, local, root)
    positions = _position_lookup(motion, world_rot, world_pos)
    tracks = skeletons.source_tracks(mapping, positions)
    clip = MocapClip(path, out_fps, mapping, tracks["joints"], tracks["toes"])
    zero_rot, zero_pos = bvh.forward_kinematics(motion, np.tile(np.eye(3), (1, len(motion.joints), 1, 1)),
                                                np.zeros((1, 3)))
    zero_positions = _position_lookup(motion, zero_rot, zero_pos)
    zero = skeletons.source_tracks(mapping, zero_positions)
    for part, joint in mapping.get("rotations", {}).items():
        clip.rotations[part] = world_rot[:, motion.index(joint)]
    clip.zero_joints, clip.zero_toes = zero["joints"][0], zero["toes"][0]
    clip.zero_directions = part_directions(clip.zero_joints, clip.zero_toes)
    return clip


def _position_lookup(motion, world_rot, world_pos):
    def positions(name):
        if name.endswith(":end"):
            j = motion.index(name[:-4])
            end = motion.joints[j].end_offset
            return world_pos[:, j] + world_rot[:, j] @ (end if end is not None else np.zeros(3))
        return world_pos[:, motion.index(name)]
    return positions


# Each body part as the CMU joints it runs between ("hips": the two hip joints' mid-point).
PART_ENDS = {
    "torso": ("hips", "Neck"), "head": ("Neck", "Head"),
    "left_upper_arm": ("LeftArm", "LeftForeArm"), "left_forearm": ("LeftForeArm", "LeftHand"),
    "right_upper_arm": ("RightArm", "RightForeArm"), "right_forearm": ("RightForeArm", "RightHand"),
    "left_thigh": ("LeftUpLeg", "LeftLeg"), "left_shin": ("LeftLeg", "LeftFoot"),
    "right_thigh": ("RightUpLeg", "RightLeg"), "right_shin": ("RightLeg", "RightFoot"),
    "left_foot": ("LeftFoot", "left_toe"), "right_foot": ("RightFoot", "right_toe"),
    "left_hand": ("LeftForeArm", "LeftHand"), "right_hand": ("RightForeArm", "RightHand"),
}


def named_points(joints, toes):
    """{name: (...,3)} for the CMU joints, 'hips' and the toes of one pose or a track."""
    points = {name: joints[..., i, :] for i, name in enumerate(skeletons.CMU_JOINTS)}
    points["hips"] = 0.5 * (points["LeftUpLeg"] + points["RightUpLeg"])
    points["left_toe"], points["right_toe"] = toes[..., 0, :], toes[..., 1, :]
    return points


def part_directions(joints, toes):
    points = named_points(joints, toes)
    out = {}
    for part, (a, b) in PART_ENDS.items():
        d = points[b] - points[a]
        out[part] = d / max(np.linalg.norm(d), 1e-12)
    return out


def bvh_frame_time(path):
    """Seconds per frame from a BVH header (for the Blender importer, which does not keep it)."""
    with open(path, "r", encoding="utf-8", errors="replace") as handle:
        for line in handle:
            if line.strip().lower().startswith("frame time:"):
                try:
                    value = float(line.split(":", 1)[1])
                except ValueError:
                    break
                if value > 0:
                    return value
                break
    raise MocapError(f"{path}: no valid 'Frame Time:' line in the BVH header")
