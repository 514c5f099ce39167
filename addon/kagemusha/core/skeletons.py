"""Skeleton maps: which joints of a mocap skeleton stand for the body model's.

A map is a small JSON file (docs/motion.md, "Skeleton maps"):

    {"format": "kagemusha-skeleton-map", "format_version": 1, "name": "...",
     "detect": [joint names that identify the skeleton],
     "unit_m": metres per BVH unit,
     "joints": {CMU joint name: source joint, ... all 14},
     "toes": {"left": source joint, "right": source joint},
     "rotations": {body part: source joint whose rotation turns it, ...}}

A source joint is a joint name, or "NAME:end" for the end site below NAME.
The maps for the CMU conversions and the iClone motion dummy ship in
kagemusha/data/skeletons; users write their own for other skeletons.
"""
import glob
import os

import numpy as np

from .json_files import load_json

FORMAT = "kagemusha-skeleton-map"
FORMAT_VERSION = 1
CMU_JOINTS = ("Head", "Neck", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand",
              "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")
BUILTIN_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "skeletons")


class SkeletonMapError(ValueError):
    pass


def load_map(path):
    return validate_map(load_json(path, "skeleton map", SkeletonMapError), path)


def validate_map(data, origin):
    def fail(field, problem):
        raise SkeletonMapError(f"{origin}: field '{field}': {problem}")

    if not isinstance(data, dict) or data.get("format") != FORMAT:
        fail("format", f'expected "{FORMAT}"')
    if not isinstance(data.get("format_version"), int) or data["format_version"] > FORMAT_VERSION:
        fail("format_version", f"must be an integer up to {FORMAT_VERSION}")
    unit = data.get("unit_m")
    if not isinstance(unit, (int, float)) or not unit > 0:
        fail("unit_m", "must be a positive number (metres per BVH unit)")
    joints = data.get("joints")
    if not isinstance(joints, dict):
        fail("joints", "expected an object {CMU joint: source joint}")
    missing = [name for name in CMU_JOINTS if not isinstance(joints.get(name), str)]
    if missing:
        fail("joints", "missing " + ", ".join(missing))
    toes = data.get("toes", {})
    if not isinstance(toes, dict) or any(not isinstance(toes.get(s), str) for s in ("left", "right")):
        fail("toes", 'expected {"left": joint, "right": joint}')
    if not isinstance(data.get("detect", []), list):
        fail("detect", "expected a list of joint names")
    if not isinstance(data.get("rotations", {}), dict):
        fail("rotations", "expected an object {body part: source joint}")
    data.setdefault("name", os.path.splitext(os.path.basename(str(origin)))[0])
    return data


def builtin_maps():
    return [load_map(path) for path in sorted(glob.glob(os.path.join(BUILTIN_DIR, "*.json")))]


def detect_map(joint_names):
    """The shipped map whose detect joints (and mapped joints) the skeleton has."""
    names = set(joint_names)
    for candidate in builtin_maps():
        needed = set(candidate.get("detect", [])) | {_base(j) for j in candidate["joints"].values()}
        if needed <= names:
            return candidate
    raise SkeletonMapError(
        "no shipped skeleton map fits this skeleton (joints: " + ", ".join(sorted(names)[:12]) +
        ", ...); write one for it (docs/motion.md, 'Skeleton maps') and pass it with --mapping")


def check_map_fits(mapping, joint_names):
    names = set(joint_names)
    wanted = list(mapping["joints"].values()) + [mapping["toes"]["left"], mapping["toes"]["right"]]
    absent = sorted({_base(j) for j in wanted} - names)
    if absent:
        raise SkeletonMapError(f"skeleton map '{mapping['name']}' names joints this skeleton lacks: "
                               + ", ".join(absent))


def _base(source_joint):
    return source_joint[:-4] if source_joint.endswith(":end") else source_joint


def source_tracks(mapping, positions):
    """{"joints": (F,14,3), "toes": (F,2,3)} in the source's units and axes.

    `positions(name)` returns the (F,3) track of a joint, or of its end site
    for "NAME:end"."""
    joints = np.stack([positions(mapping["joints"][name]) for name in CMU_JOINTS], axis=1)
    toes = np.stack([positions(mapping["toes"][side]) for side in ("left", "right")], axis=1)
    return {"joints": joints, "toes": toes}
