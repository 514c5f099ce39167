"""Pose-accuracy measures shared by the benchmarks and the tests (plain numpy, no bpy).

Joints are (N, 3) arrays in metres, named by the 14 CMU joints of
``kagemusha_native.cmu_joint_names()``; the root is the mid-point of the hips.
"""
import numpy as np

HIPS = ("LeftUpLeg", "RightUpLeg")
SHOULDERS = ("LeftArm", "RightArm")


def select_joints(frame, names, wanted):
    """Rows of ``frame`` (one ground-truth frame, joints x 3) for the ``wanted`` names, in that order."""
    lookup = {n: i for i, n in enumerate(names)}
    missing = [w for w in wanted if w not in lookup]
    if missing:
        raise KeyError("ground truth has no joints %s" % ", ".join(missing))
    return np.asarray(frame, dtype=float)[[lookup[w] for w in wanted]]


def root_of(joints, names):
    """The mid-point of the hips."""
    return np.asarray(joints, float)[[names.index(h) for h in HIPS]].mean(axis=0)


def aligned_joint_differences(estimate, truth, names=None):
    """Per-joint estimate minus truth (N x 3) after moving both roots to the origin and scaling the
    estimate (least squares).

    A single camera cannot tell a small near person from a large far one, so
    scale and root position are aligned; the orientation is not (flips count).
    """
    from_names = names or _default_names()
    e = np.asarray(estimate, float) - root_of(estimate, from_names)
    t = np.asarray(truth, float) - root_of(truth, from_names)
    scale = float((e * t).sum() / max((e * e).sum(), 1e-12))
    return scale * e - t


def aligned_joint_errors(estimate, truth, names=None):
    """Per-joint distance after aligning root position and scale (aligned_joint_differences)."""
    return np.linalg.norm(aligned_joint_differences(estimate, truth, names), axis=1)


def facing(joints, names):
    """Unit forward direction of the body: (left x up), with left from right to left shoulders and hips."""
    j = np.asarray(joints, float)
    left = sum(j[names.index("Left" + s[4:])] - j[names.index("Right" + s[4:])] for s in ("LeftArm", "LeftUpLeg"))
    up = j[names.index("Neck")] - root_of(j, names)
    forward = np.cross(left, up)
    return forward / max(np.linalg.norm(forward), 1e-12)


def mirror_names(names):
    """The same joints with left and right exchanged."""
    out = []
    for n in names:
        if n.startswith("Left"):
            out.append("Right" + n[4:])
        elif n.startswith("Right"):
            out.append("Left" + n[5:])
        else:
            out.append(n)
    return out


def flip_kind(estimate, truth, names):
    """'front_back' when the estimate faces away from the truth (> 90 degrees), 'left_right' when
    exchanging its left and right limbs fits the truth clearly better, else 'none'."""
    if float(np.dot(facing(estimate, names), facing(truth, names))) < 0.0:
        return "front_back"
    straight = aligned_joint_errors(estimate, truth, names).mean()
    order = [names.index(n) for n in mirror_names(names)]
    swapped = aligned_joint_errors(np.asarray(estimate)[order], truth, names).mean()
    return "left_right" if swapped < 0.75 * straight else "none"


def _default_names():
    return ["Head", "Neck", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand",
            "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot"]


def procrustes_joint_errors(estimate, truth):
    """Per-joint distance after the best similarity transform (rotation, scale, translation) of
    the estimate onto the truth (Umeyama's least squares): PA-MPJPE's per-joint terms.

    Unlike aligned_joint_errors this forgives a wrong facing too, so it measures the
    articulation alone.
    """
    e = np.asarray(estimate, float)
    t = np.asarray(truth, float)
    ec, tc = e - e.mean(axis=0), t - t.mean(axis=0)
    u, s, vt = np.linalg.svd(tc.T @ ec)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.diag([1.0, 1.0, d])
    rotation = u @ fix @ vt
    scale = float(np.trace(np.diag(s) @ fix) / max((ec * ec).sum(), 1e-12))
    return np.linalg.norm(scale * ec @ rotation.T - tc, axis=1)
