"""Render a take's double from a chosen camera, inside `blender -b` (run by `./kagemusha render`).

    blender -b --factory-startup --python render_script.py -- SETTINGS.json

SETTINGS: {"addon_root", "take", "frames_dir", "view": {"orbit", "elevation", "distance", "calibration",
"camera", "source"}, "engine", "samples", "scale", "first", "last", "step", "frame_textures"}. Writes RGBA PNG frames
(transparent film: the caller composites the background) named by source frame number, and
prints one line "KAGEMUSHA_RENDER {json}" with what it rendered.
"""
import json
import os
import sys
import time

import addon_utils
import bpy

settings = json.load(open(sys.argv[sys.argv.index("--") + 1]))
sys.path.insert(0, settings["addon_root"])
addon_utils.enable("kagemusha", default_set=True, handle_error=None)
import kagemusha_native as native  # noqa: E402  (put on sys.path by the add-on's loader)

from kagemusha.blender import double_ops  # noqa: E402

for name in ("Cube", "Light", "Camera"):  # the factory scene's own objects
    if name in bpy.data.objects:
        bpy.data.objects.remove(bpy.data.objects[name], do_unlink=True)
scene = bpy.context.scene
scene.kagemusha.take_dir = settings["take"]
scene.kagemusha.use_frame_textures = settings.get("frame_textures", True)
started = time.monotonic()
if bpy.ops.kagemusha.import_take() != {"FINISHED"}:
    sys.exit("import failed")
manifest = native.read_take(settings["take"])
view = settings["view"]
if view.get("source"):
    scene.camera = bpy.data.objects["KagemushaSourceCamera"]
else:
    double_ops.add_view_camera(bpy.context, native, manifest, view.get("orbit", 0.0), view.get("elevation", 0.0),
                               view.get("distance", 0.0), view.get("calibration", ""), view.get("camera", ""))
imported = time.monotonic() - started

engines = {item.identifier for item in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
engine = {"eevee": "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in engines else "BLENDER_EEVEE",
          "cycles": "CYCLES", "workbench": "BLENDER_WORKBENCH"}[settings["engine"]]
scene.render.engine = engine
if engine == "CYCLES":
    scene.cycles.samples = settings["samples"]
    scene.cycles.use_denoising = False  # Debian's Blender has no OIDN
if engine == "BLENDER_WORKBENCH":
    # The atlas as it is, unlit: what image comparisons with the source need.
    scene.display.shading.light = "FLAT"
    scene.display.shading.color_type = "TEXTURE"
scene.render.film_transparent = True
# Colours as the video has them (Blender 3.x defaults to Filmic, which flattens them).
scene.view_settings.view_transform = "Standard"
scene.render.resolution_percentage = int(round(100 * settings["scale"]))
scene.render.image_settings.file_format = "PNG"
scene.render.image_settings.color_mode = "RGBA"
# The atlas already holds the light the person was filmed in, so the double is lit evenly - a white
# world and no lamp: a diffuse surface under it shows its texture as captured, darkened only where
# the body shades itself (Cycles), instead of the scene's light counted twice.
scene.world = scene.world or bpy.data.worlds.new("KagemushaWorld")
scene.world.use_nodes = True
background = next(n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND")
background.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
background.inputs["Strength"].default_value = 1.0

frames = [f["index"] for f in manifest["frames"] if f.get("pose")]
step = max(1, int(settings.get("step", 1)))
frames = [f for f in frames if settings["first"] <= f <= settings["last"] and (f - settings["first"]) % step == 0]
per_frame = []
for index in frames:
    scene.frame_set(index)
    scene.render.filepath = os.path.join(settings["frames_dir"], "%06d.png" % index)
    t0 = time.monotonic()
    bpy.ops.render.render(write_still=True)
    per_frame.append(time.monotonic() - t0)
print("KAGEMUSHA_RENDER " + json.dumps({"frames": frames, "engine": engine, "import_s": imported,
                                          "render_s_per_frame": sum(per_frame) / max(1, len(per_frame)),
                                          "size": [scene.render.resolution_x * scene.render.resolution_percentage // 100,
                                                   scene.render.resolution_y * scene.render.resolution_percentage // 100]}))
