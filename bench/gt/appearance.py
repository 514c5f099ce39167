"""Seeded clothing / skin / hair for the MakeHuman body, as materials on face regions."""
import random

import bpy
import numpy as np

import materials

SKIN_TONES = {
    "very light": (0.80, 0.60, 0.50), "light": (0.70, 0.48, 0.36), "medium": (0.52, 0.33, 0.22),
    "tan": (0.40, 0.24, 0.14), "brown": (0.24, 0.13, 0.07), "dark brown": (0.12, 0.06, 0.035),
}
HAIR = {"black": (0.01, 0.01, 0.01), "dark brown": (0.05, 0.025, 0.012), "brown": (0.15, 0.07, 0.03),
        "blond": (0.55, 0.40, 0.18), "red": (0.35, 0.08, 0.02), "grey": (0.40, 0.40, 0.40)}
SHIRT_COLOURS = ["red", "orange", "yellow", "green", "teal", "light blue", "blue", "purple",
                 "pink", "white", "grey", "black", "beige", "olive"]
LEG_COLOURS = ["denim", "black", "grey", "khaki", "navy", "brown", "beige", "olive", "light grey"]
PATTERNS = ["plain", "stripes", "checks", "dots", "noise"]
SHOE_COLOURS = ["black", "white", "brown", "grey"]


def _pattern_spec(rng, colours):
    first = rng.choice(colours)
    second = rng.choice([c for c in materials.PALETTE if c != first])
    pattern = rng.choice(PATTERNS)
    scale = {"stripes": rng.choice([0.02, 0.04, 0.08]), "checks": rng.choice([0.03, 0.06, 0.1]),
             "dots": rng.choice([0.03, 0.05]), "noise": rng.choice([0.05, 0.1])}.get(pattern, 0.05)
    spec = {"pattern": pattern, "colour": first, "scale": scale}
    if pattern != "plain":
        spec["colour2"] = second
    return spec


def choose(seed):
    """The appearance as structured fields (deterministic in the seed)."""
    rng = random.Random("appearance-%d" % seed)
    shirt = _pattern_spec(rng, SHIRT_COLOURS)
    shirt["sleeves"] = rng.choice(["short", "long"])
    legs = _pattern_spec(rng, LEG_COLOURS)
    if legs["pattern"] in ("dots", "noise"):
        legs = {"pattern": "plain", "colour": legs["colour"], "scale": 0.05}
    legs["garment"] = rng.choice(["trousers", "trousers", "shorts"])
    return {
        "seed": seed,
        "skin": {"tone": rng.choice(list(SKIN_TONES))},
        "hair": {"colour": rng.choice(list(HAIR)), "style": rng.choice(["short cap", "long back"])},
        "shirt": shirt, "legwear": legs,
        "shoes": {"colour": rng.choice(SHOE_COLOURS)},
    }


def describe(fields):
    def garment(spec, noun):
        if spec["pattern"] == "plain":
            return "%s %s" % (spec["colour"], noun)
        adjective = {"stripes": "striped", "checks": "checked", "dots": "dotted",
                     "noise": "mottled"}[spec["pattern"]]
        return "%s-and-%s %s %s" % (spec["colour"], spec["colour2"], adjective, noun)
    shirt = fields["shirt"]
    return "%s, %s, %s shoes, %s hair (%s), %s skin" % (
        garment(shirt, "%s-sleeved shirt" % shirt["sleeves"]),
        garment(fields["legwear"], fields["legwear"]["garment"]),
        fields["shoes"]["colour"], fields["hair"]["colour"], fields["hair"]["style"],
        fields["skin"]["tone"])


# --- face regions on the rest (A-pose) mesh --------------------------------------

def _dominant_bone(body):
    names = [g.name for g in body.vertex_groups]
    best = np.full(len(body.data.vertices), -1)
    best_w = np.zeros(len(body.data.vertices))
    for v in body.data.vertices:
        for g in v.groups:
            if g.weight > best_w[v.index]:
                best_w[v.index], best[v.index] = g.weight, g.group
    return [names[i] if i >= 0 else "" for i in best]


def _face_mask_values(body, face_mask_path):
    """Mean value of the MakeHuman face-mask texture at each polygon's UVs (1 = face)."""
    image = bpy.data.images.load(face_mask_path, check_existing=True)
    w, h = image.size
    pixels = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    red = pixels.reshape(h, w, 4)[:, :, 0]          # Blender rows go bottom-up, like UV v
    uv = np.empty(len(body.data.loops) * 2, dtype=np.float32)
    body.data.uv_layers[0].data.foreach_get("uv", uv)
    uv = uv.reshape(-1, 2)
    values = np.zeros(len(body.data.polygons))
    for poly in body.data.polygons:
        u, v = uv[poly.loop_start:poly.loop_start + poly.loop_total].mean(axis=0)
        values[poly.index] = red[int(np.clip(v, 0, 1) * (h - 1)), int(np.clip(u, 0, 1) * (w - 1))]
    return values


def _region(bone, centre, joints, fields, face_value):
    """Which material a polygon gets, from its dominant bone and rest position."""
    z = centre[2]
    side = "Left" if centre[0] > 0 else "Right"
    if bone in ("Head", "Neck1"):
        eye = joints["eye"]
        if face_value > 0.5:
            return "skin"
        behind = centre[1] > eye[1] + 0.04
        long_hair = fields["hair"]["style"] == "long back"
        if z > eye[2] + 0.035 or (behind and z > eye[2] - (0.09 if long_hair else 0.03)):
            return "hair"
        return "skin"
    if "Foot" in bone or "Toe" in bone:
        return "shoes" if z < joints["ankle"][2] + 0.04 else "skin"
    if "Hand" in bone or "Finger" in bone or "Thumb" in bone:
        return "skin"
    if "Arm" in bone:                                   # LeftArm, LeftForeArm
        shoulder, wrist = joints[side + "shoulder"], joints[side + "wrist"]
        s = np.dot(centre - shoulder, wrist - shoulder) / np.dot(wrist - shoulder, wrist - shoulder)
        limit = 0.3 if fields["shirt"]["sleeves"] == "short" else 0.93
        return "shirt" if s < limit else "skin"
    if z > joints["neck"][2] - 0.01:
        return "skin"
    if z > joints["waist"][2]:
        return "shirt"
    knee, ankle = joints["knee"][2], joints["ankle"][2]
    bottom = knee + 0.08 if fields["legwear"]["garment"] == "shorts" else ankle + 0.06
    return "legwear" if z > bottom else "skin"


def apply(actor, fields):
    """Create the materials and assign every body polygon to one of them."""
    body, c = actor.body, actor.centroids
    verts = np.array([v.co for v in body.data.vertices])
    bbox_min, bbox_size = verts.min(axis=0), verts.max(axis=0) - verts.min(axis=0)
    joints = {"eye": c["joint-l-eye"], "neck": c["joint-neck"], "waist": c["joint-spine-4"] + np.array([0.0, 0.0, 0.03]),
              "knee": c["joint-l-knee"], "ankle": c["joint-l-ankle"],
              "Leftshoulder": c["joint-l-shoulder"], "Leftwrist": c["joint-l-hand"],
              "Rightshoulder": c["joint-r-shoulder"], "Rightwrist": c["joint-r-hand"]}
    skin_colour = SKIN_TONES[fields["skin"]["tone"]]
    specs = {
        "skin": {"pattern": "plain", "colour": skin_colour, "roughness": 0.5},
        "hair": {"pattern": "noise", "colour": HAIR[fields["hair"]["colour"]],
                 "colour2": tuple(x * 0.6 for x in HAIR[fields["hair"]["colour"]]), "scale": 0.01,
                 "roughness": 0.8},
        "shirt": fields["shirt"], "legwear": fields["legwear"],
        "shoes": {"pattern": "plain", "colour": fields["shoes"]["colour"], "roughness": 0.4},
    }
    order = list(specs)
    for name in order:
        mat = materials.make_material("actor_" + name, specs[name], bbox_min, bbox_size)
        mat.shadow_method = "NONE"       # keep the clean plate valid: no actor shadows
        body.data.materials.append(mat)
    dominant = _dominant_bone(body)
    face_values = _face_mask_values(body, actor.face_mask_path)
    indices = np.zeros(len(body.data.polygons), dtype=np.int32)
    for poly in body.data.polygons:
        bones = [dominant[v] for v in poly.vertices]
        bone = max(set(bones), key=bones.count)
        centre = verts[list(poly.vertices)].mean(axis=0)
        indices[poly.index] = order.index(_region(bone, centre, joints, fields, face_values[poly.index]))
    body.data.polygons.foreach_set("material_index", indices)
    eye_mat = materials.make_material("actor_eyes", {"pattern": "plain", "colour": (0.02, 0.015, 0.01),
                                                      "roughness": 0.2})
    eye_mat.shadow_method = "NONE"
    return eye_mat
