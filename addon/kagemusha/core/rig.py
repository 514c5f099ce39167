"""The body model as a Blender armature: rest bones and pose conversion (numpy only, no bpy).

Conventions (docs/body-model.md):

* The model's body frame has x to the person's left, y up, z forward. At rest
  every part frame equals the body frame; a take's pose gives the root's
  rotation (body -> take world) and each joint's rotation relative to its parent
  as rotation vectors.
* Blender's world is z up. A calibrated take's world is z up too and is used as
  it is; a take without calibration lives in its camera's frame (y down, z
  forward), which is turned to z up here (`blender_from_take_world`).
* The armature is built at rest standing upright and facing -Y (Blender's front
  view): body -> Blender rest rotation ``REST`` below. A bone's local axes
  ``A`` (3x3, armature space) come from Blender after the bones are made.

For a part p with bone axes A_p, G_p = REST^T A_p, and its joint rotation E_p:
    pose-bone rotation Q_p = G_p^T E_p G_p      (and back: E_p = G_p Q_p G_p^T)
and for the root (torso) bone, whose world rotation is W R_root:
    Q_torso = A_t^T (W R_root) REST^T A_t,  location L = A_t^T (W root - head_t).
"""
import numpy as np

# The body model's parts as the take names them (kagemusha_native.body_rest_bones order).
PART_NAMES = ("torso", "head", "left_upper_arm", "right_upper_arm", "left_thigh", "right_thigh", "left_forearm",
              "right_forearm", "left_shin", "right_shin", "left_hand", "right_hand", "left_foot", "right_foot")

# Body frame -> Blender rest frame: left -> +X, up -> +Z, forward -> -Y.
REST = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# Camera frame (x right, y down, z forward) -> z-up world for takes without calibration.
CAMERA_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def rotation_matrix(rotation_vector):
    """Rodrigues' formula."""
    v = np.asarray(rotation_vector, float)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def rotation_vector(matrix):
    """Inverse of rotation_matrix (angle in [0, pi])."""
    R = np.asarray(matrix, float)
    cos = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    angle = float(np.arccos(cos))
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:
        # Near 180 degrees: the axis is the column of R + I with the largest norm.
        M = R + np.eye(3)
        axis = M[:, int(np.argmax(np.linalg.norm(M, axis=0)))]
        return axis / np.linalg.norm(axis) * angle
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(angle))
    return axis * angle


def blender_from_take_world(manifest):
    """3x3 rotation from the take's world frame to Blender's world."""
    return np.eye(3) if manifest["camera"]["source"] == "calibration" else CAMERA_TO_Z_UP


def rest_bones_in_blender(rest_bones):
    """Heads and tails of ``kagemusha_native.body_rest_bones()`` in the Blender rest frame."""
    out = []
    for bone in rest_bones:
        out.append(dict(bone, head=tuple(REST @ np.asarray(bone["head"])), tail=tuple(REST @ np.asarray(bone["tail"]))))
    return out


def pose_to_bone_transforms(pose, bone_axes, torso_head, world):
    """Take pose -> {part: (rotation 3x3 in bone space, location)}; the location is the torso's only.

    ``bone_axes``: {part: 3x3 bone axes in armature space}; ``torso_head``: the torso bone's rest head;
    ``world``: blender_from_take_world(manifest). The armature object sits at the origin, unrotated.
    """
    A_t = bone_axes["torso"]
    root = world @ rotation_matrix(pose["root_rotation"])
    out = {"torso": (A_t.T @ root @ REST.T @ A_t,
                     A_t.T @ (world @ np.asarray(pose["root_position"], float) - np.asarray(torso_head, float)))}
    for part, axes in bone_axes.items():
        if part == "torso":
            continue
        G = REST.T @ axes
        E = rotation_matrix(pose["joints"].get(part, (0.0, 0.0, 0.0)))
        out[part] = (G.T @ E @ G, None)
    return out


def bone_transforms_to_pose(transforms, bone_axes, torso_head, world):
    """Inverse of pose_to_bone_transforms: {part: (rotation, location)} -> take pose dict."""
    A_t = bone_axes["torso"]
    Q_t, L = transforms["torso"]
    root = A_t @ Q_t @ A_t.T @ REST
    pose = {"root_rotation": rotation_vector(world.T @ root).tolist(),
            "root_position": (world.T @ (np.asarray(torso_head, float) + A_t @ np.asarray(L, float))).tolist(),
            "joints": {}}
    for part, axes in bone_axes.items():
        if part == "torso":
            continue
        G = REST.T @ axes
        pose["joints"][part] = rotation_vector(G @ transforms[part][0] @ G.T).tolist()
    return pose


def unit(v):
    """v scaled to length 1 (left as it is when it has none)."""
    v = np.asarray(v, float)
    return v / max(np.linalg.norm(v), 1e-12)


def swing(a, b):
    """Smallest rotation matrix turning direction a into direction b (Rodrigues)."""
    a, b = unit(a), unit(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        # opposite directions: half turn about any axis perpendicular to a
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        k = np.cross(a, helper)
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)
