"""MakeHuman hm08 base mesh + CMU-MB armature, built in Blender from the CC0 assets."""
import json
import os
from types import SimpleNamespace

import bpy
import numpy as np
from mathutils import Euler, Matrix

DECIMETRE = 0.1


def obj_to_blender(v):
    """base.obj is in decimetres, +Y up, facing +Z -> metres, +Z up, facing -Y."""
    v = np.asarray(v, float) * DECIMETRE
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def read_obj(path):
    """Vertices (N,3) Blender axes, UVs (M,2) and faces per group [(verts, uvs)]."""
    verts, uvs, groups, current = [], [], {}, None
    with open(path, "r") as handle:
        for line in handle:
            if line.startswith("v "):
                verts.append(line.split()[1:4])
            elif line.startswith("vt "):
                uvs.append(line.split()[1:3])
            elif line.startswith("g "):
                current = groups.setdefault(line.split()[1], [])
            elif line.startswith("f ") and current is not None:
                corners = [c.split("/") for c in line.split()[1:]]
                current.append(([int(c[0]) - 1 for c in corners],
                                [int(c[1]) - 1 if len(c) > 1 and c[1] else -1 for c in corners]))
    return obj_to_blender(np.array(verts, float)), np.array(uvs, float), groups


def joint_centroids(verts, groups):
    """Centroid of each `joint-*` cube: the rig's joint positions."""
    return {name: verts[sorted({v for f, _ in faces for v in f})].mean(axis=0)
            for name, faces in groups.items() if name.startswith("joint-")}


def build_body_mesh(verts, uvs, body_faces, name="actor_body"):
    """Mesh of the `body` group only; returns the object and old->new vertex map."""
    used = sorted({v for f, _ in body_faces for v in f})
    remap = {old: new for new, old in enumerate(used)}
    faces = [[remap[v] for v in f] for f, _ in body_faces]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts[used].tolist(), [], faces)
    uv_layer = mesh.uv_layers.new(name="UVMap")
    loop_uvs = [uvs[u] if u >= 0 else (0.0, 0.0) for _, fu in body_faces for u in fu]
    uv_layer.data.foreach_set("uv", np.array(loop_uvs, dtype=np.float32).ravel())
    for poly in mesh.polygons:
        poly.use_smooth = True
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj, remap


def joint_position(spec, centroids, verts):
    if spec.get("strategy") == "CUBE" and spec.get("cube_name") in centroids:
        return centroids[spec["cube_name"]]
    if spec.get("strategy") == "MEAN" and spec.get("vertex_indices"):
        return verts[spec["vertex_indices"]].mean(axis=0)
    return np.array(spec["default_position"], float)


def bone_order(rig_spec):
    """Bones sorted parents-first."""
    order, placed = [], set()
    while len(order) < len(rig_spec):
        for name, spec in sorted(rig_spec.items()):
            parent = spec.get("parent") or None
            if name not in placed and (parent is None or parent in placed):
                order.append(name)
                placed.add(name)
    return order


def build_armature(rig_spec, centroids, verts, name="actor_rig"):
    data = bpy.data.armatures.new(name)
    arm = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    order = bone_order(rig_spec)
    for bone in order:
        spec = rig_spec[bone]
        eb = data.edit_bones.new(bone)
        eb.head = joint_position(spec["head"], centroids, verts).tolist()
        eb.tail = joint_position(spec["tail"], centroids, verts).tolist()
        eb.roll = spec.get("roll", 0.0)
    for bone in order:
        parent = rig_spec[bone].get("parent")
        if parent:
            data.edit_bones[bone].parent = data.edit_bones[parent]
            data.edit_bones[bone].use_connect = False
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm, order


def bind_weights(body, arm, weights, remap):
    for bone, pairs in weights.items():
        group = body.vertex_groups.new(name=bone)
        for old, w in pairs:
            new = remap.get(old)
            if new is not None and w > 0:
                group.add([new], w, "REPLACE")
    body.parent = arm
    modifier = body.modifiers.new("armature", "ARMATURE")
    modifier.object = arm


def rig_description(arm, order, tpose_euler):
    """Rest matrices, rest-relative transforms and T-pose world rotations (numpy)."""
    bones = arm.data.bones
    rest = {b: np.array(bones[b].matrix_local) for b in order}
    parents = {b: (bones[b].parent.name if bones[b].parent else None) for b in order}
    rest_relative, tpose = {}, {}
    for b in order:
        p = parents[b]
        rest_relative[b] = rest[b] if p is None else np.linalg.inv(rest[p]) @ rest[b]
        basis = np.array(Euler(tpose_euler.get(b, (0, 0, 0)), "XYZ").to_matrix().to_4x4())
        tpose[b] = (rest_relative[b] if p is None else tpose[p] @ rest_relative[b]) @ basis
    length = lambda b: bones[b].length
    leg = np.mean([length(s + "UpLeg") + length(s + "Leg") for s in ("Left", "Right")])
    return SimpleNamespace(bones=order, parents=parents, rest=rest, rest_relative=rest_relative,
                           tpose_rot={b: m[:3, :3] for b, m in tpose.items()},
                           tpose=tpose, leg_length=float(leg))


def add_eyes(arm, centroids, material):
    """Two small dark spheres at the eye joint cubes, parented to the head bone."""
    eyes = []
    for side in ("l", "r"):
        centre = centroids.get("joint-%s-eye" % side)
        if centre is None:
            continue
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.012, location=centre.tolist(), segments=12, ring_count=8)
        eye = bpy.context.active_object
        eye.name = "actor_eye_" + side
        eye.data.materials.append(material)
        world = eye.matrix_world.copy()
        eye.parent = arm
        eye.parent_type = "BONE"
        eye.parent_bone = "Head"
        eye.matrix_world = world
        eyes.append(eye)
    return eyes


def load_makehuman(data_dir):
    """Build the skinned actor; returns namespace(arm, body, rig, centroids, faces...)."""
    mh = os.path.join(data_dir, "makehuman")
    verts, uvs, groups = read_obj(os.path.join(mh, "base.obj"))
    centroids = joint_centroids(verts, groups)
    body, remap = build_body_mesh(verts, uvs, groups["body"])
    with open(os.path.join(mh, "rig.cmu_mb.json")) as handle:
        rig_spec = json.load(handle)
    with open(os.path.join(mh, "weights.cmu_mb.json")) as handle:
        weights = json.load(handle)["weights"]
    with open(os.path.join(mh, "t-pose.json")) as handle:
        tpose_euler = json.load(handle)["bone_rotations"]
    arm, order = build_armature(rig_spec, centroids, verts)
    bind_weights(body, arm, weights, remap)
    rig = rig_description(arm, order, tpose_euler)
    return SimpleNamespace(arm=arm, body=body, rig=rig, centroids=centroids,
                           face_mask_path=os.path.join(mh, "mpfb_face.jpg"))
