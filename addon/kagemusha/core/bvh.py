"""Minimal BVH reader, forward kinematics and resampling (numpy only, no bpy).

Kept free of Blender imports so it can be unit-tested with the system Python.
Conventions: rotations are 3x3 matrices, a joint's local rotation is the product
of its channel rotations in the order they are listed (BVH convention), and
world rotation G_j = G_parent @ R_j, world position P_j = P_parent + G_parent @ offset_j.
"""
import numpy as np


class Joint:
    def __init__(self, name, parent):
        self.name = name
        self.parent = parent          # index into Skeleton.joints or -1
        self.offset = np.zeros(3)
        self.channels = []            # e.g. ["Xposition", ..., "Zrotation"]
        self.end_offset = None        # offset of an "End Site" child, if any
        self.first_channel = 0        # column of the first channel in MOTION rows


class Motion:
    def __init__(self, joints, frames, frame_time):
        self.joints = joints
        self.frames = frames          # (n_frames, n_channels) float array
        self.frame_time = frame_time

    @property
    def fps(self):
        return 1.0 / self.frame_time

    def index(self, name):
        for i, joint in enumerate(self.joints):
            if joint.name == name:
                return i
        raise KeyError(name)

    def names(self):
        return [j.name for j in self.joints]


def load(path):
    with open(path, "r", encoding="utf-8", errors="replace") as handle:
        tokens = handle.read().split()
    return parse_tokens(tokens)


def parse_tokens(tokens):
    if not tokens or tokens[0] != "HIERARCHY":
        raise ValueError("not a BVH file (no HIERARCHY)")
    joints, pos = _parse_hierarchy(tokens, 1)
    if tokens[pos] != "MOTION":
        raise ValueError("BVH: MOTION section missing")
    n_frames = int(tokens[pos + 2])           # "Frames:" N
    frame_time = float(tokens[pos + 5])       # "Frame" "Time:" T
    values = np.array(tokens[pos + 6:], dtype=float)
    n_channels = sum(len(j.channels) for j in joints)
    usable = (len(values) // n_channels)
    if usable < n_frames:
        n_frames = usable                     # truncated file: keep complete rows
    frames = values[: n_frames * n_channels].reshape(n_frames, n_channels)
    return Motion(joints, frames, frame_time)


def _parse_hierarchy(tokens, pos):
    joints, stack, column = [], [], 0
    while tokens[pos] != "MOTION":
        word = tokens[pos]
        if word in ("ROOT", "JOINT"):
            parent = stack[-1] if stack else -1
            joints.append(Joint(tokens[pos + 1], parent))
            pos += 2
        elif word == "End":                   # "End Site { OFFSET x y z }"
            owner = joints[stack[-1]]
            owner.end_offset = np.array(tokens[pos + 4:pos + 7], dtype=float)
            pos += 8
        elif word == "{":
            stack.append(len(joints) - 1)
            pos += 1
        elif word == "}":
            stack.pop()
            pos += 1
        elif word == "OFFSET":
            joints[-1].offset = np.array(tokens[pos + 1:pos + 4], dtype=float)
            pos += 4
        elif word == "CHANNELS":
            count = int(tokens[pos + 1])
            joints[-1].channels = tokens[pos + 2:pos + 2 + count]
            joints[-1].first_channel = column
            column += count
            pos += 2 + count
        else:
            raise ValueError("BVH: unexpected token %r" % word)
    return joints, pos


def axis_rotation(axis, degrees):
    """Rotation matrices (n,3,3) about a principal axis for an array of angles."""
    a = np.radians(np.asarray(degrees, dtype=float))
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def local_transforms(motion):
    """Per frame and joint: local rotation (F,J,3,3) and root translation (F,3)."""
    n_frames, n_joints = len(motion.frames), len(motion.joints)
    rotations = np.tile(np.eye(3), (n_frames, n_joints, 1, 1))
    root_position = np.zeros((n_frames, 3))
    for j, joint in enumerate(motion.joints):
        for c, channel in enumerate(joint.channels):
            column = motion.frames[:, joint.first_channel + c]
            if channel.endswith("rotation"):
                rotations[:, j] = rotations[:, j] @ axis_rotation(channel[0].upper(), column)
            elif j == 0 and channel.endswith("position"):
                root_position[:, "XYZ".index(channel[0].upper())] = column
    return rotations, root_position


def forward_kinematics(motion, rotations, root_position):
    """World rotations (F,J,3,3) and positions (F,J,3) in BVH units and axes."""
    n_frames, n_joints = rotations.shape[:2]
    world_rot = np.zeros_like(rotations)
    world_pos = np.zeros((n_frames, n_joints, 3))
    for j, joint in enumerate(motion.joints):
        if joint.parent < 0:
            world_rot[:, j] = rotations[:, j]
            world_pos[:, j] = root_position + joint.offset
        else:
            p = joint.parent
            world_rot[:, j] = world_rot[:, p] @ rotations[:, j]
            world_pos[:, j] = world_pos[:, p] + world_rot[:, p] @ joint.offset
    return world_rot, world_pos


# --- quaternions (w, x, y, z) -------------------------------------------------

def matrix_to_quaternion(m):
    m = np.asarray(m, dtype=float)
    flat = m.reshape(-1, 3, 3)
    q = np.zeros((len(flat), 4))
    for n, r in enumerate(flat):
        trace = r[0, 0] + r[1, 1] + r[2, 2]
        if trace > 0:
            s = 2.0 * np.sqrt(trace + 1.0)
            q[n] = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        else:
            i = int(np.argmax([r[0, 0], r[1, 1], r[2, 2]]))
            j, k = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
            v = np.zeros(4)
            v[0] = (r[k, j] - r[j, k]) / s
            v[1 + i] = 0.25 * s
            v[1 + j] = (r[j, i] + r[i, j]) / s
            v[1 + k] = (r[k, i] + r[i, k]) / s
            q[n] = v
    return q.reshape(m.shape[:-2] + (4,))


def quaternion_to_matrix(q):
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def slerp(q0, q1, t):
    """Spherical interpolation of quaternion arrays (...,4) with weight t (...,)."""
    t = np.asarray(t, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)           # take the short way round
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-6
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(small, t, np.sin(t * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def source_times(first, stop, source_fps, output_fps):
    """Source frame numbers (float) of the output frames: first, first+step, ... < stop."""
    step = source_fps / output_fps
    count = int(np.floor((stop - first) / step - 1e-9)) + 1
    return first + step * np.arange(max(count, 0))


def resample(rotations, root_position, times):
    """Local rotations and root positions at fractional source frames (slerp / lerp)."""
    lo = np.clip(np.floor(times).astype(int), 0, len(rotations) - 1)
    hi = np.clip(lo + 1, 0, len(rotations) - 1)
    frac = times - np.floor(times)
    quats = matrix_to_quaternion(rotations)
    q = slerp(quats[lo], quats[hi], np.repeat(frac[:, None], quats.shape[1], axis=1))
    pos = root_position[lo] * (1 - frac)[:, None] + root_position[hi] * frac[:, None]
    return quaternion_to_matrix(q), pos
