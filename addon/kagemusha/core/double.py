"""The digital double's data for Blender, from a take (numpy only, no bpy).

The take's body mesh (body_mesh.kgmesh, built by the tracking stage) is in
its bind pose; the armature Blender builds rests in the model's zero pose
(docs/body-model.md), so the mesh is skinned to that pose first and then
bound to the armature with the same weights. Motion: one key per tracked
frame for every bone's rotation and the torso's location.
"""
import os

import numpy as np

from . import rig

ZERO_POSE = {"root_position": [0.0, 0.0, 0.0], "root_rotation": [0.0, 0.0, 0.0], "joints": {}}


def mesh_path(take_dir, manifest):
    """The take's body mesh file; ValueError saying what to run when it has none."""
    body = manifest.get("body_model") or {}
    mesh = body.get("mesh")
    if not mesh:
        raise ValueError(f"{take_dir}: the take has no body mesh yet; run ./kagemusha track (or capture) on it")
    path = os.path.join(take_dir, mesh["file"])
    if not os.path.isfile(path):
        raise ValueError(f"{take_dir}: the body mesh file {mesh['file']} is missing from the take")
    return path


def texture_path(take_dir, manifest):
    """The take's baked atlas (sRGB PNG, what Blender shows as it is), or None before the texture stage."""
    texture = (manifest.get("body_model") or {}).get("texture")
    if not texture:
        return None
    path = os.path.join(take_dir, texture["png"])
    return path if os.path.isfile(path) else None


def frame_textures(take_dir, manifest):
    """The take's per-frame textures (body_model.texture.frames: one sRGB JPEG atlas per source
    frame, gathered from the frames around it) as {"first_path", "first", "last"}, or None when the
    take has none, they are incomplete, or its frames no longer follow the video (a mocap clip's
    frame i is not the video's frame i, so the video's textures of the moment do not belong to it)."""
    from . import motion_takes

    frames = ((manifest.get("body_model") or {}).get("texture") or {}).get("frames")
    if not frames or not motion_takes.frames_follow_video(manifest):
        return None
    first, last = int(frames["first"]), int(frames["last"])
    paths = [os.path.join(take_dir, frames["pattern"] % i) for i in (first, last)]
    if last < first or not all(os.path.isfile(p) for p in paths):
        return None
    return {"first_path": paths[0], "first": first, "last": last}


def rest_mesh(native, take_dir, manifest):
    """Vertices and normals at the armature's rest, in the Blender rest frame, plus the mesh arrays."""
    path = mesh_path(take_dir, manifest)
    mesh = native.read_body_mesh(path)
    positions, normals = native.pose_body_mesh(path, manifest["body_model"], ZERO_POSE)
    return (positions @ rig.REST.T).astype(np.float32), (normals @ rig.REST.T).astype(np.float32), mesh


def vertex_groups(mesh, part_names):
    """{part name: (vertex indices, weights)} from the mesh's four weights per vertex."""
    parts, weights = mesh["weight_parts"], mesh["weights"]
    groups = {}
    for index, name in enumerate(part_names):
        rows, cols = np.nonzero(parts == index)
        if rows.size:
            groups[name] = (rows.astype(np.int64), weights[rows, cols].astype(np.float64))
    return groups


def motion_keys(manifest, bone_axes, torso_head):
    """Per bone: (frames, quaternions w x y z (n x 4)); the torso also gets locations (n x 3).

    Frames are the take's source frame numbers (the scene frame that shows that video frame).
    """
    world = rig.blender_from_take_world(manifest)
    frames, rotations, locations = [], {name: [] for name in bone_axes}, []
    for record in manifest["frames"]:
        pose = record.get("pose")
        if pose is None:
            continue
        frames.append(record["index"])
        for name, (rotation, location) in rig.pose_to_bone_transforms(pose, bone_axes, torso_head, world).items():
            rotations[name].append(quaternion_wxyz(rotation))
            if location is not None:
                locations.append(location)
    keys = {name: (np.array(frames, float), continuous_quaternions(np.array(q))) for name, q in rotations.items()}
    return keys, np.array(locations, float)


def quaternion_wxyz(R):
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    trace = np.trace(R)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def continuous_quaternions(quaternions):
    """Flip signs so neighbouring keys are on the same side (no spin when Blender interpolates)."""
    q = quaternions.copy()
    for n in range(1, len(q)):
        if np.dot(q[n], q[n - 1]) < 0:
            q[n] = -q[n]
    return q
