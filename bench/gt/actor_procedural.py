"""A humanoid made of primitives doing a built-in walk on a circle (needs no shared data).

The skeleton uses the CMU bone names of the MakeHuman rig (a subset), so the
exported joints mean the same thing: joint X = head of bone X, HeadTop = tail of Head.
"""
import math

import bpy
import numpy as np
from mathutils import Matrix

import animate
import appearance
import materials
from actor_makehuman import rig_description
from geometry import normalized

NATIVE_FPS = 24.0          # --frames of the procedural clip count at this rate
STEP_PERIOD_S = 1.1        # one full gait cycle (two steps)
CIRCLE_RADIUS_M = 1.4
SPEED_M_S = 1.1

# bone: (parent, head, tail) in metres, standing at the origin facing -Y, +Z up
_CENTRE = {
    "Hips": (None, (0, 0, 0.95), (0, 0, 1.05)),
    "LowerBack": ("Hips", (0, 0, 1.05), (0, 0, 1.20)),
    "Spine": ("LowerBack", (0, 0, 1.20), (0, 0, 1.35)),
    "Spine1": ("Spine", (0, 0, 1.35), (0, 0, 1.48)),
    "Neck": ("Spine1", (0, 0, 1.48), (0, -0.01, 1.56)),
    "Head": ("Neck", (0, -0.01, 1.56), (0, -0.01, 1.755)),
}
_LEFT = {
    "LeftShoulder": ("Spine1", (0.03, 0, 1.44), (0.18, 0, 1.44)),
    "LeftArm": ("LeftShoulder", (0.18, 0, 1.44), (0.22, 0, 1.16)),
    "LeftForeArm": ("LeftArm", (0.22, 0, 1.16), (0.24, -0.02, 0.92)),
    "LeftHand": ("LeftForeArm", (0.24, -0.02, 0.92), (0.25, -0.02, 0.76)),
    "LHipJoint": ("Hips", (0, 0, 0.95), (0.09, 0, 0.92)),
    "LeftUpLeg": ("LHipJoint", (0.09, 0, 0.92), (0.10, 0, 0.50)),
    "LeftLeg": ("LeftUpLeg", (0.10, 0, 0.50), (0.10, 0.01, 0.09)),
    "LeftFoot": ("LeftLeg", (0.10, 0.01, 0.09), (0.10, -0.12, 0.03)),
    "LeftToeBase": ("LeftFoot", (0.10, -0.12, 0.03), (0.10, -0.19, 0.03)),
}


def skeleton():
    bones = dict(_CENTRE)
    for name, (parent, head, tail) in _LEFT.items():
        bones[name] = (parent, head, tail)
        mirror = lambda p: (-p[0], p[1], p[2])
        right = name.replace("Left", "Right").replace("LHip", "RHip")
        right_parent = parent.replace("Left", "Right").replace("LHip", "RHip")
        bones[right] = (right_parent, mirror(head), mirror(tail))
    return bones


def build_armature(bones):
    data = bpy.data.armatures.new("procedural_rig")
    arm = bpy.data.objects.new("procedural_rig", data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for name, (_, head, tail) in bones.items():
        eb = data.edit_bones.new(name)
        eb.head, eb.tail, eb.roll = head, tail, 0.0
    for name, (parent, _, _) in bones.items():
        if parent:
            data.edit_bones[name].parent = data.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    order = [b for b in _order(bones)]
    return arm, order


def _order(bones):
    placed = []
    while len(placed) < len(bones):
        for name, (parent, _, _) in bones.items():
            if name not in placed and (parent is None or parent in placed):
                placed.append(name)
    return placed


# --- body parts --------------------------------------------------------------------

def _ellipsoid(name, centre, radii, direction, material):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=24, ring_count=12, location=centre)
    obj = bpy.context.active_object
    obj.name = name
    rotation = _align_z(direction)
    matrix = np.eye(4)
    matrix[:3, :3] = rotation @ np.diag(radii)
    matrix[:3, 3] = centre
    obj.matrix_world = Matrix(matrix.tolist())
    obj.data.materials.append(material)
    for poly in obj.data.polygons:
        poly.use_smooth = True
    return obj


def _align_z(direction):
    z = normalized(direction)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = normalized(np.cross(helper, z))
    return np.column_stack([x, np.cross(z, x), z])


def _attach(obj, arm, bone):
    world = obj.matrix_world.copy()
    obj.parent, obj.parent_type, obj.parent_bone = arm, "BONE", bone
    obj.matrix_world = world


def _limb(name, bones, bone, radius, material, arm, extend=0.03):
    _, head, tail = bones[bone]
    head, tail = np.array(head, float), np.array(tail, float)
    half = np.linalg.norm(tail - head) / 2 + extend
    obj = _ellipsoid(name, (head + tail) / 2, (radius, radius * 0.9, half), tail - head, material)
    _attach(obj, arm, bone)
    return obj


def build_body(arm, bones, fields):
    mats = _materials(fields)
    sleeve = mats["shirt"] if fields["shirt"]["sleeves"] == "long" else mats["skin"]
    shin = mats["legwear"] if fields["legwear"]["garment"] == "trousers" else mats["skin"]
    parts = [
        _limb("torso", bones, "Spine", 0.17, mats["shirt"], arm, extend=0.16),
        _limb("pelvis", bones, "Hips", 0.16, mats["legwear"], arm, extend=0.06),
        _limb("neck", bones, "Neck", 0.05, mats["skin"], arm, extend=0.03),
        _limb("head", bones, "Head", 0.095, mats["skin"], arm, extend=0.0),
    ]
    hair = _ellipsoid("hair", (0, 0.0, 1.685), (0.102, 0.108, 0.085), (0, 0, 1), mats["hair"])
    _attach(hair, arm, "Head")
    parts.append(hair)
    for side in ("Left", "Right"):
        parts += [
            _limb(side + "_upper_arm", bones, side + "Arm", 0.05, mats["shirt"], arm),
            _limb(side + "_forearm", bones, side + "ForeArm", 0.042, sleeve, arm),
            _limb(side + "_hand", bones, side + "Hand", 0.035, mats["skin"], arm, extend=0.0),
            _limb(side + "_thigh", bones, side + "UpLeg", 0.075, mats["legwear"], arm),
            _limb(side + "_shin", bones, side + "Leg", 0.055, shin, arm),
            _limb(side + "_foot", bones, side + "Foot", 0.045, mats["shoes"], arm, extend=0.05),
        ]
    return parts


def _materials(fields):
    specs = {
        "skin": {"pattern": "plain", "colour": appearance.SKIN_TONES[fields["skin"]["tone"]], "roughness": 0.5},
        "hair": {"pattern": "plain", "colour": appearance.HAIR[fields["hair"]["colour"]], "roughness": 0.8},
        "shirt": fields["shirt"], "legwear": fields["legwear"],
        "shoes": {"pattern": "plain", "colour": fields["shoes"]["colour"]},
    }
    mats = {}
    for name, spec in specs.items():
        # object coordinates of the unit spheres: ~8 units per metre of body part
        spec = dict(spec, scale=spec.get("scale", 0.05) * 8)
        mats[name] = materials.make_material("proc_" + name, spec, coords=materials.object_coordinates)
        mats[name].shadow_method = "NONE"
    return mats


# --- the walk ----------------------------------------------------------------------

def _rot_x(degrees):
    a = math.radians(degrees)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _rot_z(radians):
    c, s = math.cos(radians), math.sin(radians)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def joint_rotations(t):
    """Body-frame joint rotations at time t (s). Negative X rotation swings a limb forward."""
    phase = 2 * math.pi * t / STEP_PERIOD_S
    rot = {}
    for side, shift in (("Left", 0.0), ("Right", math.pi)):
        p = phase + shift
        rot[side + "UpLeg"] = _rot_x(-25 * math.sin(p))
        rot[side + "Leg"] = _rot_x(5 + 45 * max(0.0, math.cos(p)) ** 1.5)
        rot[side + "Foot"] = _rot_x(-10 * math.cos(p))
        rot[side + "Arm"] = _rot_x(20 * math.sin(p))
        rot[side + "ForeArm"] = _rot_x(-20 - 10 * max(0.0, -math.sin(p)))
    rot["Spine"] = _rot_z(math.radians(5) * math.sin(phase))
    return rot, 0.02 * math.cos(2 * phase)


def root_path(t):
    """Position on the circle and heading: the actor faces along its velocity."""
    angle = SPEED_M_S * t / CIRCLE_RADIUS_M
    position = np.array([CIRCLE_RADIUS_M * math.cos(angle), CIRCLE_RADIUS_M * math.sin(angle), 0.0])
    velocity = np.array([-math.sin(angle), math.cos(angle)])
    heading = math.atan2(velocity[1], velocity[0]) + math.pi / 2    # rest pose faces -Y
    return position, heading


def pose_matrices(rig, bones, times):
    out = np.zeros((len(times), len(rig.bones), 4, 4))
    index = {b: i for i, b in enumerate(rig.bones)}
    for f, t in enumerate(times):
        rot, bob = joint_rotations(t)
        position, heading = root_path(t)
        world_rot, head = {}, {}
        for bone in rig.bones:
            parent, rest_head, _ = bones[bone]
            local = rot.get(bone, np.eye(3))
            if parent is None:
                world_rot[bone] = _rot_z(heading) @ local
                head[bone] = position + _rot_z(heading) @ np.array(rest_head) + np.array([0, 0, bob])
            else:
                world_rot[bone] = world_rot[parent] @ local
                offset = np.array(rest_head) - np.array(bones[parent][1])
                head[bone] = head[parent] + world_rot[parent] @ offset
            m = np.eye(4)
            m[:3, :3] = world_rot[bone] @ rig.rest[bone][:3, :3]
            m[:3, 3] = head[bone]
            out[f, index[bone]] = m
    return out


def build(seed, times):
    """times: seconds of the output frames. Returns the actor dict used by render_gt."""
    bones = skeleton()
    arm, order = build_armature(bones)
    rig = rig_description(arm, order, {})
    fields = appearance.choose(seed)
    fields["hair"]["style"] = "short cap"
    parts = build_body(arm, bones, fields)          # parented in the rest pose, before any keys
    animate.keyframe_poses(arm, rig, pose_matrices(rig, bones, times))
    fields["description"] = appearance.describe(fields)
    fields["actor"] = "procedural primitives (built-in circular walk)"
    return dict(arm=arm, objects=parts, bones=order, tails={"HeadTop": "Head"}, n_frames=len(times),
                appearance=fields, info={})
