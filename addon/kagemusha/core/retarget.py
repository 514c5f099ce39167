"""Another person's motion on the captured person (plain Python + the native IK).

The mocap joints are turned into the take's world (up and heading matched,
the clip starting where the captured person stands), rebuilt bone by bone with
the captured person's bone lengths (so the root's travel is scaled by the leg
length ratio), feet that the source plants on the floor are held still with
two-bone IK on the targets, and the body model is fitted to those targets
frame by frame (kagemusha_native.fit_pose_to_joints: joint limits kept, the
planted ankles weighted up). See docs/motion.md.
"""
from dataclasses import dataclass

import numpy as np

from . import rig
from .mocap import named_points
from .skeletons import CMU_JOINTS

J = {name: i for i, name in enumerate(CMU_JOINTS)}
# The body model's torso is one rigid part: its joints are placed with the
# source torso's orientation at the captured person's own offsets.
TORSO_JOINTS = ("LeftUpLeg", "RightUpLeg", "Neck", "LeftArm", "RightArm")
# Rebuild order of the limbs: (joint, parent); toes hang off the ankles.
BONE_TREE = (("Head", "Neck"), ("LeftForeArm", "LeftArm"), ("RightForeArm", "RightArm"),
             ("LeftHand", "LeftForeArm"), ("RightHand", "RightForeArm"), ("LeftLeg", "LeftUpLeg"),
             ("RightLeg", "RightUpLeg"), ("LeftFoot", "LeftLeg"), ("RightFoot", "RightLeg"),
             ("left_toe", "LeftFoot"), ("right_toe", "RightFoot"))
SIDES = (("left", "LeftUpLeg", "LeftLeg", "LeftFoot"), ("right", "RightUpLeg", "RightLeg", "RightFoot"))
ANKLE_HEIGHT_PER_STATURE = 0.039   # ankle joint above the sole (Drillis & Contini segment fractions)


@dataclass
class Placement:
    """Where the motion goes in the take's world."""
    up: np.ndarray         # unit vector
    floor: float           # the floor is {x : up . x = floor}
    origin: np.ndarray     # on the floor, under the captured person's first pose
    forward: np.ndarray    # the captured person's facing there, along the floor


@dataclass
class RetargetSettings:
    in_place: bool = False          # keep the root over the origin (no travel), feet not planted
    plant_feet: bool = True
    plant_weight: float = 30.0      # fit weight of a planted ankle (others 1)
    blend_frames: int = 3           # frames to ease a foot into and out of its plant
    contact_height: float = 0.06    # ankle this high above its rest height at most, x leg length
    contact_speed: float = 0.35     # and this slow at most, leg lengths per second
    anchor_drift: float = 0.12      # a plant ends where the source foot has slid this far, x leg length
    max_hip_drop: float = 0.06      # lower the hips at most this much to reach a plant, x leg length
    plant_tolerance: float = 0.06   # m: a plant the fitted ankle misses by more is let go (joint limits)


@dataclass
class Retargeted:
    poses: list                 # take pose dicts, one per frame
    contacts: np.ndarray        # (F,2) bool, left/right foot on the floor in the source (detected there)
    targets: np.ndarray         # (F,14,3) the joints the fit aimed at
    scale: float                # captured leg length / source leg length (source units)
    fit_rms_m: np.ndarray       # (F,) joint residual of the fit
    planted: np.ndarray = None  # (F,2) bool, the contacts held still (some are let go: see plant_feet)
    placement: Placement = None # where the motion was put in the take's world


# --- the take's side ---------------------------------------------------------------

def person_shape(manifest):
    body = manifest.get("body_model")
    if not body:
        raise ValueError("the take has no body model yet: run './kagemusha capture' (or init + track) first")
    return body


def take_poses(manifest):
    return [f["pose"] for f in manifest["frames"] if f.get("pose")]


def take_placement(native, manifest):
    """Up, floor, start point and heading of the captured person."""
    shape = person_shape(manifest)
    poses = take_poses(manifest)
    if not poses:
        raise ValueError("the take has no poses: run './kagemusha capture' (or init + track) first")
    rotations = [rig.rotation_matrix(p["root_rotation"]) for p in poses]
    if manifest["camera"].get("source") == "calibration":
        up, floor = np.array([0.0, 0.0, 1.0]), 0.0     # calibrated worlds have their floor at z = 0
    else:
        up = rig.unit(np.mean([R[:, 1] for R in rotations], axis=0))
        ankles = np.array([np.asarray(native.model_joints(p, shape))[[J["LeftFoot"], J["RightFoot"]]] for p in poses])
        floor = float(np.percentile(ankles @ up, 2)) - ANKLE_HEIGHT_PER_STATURE * float(shape["height"])
    root = np.asarray(poses[0]["root_position"], float)
    origin = root - (root @ up - floor) * up
    forward = rig.unit(_along_floor(rotations[0][:, 2], up))
    return Placement(up, floor, origin, forward)


def bone_lengths(native, shape):
    """Lengths of BONE_TREE's bones for the captured person (rest pose), and the
    torso joints' offsets from the hips in the body frame ("offset:NAME")."""
    rest = {"root_position": [0, 0, 0], "root_rotation": [0, 0, 0], "joints": {}}
    joints = np.asarray(native.model_joints(rest, shape), float)
    points = named_points(joints, np.zeros((2, 3)))
    foot = next(b for b in native.body_rest_bones(shape) if b["name"] == "left_foot")
    foot_length = float(np.linalg.norm(np.subtract(foot["tail"], foot["head"])))
    lengths = {}
    for child, parent in BONE_TREE:
        if child.endswith("_toe"):
            lengths[child] = foot_length
        else:
            lengths[child] = float(np.linalg.norm(points[child] - points[parent]))
    for name in TORSO_JOINTS:
        lengths["offset:" + name] = points[name] - points["hips"]
    return lengths


def foot_local_end(native, shape, side):
    bone = next(b for b in native.body_rest_bones(shape) if b["name"] == side + "_foot")
    return list(np.subtract(bone["tail"], bone["head"]))


# --- the source's side ---------------------------------------------------------------

def source_frame(clip):
    """Up and initial facing of the mocap subject in the source's axes."""
    points = named_points(clip.joints, clip.toes)
    up = _snap_to_axis(np.mean(points["Neck"] - points["hips"], axis=0))
    left = (points["LeftUpLeg"][0] - points["RightUpLeg"][0]) + (points["LeftArm"][0] - points["RightArm"][0])
    left = rig.unit(_along_floor(left, up))
    return up, np.cross(left, up)


def source_leg_length(clip):
    points = named_points(clip.joints, clip.toes)
    legs = [np.linalg.norm(points[k] - points[h], axis=-1) + np.linalg.norm(points[a] - points[k], axis=-1)
            for _, h, k, a in SIDES]
    return float(np.median(np.concatenate(legs)))


def alignment(clip, placement):
    """Rotation A taking source axes to the take's world (up and facing matched)."""
    up_s, fwd_s = source_frame(clip)
    left_s = np.cross(up_s, fwd_s)
    left_t = np.cross(placement.up, placement.forward)
    target = np.column_stack([left_t, placement.up, placement.forward])
    source = np.column_stack([left_s, up_s, fwd_s])
    return target @ source.T


# --- retargeting ---------------------------------------------------------------------

def rebuilt_targets(clip, placement, lengths, leg_ratio, settings):
    """The source's joints in the take's world with the captured person's bone lengths."""
    A = alignment(clip, placement)
    src = {k: v @ A.T for k, v in named_points(clip.joints, clip.toes).items()}
    up = placement.up
    hips_travel = (src["hips"] - src["hips"][0]) * leg_ratio
    if settings.in_place:
        hips_travel = np.outer(hips_travel @ up, up)
    out = {"hips": placement.origin + hips_travel + up * (src["hips"][0] @ up) * leg_ratio}
    torso = _torso_axes(src)
    for name in TORSO_JOINTS:
        out[name] = out["hips"] + torso @ lengths["offset:" + name]
    for child, parent in BONE_TREE:
        direction = src[child] - src[parent]
        direction /= np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)
        out[child] = out[parent] + direction * lengths[child]
    # Stand on the floor: the lower ankle sits at the person's ankle height most of the time
    # (a quartile, not the minimum: a kneeling or sliding foot dips below now and then).
    lower_ankle = np.minimum(out["LeftFoot"] @ up, out["RightFoot"] @ up)
    lift = placement.floor + lengths["ankle_height"] - np.percentile(lower_ankle, 25)
    return {k: v + lift * up for k, v in out.items()}


def _torso_axes(points):
    """(F,3,3) body axes (left, up, forward as columns) of the torso from its joints."""
    up = points["Neck"] - points["hips"]
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    left = (points["LeftUpLeg"] - points["RightUpLeg"]) + (points["LeftArm"] - points["RightArm"])
    left = left - np.sum(left * up, axis=1, keepdims=True) * up
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    return np.stack([left, up, np.cross(left, up)], axis=2)


def foot_contacts(points, placement, fps, leg_length, ankle_height, settings):
    """(F,2) bool: the ankle is near its floor height and hardly moving along the floor."""
    contacts = []
    for side in ("LeftFoot", "RightFoot"):
        ankle = points[side]
        height = ankle @ placement.up - placement.floor - ankle_height
        along = ankle - np.outer(ankle @ placement.up, placement.up)
        speed = np.zeros(len(ankle))
        speed[1:] = np.linalg.norm(np.diff(along, axis=0), axis=1) * fps
        speed[0] = speed[1] if len(speed) > 1 else 0.0
        low = height < settings.contact_height * leg_length
        slow = speed < settings.contact_speed * leg_length
        contacts.append(_clean_runs(low & slow, shortest=3, longest_gap=2))
    return np.stack(contacts, axis=1)


def plant_feet(points, contacts, placement, lengths, settings, anchors=None):
    """Targets with each contact's ankle held at one point and the knees re-solved.

    A contact is split where the source foot slides away from its anchor (pivots, slides
    in a dance), and a plant is let go where the leg cannot reach it without lowering
    the hips more than `max_hip_drop`; `contacts` is updated to the plants kept.
    `anchors` (F,2,3, NaN where unset) replaces a run's anchor, e.g. by where the fitted
    foot could actually be."""
    points = {k: v.copy() for k, v in points.items()}
    contacts = contacts.copy()
    up = placement.up
    leg = lengths["LeftLeg"] + lengths["LeftFoot"]
    weights = np.zeros(contacts.shape)
    for s, (side, hip, knee, ankle) in enumerate(SIDES):
        toe = side + "_toe"
        original = points[ankle].copy()
        for a, b in _runs(contacts[:, s]):
            for c, d in _anchored_runs(original[a:b], settings.anchor_drift * leg, offset=a):
                given = None if anchors is None else anchors[c:d, s]
                source = given if given is not None and np.isfinite(given).all() else original[c:d]
                anchor = np.median(source, axis=0)
                reach = lengths[knee] + lengths[ankle] + settings.max_hip_drop * leg
                if np.linalg.norm(points[hip][c:d] - anchor, axis=1).max() > reach:
                    contacts[c:d, s] = False
                    continue
                toe_offset = points[toe] - points[ankle]
                for t, w in _plant_weights(c, d, len(contacts), settings.blend_frames):
                    if w < weights[t, s]:
                        continue
                    points[ankle][t] = (1 - w) * original[t] + w * anchor
                    points[toe][t] = points[ankle][t] + toe_offset[t]
                    weights[t, s] = w
    _drop_hips_to_reach(points, lengths, up)
    for side, hip, knee, ankle in SIDES:
        points[knee] = _two_bone_knees(points[hip], points[ankle], points[knee], lengths[knee], lengths[ankle])
    return points, weights, contacts


def _anchored_runs(track, tolerance, offset):
    """Split one contact into runs whose points stay within `tolerance` of the run's start."""
    start = 0
    for t in range(1, len(track) + 1):
        if t == len(track) or np.linalg.norm(track[t] - track[start]) > tolerance:
            if t - start >= 3:
                yield offset + start, offset + t
            start = t


def retarget(native, manifest, clip, settings=None, progress=None):
    settings = settings or RetargetSettings()
    shape = person_shape(manifest)
    placement = take_placement(native, manifest)
    lengths = bone_lengths(native, shape)
    lengths["ankle_height"] = ANKLE_HEIGHT_PER_STATURE * float(shape["height"])
    leg = lengths["LeftLeg"] + lengths["LeftFoot"]
    ratio = leg / source_leg_length(clip)
    rebuilt = rebuilt_targets(clip, placement, lengths, ratio, settings)
    detected = foot_contacts(rebuilt, placement, clip.fps, leg, lengths["ankle_height"], settings)
    contacts = detected.copy()
    planting = settings.plant_feet and not settings.in_place
    anchors = np.full(contacts.shape + (3,), np.nan)
    for attempt in range(4 if planting else 1):
        points, weights = rebuilt, np.zeros(contacts.shape)
        if planting:
            points, weights, contacts = plant_feet(rebuilt, contacts, placement, lengths, settings, anchors)
            # a foot on the floor that cannot be held still still follows the source's foot closely
            weights = np.maximum(weights, detected)
        targets = np.stack([points[name] for name in CMU_JOINTS], axis=1)
        poses, rms, ankles = _fit_frames(native, shape, targets, points, weights, settings,
                                         progress if attempt == 0 else None)
        missed = _unreached_plants(ankles, targets, contacts, settings.plant_tolerance)
        if not missed.any():
            break
        # A plant the joint limits cannot reach is moved once to where the fitted foot
        # could be (still held still there); missed again, it is let go.
        retry = missed & ~np.isfinite(anchors[..., 0])
        anchors[retry] = ankles[retry]
        contacts &= ~(missed & ~retry)
    return Retargeted(poses, detected, targets, ratio, np.asarray(rms), contacts if planting else contacts & False,
                      placement)


def _fit_frames(native, shape, targets, points, weights, settings, progress):
    feet = {side: foot_local_end(native, shape, side) for side in ("left", "right")}
    poses, rms, ankles = [], [], []
    previous = None
    for t in range(len(targets)):
        joint_weights = np.ones(14)
        joint_weights[J["LeftFoot"]] += settings.plant_weight * weights[t, 0]
        joint_weights[J["RightFoot"]] += settings.plant_weight * weights[t, 1]
        extra = [{"part": side + "_foot", "local": feet[side], "target": list(points[side + "_toe"][t]),
                  "weight": 0.5} for side in ("left", "right")]
        fit = native.fit_pose_to_joints([list(j) for j in targets[t]], shape, previous,
                                        weights=list(joint_weights), extra=extra)
        previous = fit["pose"]
        poses.append(dict(fit["pose"], confidence=1.0, source="retarget"))
        rms.append(fit["rms_m"])
        ankles.append([fit["joints"][J["LeftFoot"]], fit["joints"][J["RightFoot"]]])
        if progress and (t % 10 == 0 or t == len(targets) - 1):
            progress((t + 1) / len(targets), f"retargeting frame {t + 1}/{len(targets)}")
    return poses, rms, np.array(ankles, float)


def _unreached_plants(ankles, targets, contacts, tolerance):
    """(F,2): the plants (whole runs) where the fitted ankle missed its target by > tolerance."""
    missed = np.zeros(contacts.shape, bool)
    for s, joint in enumerate((J["LeftFoot"], J["RightFoot"])):
        error = np.linalg.norm(ankles[:, s] - targets[:, joint], axis=1)
        for a, b in _runs(contacts[:, s]):
            if error[a:b].max() > tolerance:
                missed[a:b, s] = True
    return missed


# --- the naive baseline: copy each bone's rotation -----------------------------------

def naive_copy(native, manifest, clip, placement=None):
    """Poses from the source's bone rotations (rest poses aligned), root travel in metres
    as recorded: what a plain rotation copy gives, for comparison."""
    shape = person_shape(manifest)
    placement = placement or take_placement(native, manifest)
    A = alignment(clip, placement)
    bones = {b["name"]: b for b in native.body_rest_bones(shape)}
    zero_frame = _zero_pose_frame(clip, A)
    offsets = {}
    for part, direction in clip.zero_directions.items():
        rest = rig.unit(np.subtract(bones[part]["tail"], bones[part]["head"]))
        offsets[part] = rig.swing(zero_frame @ rest, A @ direction) @ zero_frame
    unit, up = clip.mapping["unit_m"], placement.up
    hips = named_points(clip.joints, clip.toes)["hips"] @ A.T
    ankle_height = ANKLE_HEIGHT_PER_STATURE * float(shape["height"])
    height = (hips[0] @ up - _source_floor_height(clip, A, up)) * unit + ankle_height
    root = placement.origin + (hips - hips[0]) * unit + up * height
    poses = []
    for t in range(clip.frames):
        world = {part: A @ clip.rotations[part][t] @ A.T @ offsets[part] for part in clip.rotations}
        joints = {}
        for part, bone in bones.items():
            if bone["parent"] is None or part not in world:
                continue
            parent = world.get(bone["parent"], world["torso"])
            joints[part] = list(rig.rotation_vector(parent.T @ world[part]))
        poses.append({"root_position": list(root[t]), "root_rotation": list(rig.rotation_vector(world["torso"])),
                      "joints": joints, "confidence": 1.0, "source": "naive_copy"})
    return poses


def _zero_pose_frame(clip, A):
    """Body axes (left, up, forward) of the source skeleton with all rotations zero."""
    points = named_points(clip.zero_joints, clip.zero_toes)
    up = rig.unit(A @ (points["Neck"] - points["hips"]))
    left = rig.unit(_along_floor(A @ (points["LeftUpLeg"] - points["RightUpLeg"]), up))
    return np.column_stack([left, up, np.cross(left, up)])


def _source_floor_height(clip, A, up):
    """Height (source units, along the take's up) of the source's ankles when on the floor."""
    points = named_points(clip.joints, clip.toes)
    ankles = np.concatenate([points["LeftFoot"], points["RightFoot"]]) @ A.T
    return float(np.percentile(ankles @ up, 2))


# --- measures --------------------------------------------------------------------------

def foot_skate_cm(native, shape, poses, contacts, up):
    """Mean slide of the ankles along the floor, cm per frame, over frames where the
    source foot stays planted from one frame to the next."""
    ankles = np.array([[native.model_joints(p, shape)[J[n]] for n in ("LeftFoot", "RightFoot")] for p in poses])
    along = ankles - (ankles @ up)[..., None] * up
    steps = np.linalg.norm(np.diff(along, axis=0), axis=-1)
    both = contacts[1:] & contacts[:-1]
    return float(steps[both].mean() * 100.0) if both.any() else 0.0


def limit_violations(native, poses, tolerance=0.05):
    """Frames with some joint beyond its anatomical range by more than `tolerance` rad."""
    return int(sum(native.pose_limit_violation(p) > tolerance for p in poses))


# --- small helpers -----------------------------------------------------------------

def _plant_weights(a, b, n, blend):
    for t in range(max(0, a - blend), min(n, b + blend)):
        if t < a:
            yield t, (t - (a - blend) + 1) / (blend + 1)
        elif t >= b:
            yield t, ((b + blend) - t) / (blend + 1)
        else:
            yield t, 1.0


def _drop_hips_to_reach(points, lengths, up):
    """Lower the whole upper body where a planted ankle is out of the leg's reach."""
    drop = np.zeros(len(points["hips"]))
    for side, hip, knee, ankle in SIDES:
        reach = 0.999 * (lengths[knee] + lengths[ankle])
        gap = points[ankle] - points[hip]
        vertical = gap @ up
        horizontal2 = np.sum(gap * gap, axis=1) - vertical ** 2
        need = np.sqrt(np.maximum(reach ** 2 - horizontal2, 0.0))
        # ankle below the hip by at most `need`: lower the hip by the excess
        excess = np.where(np.linalg.norm(gap, axis=1) > reach, -vertical - need, 0.0)
        drop = np.maximum(drop, excess)
    moving = [n for n in points if n not in ("LeftFoot", "RightFoot", "left_toe", "right_toe")]
    for name in moving:
        points[name] = points[name] - drop[:, None] * up


def _two_bone_knees(hip, ankle, knee_hint, thigh, shin):
    gap = ankle - hip
    d = np.clip(np.linalg.norm(gap, axis=1), abs(thigh - shin) + 1e-6, thigh + shin - 1e-6)
    u = gap / np.maximum(np.linalg.norm(gap, axis=1, keepdims=True), 1e-12)
    hint = knee_hint - hip
    v = hint - np.sum(hint * u, axis=1, keepdims=True) * u
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    cos_a = np.clip((thigh ** 2 + d ** 2 - shin ** 2) / (2 * thigh * d), -1.0, 1.0)
    return hip + thigh * (cos_a[:, None] * u + np.sqrt(1 - cos_a ** 2)[:, None] * v)


def _runs(mask):
    """[start, stop) of each run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def _clean_runs(mask, shortest, longest_gap):
    mask = mask.copy()
    for a, b in _runs(~mask):
        if 0 < a and b < len(mask) and b - a <= longest_gap:
            mask[a:b] = True
    for a, b in _runs(mask):
        if b - a < shortest:
            mask[a:b] = False
    return mask


def _along_floor(v, up):
    return v - (v @ up) * up


def _snap_to_axis(v):
    axis = np.zeros(3)
    i = int(np.argmax(np.abs(v)))
    axis[i] = np.sign(v[i])
    return axis
