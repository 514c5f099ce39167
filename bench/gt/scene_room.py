"""Textured room with props and lights, and the calibrated cameras (bpy)."""
import math
import random

import bpy
import numpy as np
from mathutils import Matrix

import materials
from geometry import blender_to_opencv_extrinsics, look_at_rotation

ROOM_HALF = 6.0        # the room is 12 m x 12 m
WALL_HEIGHT = 3.2
SENSOR_WIDTH_MM = 36.0


def _plane(name, size, location, rotation, material):
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=location, rotation=rotation)
    obj = bpy.context.active_object
    obj.name = name
    obj.scale = (size[0], size[1], 1.0)
    obj.data.materials.append(material)
    return obj


def _box(name, size, location, material, rotation_z=0.0):
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=location, rotation=(0, 0, rotation_z))
    obj = bpy.context.active_object
    obj.name = name
    obj.scale = size
    obj.data.materials.append(material)
    return obj


def _surface(rng, name, pattern, colour, colour2, scale):
    spec = {"pattern": pattern, "colour": colour, "colour2": colour2, "scale": scale, "roughness": 0.8}
    return materials.make_material(name, spec, coords=materials.world_coordinates)


def build_room(seed):
    rng = random.Random("room-%d" % seed)
    floor = _surface(rng, "floor", rng.choice(["checks", "bricks"]), rng.choice(["beige", "brown", "light grey"]),
                     rng.choice(["grey", "white", "khaki"]), rng.choice([0.5, 0.8]))
    _plane("floor", (2 * ROOM_HALF, 2 * ROOM_HALF), (0, 0, 0), (0, 0, 0), floor)
    wall_colours = ["white", "beige", "light blue", "light grey", "khaki", "pink"]
    for k in range(4):
        angle = k * math.pi / 2
        centre = (ROOM_HALF * math.cos(angle), ROOM_HALF * math.sin(angle), WALL_HEIGHT / 2)
        mat = _surface(rng, "wall%d" % k, rng.choice(["noise", "bricks", "stripes"]), rng.choice(wall_colours),
                       rng.choice(["white", "grey", "beige"]), rng.choice([0.3, 0.6]))
        _plane("wall%d" % k, (2 * ROOM_HALF, WALL_HEIGHT), centre, (math.pi / 2, 0, angle + math.pi / 2), mat)
    _posters(rng)
    _props(rng)
    _lights(rng)


def _posters(rng):
    for k in range(4):
        angle = k * math.pi / 2 + rng.uniform(-0.4, 0.4)
        mat = _surface(rng, "poster%d" % k, rng.choice(["checks", "dots", "stripes"]),
                       rng.choice(["red", "blue", "green", "yellow", "black"]), "white", rng.choice([0.1, 0.2]))
        wall = k * math.pi / 2
        offset = math.tan(angle - wall) * ROOM_HALF * 0.6
        x = (ROOM_HALF - 0.02) * math.cos(wall) - offset * math.sin(wall)
        y = (ROOM_HALF - 0.02) * math.sin(wall) + offset * math.cos(wall)
        _plane("poster%d" % k, (1.2, 0.9), (x, y, 1.7), (math.pi / 2, 0, wall + math.pi / 2), mat)


def _props(rng):
    """Boxes, a chair, a table and a plant near the walls, between the camera azimuths."""
    wood = materials.make_material("wood", {"pattern": "stripes", "colour": "brown", "colour2": "beige",
                                            "scale": 0.03, "axis": "X"}, coords=materials.object_coordinates)
    card = materials.make_material("cardboard", {"pattern": "noise", "colour": "khaki", "colour2": "beige",
                                                 "scale": 0.2}, coords=materials.world_coordinates)
    pot = materials.make_material("pot", {"pattern": "plain", "colour": "dark red"})
    leaves = materials.make_material("leaves", {"pattern": "noise", "colour": "green", "colour2": "olive",
                                                "scale": 0.08}, coords=materials.world_coordinates)
    corners = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    rng.shuffle(corners)
    r = ROOM_HALF - 0.9
    (bx, by), (cx, cy), (tx, ty), (px, py) = [(r * x, r * y) for x, y in corners]
    for i, size in enumerate([0.6, 0.45, 0.35]):
        z = sum([0.6, 0.45, 0.35][:i]) + size / 2
        _box("box%d" % i, (size, size, size), (bx + 0.05 * i, by - 0.04 * i, z), card, rng.uniform(-0.5, 0.5))
    _chair(cx, cy, rng.uniform(0, 2 * math.pi), wood)
    _box("table_top", (1.2, 0.7, 0.05), (tx, ty, 0.74), wood, math.atan2(ty, tx))
    for dx in (-0.5, 0.5):
        for dy in (-0.28, 0.28):
            c, s = math.cos(math.atan2(ty, tx)), math.sin(math.atan2(ty, tx))
            _box("table_leg", (0.05, 0.05, 0.72), (tx + c * dx - s * dy, ty + s * dx + c * dy, 0.36), wood)
    bpy.ops.mesh.primitive_cylinder_add(radius=0.22, depth=0.45, location=(px, py, 0.225))
    bpy.context.active_object.data.materials.append(pot)
    bpy.ops.mesh.primitive_ico_sphere_add(radius=0.45, subdivisions=2, location=(px, py, 0.85))
    bpy.context.active_object.scale = (1.0, 1.0, 1.3)
    bpy.context.active_object.data.materials.append(leaves)


def _chair(x, y, heading, material):
    c, s = math.cos(heading), math.sin(heading)
    at = lambda dx, dy, z: (x + c * dx - s * dy, y + s * dx + c * dy, z)
    _box("chair_seat", (0.45, 0.45, 0.05), at(0, 0, 0.45), material, heading)
    _box("chair_back", (0.05, 0.45, 0.5), at(-0.2, 0, 0.72), material, heading)
    for dx in (-0.2, 0.2):
        for dy in (-0.2, 0.2):
            _box("chair_leg", (0.04, 0.04, 0.45), at(dx, dy, 0.225), material, heading)


def _lights(rng):
    sun = bpy.data.lights.new("sun", "SUN")
    sun.energy = rng.uniform(2.0, 3.5)
    sun.angle = math.radians(8)
    obj = bpy.data.objects.new("sun", sun)
    obj.rotation_euler = (math.radians(rng.uniform(30, 50)), 0, rng.uniform(0, 2 * math.pi))
    bpy.context.scene.collection.objects.link(obj)
    # A shadowless point light fills the room; only the sun casts (static) shadows,
    # which keeps EEVEE affordable on a CPU rasteriser.
    area = bpy.data.lights.new("ceiling", "POINT")
    area.energy = 900
    area.shadow_soft_size = 1.0
    area.use_shadow = False
    obj = bpy.data.objects.new("ceiling", area)
    obj.location = (0, 0, WALL_HEIGHT - 0.05)
    bpy.context.scene.collection.objects.link(obj)
    for light in (sun, area):
        light.use_contact_shadow = False
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.35, 0.35, 0.38, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    bpy.context.scene.world = world


# --- cameras ----------------------------------------------------------------------

def camera_layouts(seed, count, centre):
    """Seeded camera poses around the actor: 3.6-4.8 m away, 1.2-2.3 m high."""
    rng = random.Random("cameras-%d" % seed)
    base = rng.uniform(0, 2 * math.pi)
    layouts = []
    for k in range(count):
        azimuth = base + 2 * math.pi * k / count + math.radians(rng.uniform(-12, 12))
        radius = rng.uniform(3.6, 4.8)
        eye = (centre[0] + radius * math.cos(azimuth), centre[1] + radius * math.sin(azimuth),
               rng.uniform(1.2, 2.3))
        target = (centre[0] + rng.uniform(-0.2, 0.2), centre[1] + rng.uniform(-0.2, 0.2), rng.uniform(0.8, 1.0))
        layouts.append({"name": "cam%d" % (k + 1), "eye": eye, "target": target,
                        "lens_mm": rng.uniform(22.0, 26.0),
                        "shift": (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03))})
    return layouts


def add_camera(layout):
    data = bpy.data.cameras.new(layout["name"])
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = SENSOR_WIDTH_MM
    data.lens = layout["lens_mm"]
    data.shift_x, data.shift_y = layout["shift"]
    data.clip_start, data.clip_end = 0.05, 50.0
    obj = bpy.data.objects.new(layout["name"], data)
    rotation = look_at_rotation(layout["eye"], layout["target"])
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = rotation, layout["eye"]
    obj.matrix_world = Matrix(matrix.tolist())
    bpy.context.scene.collection.objects.link(obj)
    return obj


def opencv_calibration(cam, width, height):
    """K, R, t of a Blender camera in OpenCV conventions (pixel centres at integers).

    With sensor_fit HORIZONTAL, Blender's shift is in units of the image width;
    a positive shift_x moves the view right, i.e. the principal point left.
    """
    data = cam.data
    f = data.lens / data.sensor_width * width
    cx = width / 2.0 - data.shift_x * width - 0.5
    cy = height / 2.0 + data.shift_y * width - 0.5
    K = [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]
    world = np.array(cam.matrix_world)
    R, t = blender_to_opencv_extrinsics(world[:3, :3], world[:3, 3])
    return {"name": cam.name, "image_size": [width, height], "K": K, "dist": [0.0] * 5,
            "R": R.tolist(), "t": t.tolist(), "camera_center_world": world[:3, 3].tolist(),
            "lens_mm": data.lens, "sensor_width_mm": data.sensor_width,
            "blender_shift": [data.shift_x, data.shift_y]}
