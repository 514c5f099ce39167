"""Shader-node helpers: plain, striped, checked and printed (dotted) materials."""
import bpy

# Named colours so that the appearance can be written in words.
PALETTE = {
    "red": (0.60, 0.05, 0.05), "dark red": (0.30, 0.02, 0.03), "orange": (0.80, 0.30, 0.03),
    "yellow": (0.85, 0.70, 0.08), "green": (0.08, 0.40, 0.10), "olive": (0.30, 0.32, 0.08),
    "teal": (0.03, 0.35, 0.35), "light blue": (0.35, 0.55, 0.85), "blue": (0.05, 0.12, 0.55),
    "navy": (0.02, 0.03, 0.15), "purple": (0.30, 0.08, 0.45), "pink": (0.85, 0.35, 0.50),
    "white": (0.85, 0.85, 0.85), "light grey": (0.55, 0.55, 0.55), "grey": (0.25, 0.25, 0.25),
    "black": (0.02, 0.02, 0.02), "beige": (0.65, 0.55, 0.38), "brown": (0.25, 0.12, 0.05),
    "denim": (0.10, 0.17, 0.32), "khaki": (0.45, 0.40, 0.25),
}


def _principled(name, roughness=0.6):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    bsdf = nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Specular"].default_value = 0.3
    return mat, bsdf


def _metric_coordinates(mat, bbox_min, bbox_size):
    """Rest-pose coordinates in metres: Generated coords (undeformed) scaled to the bbox.

    Generated coordinates follow the skin when the armature deforms it, so the
    pattern moves with the cloth instead of swimming through it.
    """
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Scale"].default_value = bbox_size
    mapping.inputs["Location"].default_value = bbox_min
    links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    return mapping.outputs["Vector"]


def _mix(mat, factor_socket, colour_a, colour_b):
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    mix = nodes.new("ShaderNodeMixRGB")
    links.new(factor_socket, mix.inputs["Fac"])
    mix.inputs["Color1"].default_value = (*colour_a, 1.0)
    mix.inputs["Color2"].default_value = (*colour_b, 1.0)
    links.new(mix.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])


def _math(mat, op, a, b=None):
    node = mat.node_tree.nodes.new("ShaderNodeMath")
    node.operation = op
    for i, value in enumerate((a, b)):
        if value is None:
            continue
        if isinstance(value, (int, float)):
            node.inputs[i].default_value = value
        else:
            mat.node_tree.links.new(value, node.inputs[i])
    return node.outputs[0]


def _component(mat, vector_socket, axis):
    sep = mat.node_tree.nodes.new("ShaderNodeSeparateXYZ")
    mat.node_tree.links.new(vector_socket, sep.inputs[0])
    return sep.outputs["XYZ".index(axis)]


def make_material(name, spec, bbox_min=(0, 0, 0), bbox_size=(1, 1, 1), coords=None):
    """spec: {"pattern": plain|stripes|checks|dots, "colour", "colour2", "scale" (m)}."""
    mat, bsdf = _principled(name, spec.get("roughness", 0.6))
    colour = PALETTE[spec["colour"]] if isinstance(spec["colour"], str) else spec["colour"]
    colour2 = spec.get("colour2")
    colour2 = PALETTE[colour2] if isinstance(colour2, str) else colour2
    mat.diffuse_color = (*colour, 1.0)       # used by the workbench engine
    pattern = spec.get("pattern", "plain")
    if pattern == "plain":
        bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
        return mat
    vector = coords(mat) if coords else _metric_coordinates(mat, bbox_min, bbox_size)
    period = spec.get("scale", 0.05)
    if pattern == "stripes":
        z = _component(mat, vector, spec.get("axis", "Z"))
        phase = _math(mat, "FRACT", _math(mat, "DIVIDE", z, period))
        _mix(mat, _math(mat, "LESS_THAN", phase, 0.5), colour, colour2)
    elif pattern == "checks":
        checker = mat.node_tree.nodes.new("ShaderNodeTexChecker")
        checker.inputs["Scale"].default_value = 1.0 / period
        mat.node_tree.links.new(vector, checker.inputs["Vector"])
        _mix(mat, checker.outputs["Fac"], colour, colour2)
    elif pattern == "dots":
        voronoi = mat.node_tree.nodes.new("ShaderNodeTexVoronoi")
        voronoi.inputs["Scale"].default_value = 1.0 / period
        mat.node_tree.links.new(vector, voronoi.inputs["Vector"])
        _mix(mat, _math(mat, "LESS_THAN", voronoi.outputs["Distance"], 0.3), colour2, colour)
    elif pattern == "noise":
        noise = mat.node_tree.nodes.new("ShaderNodeTexNoise")
        noise.inputs["Scale"].default_value = 1.0 / period
        noise.inputs["Detail"].default_value = 4.0
        mat.node_tree.links.new(vector, noise.inputs["Vector"])
        _mix(mat, _math(mat, "GREATER_THAN", noise.outputs["Fac"], 0.5), colour, colour2)
    elif pattern == "bricks":
        bricks = mat.node_tree.nodes.new("ShaderNodeTexBrick")
        bricks.inputs["Scale"].default_value = 1.0 / period
        bricks.inputs["Color1"].default_value = (*colour, 1.0)
        bricks.inputs["Color2"].default_value = (*[c * 0.8 for c in colour], 1.0)
        bricks.inputs["Mortar"].default_value = (*colour2, 1.0)
        mat.node_tree.links.new(vector, bricks.inputs["Vector"])
        mat.node_tree.links.new(bricks.outputs["Color"], bsdf.inputs["Base Color"])
    else:
        raise ValueError("unknown pattern %r" % pattern)
    return mat


def object_coordinates(mat):
    """Object-space coordinates (for static props and room surfaces)."""
    coords = mat.node_tree.nodes.new("ShaderNodeTexCoord")
    return coords.outputs["Object"]


def world_coordinates(mat):
    geometry = mat.node_tree.nodes.new("ShaderNodeNewGeometry")
    return geometry.outputs["Position"]
