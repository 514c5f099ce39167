"""The digital double's data for Blender, from a take (numpy only, no bpy).

The take's body mesh (body_mesh.kgmesh, built by the tracking stage) is in
its bind pose; the armature Blender builds rests in the model's zero pose
(docs/body-model.md), so the mesh is skinned to that pose first and then
bound to the armature with the same weights. Motion: one key per tracked
frame for every bone's rotation and the torso's location. Each frame's own
surface (surface_frames.kgsurf) becomes a point cache of rest meshes that a
Mesh Cache modifier plays ahead of the armature.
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


def room_plate_path(take_dir, manifest):
    """The take's room without the person (room_plate.png, the texture stage's), or None where it has none
    or its file is gone."""
    record = manifest.get("room")
    if not record:
        return None
    path = os.path.join(take_dir, record["plate"])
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


def frame_surfaces(native, take_dir, manifest):
    """The take's per-frame surfaces (body_model.mesh.frame_surfaces: every frame's body mesh fitted to
    its own mask) as (first source frame, offsets frames x vertices in metres along the mesh's
    normals), or None when the take has none or its frames no longer follow the video (a mocap
    clip's frame i is not the video's frame i)."""
    from . import motion_takes

    record = ((manifest.get("body_model") or {}).get("mesh") or {}).get("frame_surfaces")
    if not record or not motion_takes.frames_follow_video(manifest):
        return None
    path = os.path.join(take_dir, record["file"])
    if not os.path.isfile(path):
        raise ValueError(f"{take_dir}: the per-frame surface file {record['file']} is missing from the take; "
                         "track it again (or import without Per-Frame Surface)")
    first, offsets = native.read_frame_surfaces(path)
    return int(first), offsets


SURFACE_CACHE = os.path.join("blender_cache", "surface_frames.pc2")
PC2_HEADER = np.dtype([("magic", "S12"), ("version", "<i4"), ("vertices", "<i4"), ("start", "<f4"),
                       ("sampling", "<f4"), ("frames", "<i4")])


def surface_cache(native, take_dir, manifest, rest_positions):
    """A point cache (PC2, what Blender's Mesh Cache modifier reads) of the double's rest mesh
    for every frame with its own surface: frame k holds the rest vertices of source frame
    first + k. Derived from surface_frames.kgsurf and kept in the take (blender_cache/) so a
    saved .blend keeps finding it; rebuilt when older than the take's surfaces or mesh.
    Returns (path, first frame) or None when the take has no per-frame surfaces."""
    surfaces = frame_surfaces(native, take_dir, manifest)
    if surfaces is None:
        return None
    first, offsets = surfaces
    if offsets.shape[1] != len(rest_positions):
        raise ValueError(f"{take_dir}: the per-frame surfaces are of another body mesh ({offsets.shape[1]} vertices, "
                         f"the mesh has {len(rest_positions)}); track the take again")
    path = os.path.join(take_dir, SURFACE_CACHE)
    mesh_file = mesh_path(take_dir, manifest)
    # The rest mesh comes from the mesh file and the body model in take.json.
    sources = [mesh_file, os.path.join(take_dir, manifest["body_model"]["mesh"]["frame_surfaces"]["file"]),
               os.path.join(take_dir, "take.json")]
    if _cache_is_fresh(path, sources, len(offsets), len(rest_positions)):
        return path, first
    # Skinning is linear in the offsets: a vertex moved d along its bind normal rests at
    # rest + d * (the normal skinned to the rest pose), which is the mesh moved by 1 m less the rest.
    moved, _ = native.pose_body_mesh(mesh_file, manifest["body_model"], ZERO_POSE,
                                     offsets=np.ones(len(rest_positions), np.float32))
    direction = (moved @ rig.REST.T - rest_positions).astype(np.float32)
    try:
        write_point_cache(path, rest_positions, direction, offsets, first)
    except OSError:
        # A take on a read-only disk: the cache goes to the temporary folder (rebuilt after a reboot).
        import hashlib
        import tempfile
        key = hashlib.sha1(os.path.abspath(take_dir).encode()).hexdigest()[:12]
        path = os.path.join(tempfile.gettempdir(), "kagemusha_cache", key, "surface_frames.pc2")
        write_point_cache(path, rest_positions, direction, offsets, first)
    return path, first


def _cache_is_fresh(path, sources, frames, vertices):
    try:
        header = np.fromfile(path, PC2_HEADER, count=1)[0]
        newest = max(os.path.getmtime(p) for p in sources)
        return (os.path.getmtime(path) >= newest and header["frames"] == frames and header["vertices"] == vertices
                and os.path.getsize(path) == PC2_HEADER.itemsize + 12 * frames * vertices)
    except (OSError, IndexError, ValueError):
        return False


def write_point_cache(path, rest_positions, direction, offsets, first):
    """PC2: 32-byte header, then per frame every vertex's x, y, z (float32), written a few frames at
    a time to a temporary file that replaces `path` only when complete."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    header = np.array([(b"POINTCACHE2", 1, len(rest_positions), float(first), 1.0, len(offsets))], PC2_HEADER)
    temporary = f"{path}.{os.getpid()}.tmp"
    try:
        with open(temporary, "wb") as out:
            out.write(header.tobytes())
            for start in range(0, len(offsets), 64):
                block = offsets[start:start + 64, :, None] * direction[None] + rest_positions[None]
                out.write(block.astype("<f4").tobytes())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise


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


# The tracking stage's marks an artist checks first, as timeline markers: where the track started, the
# keys set by hand, where it restarted, and where each stretch it lost begins.
MARKER_OF_FLAG = (("track_anchor", "anchor"), ("track_key", "key"), ("reinitialised", "restart"))
TRACKING_MARKER_NAMES = tuple(name for _, name in MARKER_OF_FLAG) + ("lost",)


def tracking_markers(manifest):
    """[(frame, name)] in frame order: "anchor", "key" and "restart" on the frames flagged so, and "lost"
    on the first frame of every run of frames flagged track_lost."""
    markers, was_lost = [], False
    for f in manifest["frames"]:
        flags = f["quality"]["flags"]
        markers += [(f["index"], name) for flag, name in MARKER_OF_FLAG if flag in flags]
        lost = "track_lost" in flags
        if lost and not was_lost:
            markers.append((f["index"], "lost"))
        was_lost = lost
    return markers
