"""Blender entry point of bench/groundtruth: builds the scene, renders, exports ground truth.

Run as: blender -b --factory-startup --python-exit-code 1 --python bench/gt/render_gt.py -- ARGS
All outputs go to --out (the wrapper passes a temporary folder and renames it when done).
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "addon"))
from kagemusha.core import bvh as bvhlib  # noqa: E402
import contact_sheet                      # noqa: E402
import scene_room                         # noqa: E402
from geometry import project             # noqa: E402

EEVEE_SAMPLES = 2          # TAA samples; a CPU (llvmpipe) render pays ~1.5 s per sample at 1080p
CYCLES_SAMPLES = 16


def log(message):
    sys.stderr.write("[gt] %s\n" % message)
    sys.stderr.flush()


def parse_args(argv):
    parser = argparse.ArgumentParser(prog="render_gt.py")
    parser.add_argument("--actor", choices=["makehuman", "procedural"], default="makehuman")
    parser.add_argument("--bvh")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", required=True)
    parser.add_argument("--fps", type=float, required=True)
    parser.add_argument("--size", required=True)
    parser.add_argument("--engine", choices=["eevee", "cycles", "workbench"], default="eevee")
    parser.add_argument("--cameras", type=int, default=4)
    parser.add_argument("--shared-data", default="")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    args.first, args.stop = [int(x) for x in args.frames.split(":")]
    args.width, args.height = [int(x) for x in args.size.lower().split("x")]
    return args


def clear_scene():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    for collection in (bpy.data.meshes, bpy.data.materials, bpy.data.cameras, bpy.data.lights):
        for block in list(collection):
            collection.remove(block)


# --- actor ---------------------------------------------------------------------------

def build_makehuman_actor(args):
    import actor_makehuman
    import animate
    import appearance
    import retarget
    motion = bvhlib.load(args.bvh)
    times = bvhlib.source_times(args.first, args.stop, motion.fps, args.fps)
    actor = actor_makehuman.load_makehuman(args.shared_data)
    fields = appearance.choose(args.seed)
    eye_material = appearance.apply(actor, fields)
    # attach the eyes while the armature is still in its rest pose (no keys yet)
    eyes = actor_makehuman.add_eyes(actor.arm, actor.centroids, eye_material)
    poses, scale = retarget.retarget(motion, actor.rig, times)
    hips = actor.rig.bones.index("Hips")
    poses[:, :, :2, 3] -= poses[:, hips, :2, 3].mean(axis=0)     # centre the clip in the room
    animate.keyframe_poses(actor.arm, actor.rig, poses)
    floor_offset = put_feet_on_floor(actor.arm, actor.body, len(times))
    fields["description"] = appearance.describe(fields)
    fields["actor"] = "makehuman hm08 (CC0), body group only, CMU-MB rig"
    info = {"bvh": os.path.abspath(args.bvh), "bvh_fps": motion.fps, "bvh_frames": len(motion.frames),
            "source_frame_of_output": times.tolist(), "retarget_scale_m_per_unit": scale,
            "floor_offset_m": floor_offset}
    return dict(arm=actor.arm, objects=[actor.body] + eyes, bones=actor.rig.bones,
                tails={"HeadTop": "Head"}, n_frames=len(times), appearance=fields, info=info)


def put_feet_on_floor(arm, body, n_frames):
    """Lift/lower the whole clip so that its lowest mesh point touches z = 0."""
    import animate
    scene = bpy.context.scene
    lowest = []
    for f in range(n_frames):
        scene.frame_set(f)
        lowest.append(animate.lowest_vertex_z(body))
    offset = -min(lowest)
    arm.location.z += offset
    return offset


def build_procedural(args):
    import actor_procedural
    times = bvhlib.source_times(args.first, args.stop, actor_procedural.NATIVE_FPS, args.fps)
    actor = actor_procedural.build(args.seed, times / actor_procedural.NATIVE_FPS)
    actor["info"] = {"source_frame_of_output": times.tolist(), "native_fps": actor_procedural.NATIVE_FPS}
    return actor


# --- render settings -----------------------------------------------------------------

def configure_render(scene, args, n_frames):
    scene.frame_start, scene.frame_end = 0, n_frames - 1
    scene.render.fps = int(round(args.fps))
    scene.render.fps_base = scene.render.fps / args.fps
    scene.render.resolution_x, scene.render.resolution_y = args.width, args.height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.image_settings.compression = 15
    scene.render.use_motion_blur = False


def configure_engine(scene, engine):
    scene.view_settings.view_transform = "Filmic"
    scene.render.film_transparent = False
    scene.render.filter_size = 1.5
    if engine == "eevee":
        scene.render.engine = "BLENDER_EEVEE"
        ee = scene.eevee
        ee.taa_render_samples = EEVEE_SAMPLES
        ee.use_gtao = ee.use_ssr = ee.use_bloom = ee.use_motion_blur = False
        ee.use_soft_shadows = False
        ee.shadow_cube_size, ee.shadow_cascade_size = "512", "2048"
    elif engine == "cycles":
        scene.render.engine = "CYCLES"
        scene.cycles.samples = CYCLES_SAMPLES
        scene.cycles.seed = 0
        scene.cycles.use_animated_seed = False
        scene.cycles.use_denoising = False
        scene.cycles.use_adaptive_sampling = False
        scene.cycles.device = "CPU"
    else:
        scene.render.engine = "BLENDER_WORKBENCH"
        shading = scene.display.shading
        shading.light, shading.color_type = "STUDIO", "MATERIAL"
        shading.show_shadows = False
        scene.display.render_aa = "8"


def configure_mask_pass(scene, actor_objects):
    """Workbench, flat white actor on black, one sample per pixel: an exact binary mask.

    The other objects stay visible (black) so props in front of the actor cut the mask.
    """
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.render_aa = "OFF"
    scene.render.filter_size = 0.0
    shading = scene.display.shading
    shading.light, shading.color_type = "FLAT", "OBJECT"
    for flag in ("show_shadows", "show_cavity", "show_object_outline", "show_specular_highlight",
                 "show_xray", "use_dof"):
        if hasattr(shading, flag):
            setattr(shading, flag, False)
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0
    scene.world.color = (0.0, 0.0, 0.0)
    scene.render.image_settings.color_mode = "BW"
    for obj in scene.objects:
        if obj.type == "MESH":
            obj.color = (1, 1, 1, 1) if obj in actor_objects else (0, 0, 0, 1)


def hide_actor_from_lighting(actor_objects):
    """Cycles: the actor casts no shadow and no bounce light, so the plate stays valid."""
    for obj in actor_objects:
        for flag in ("visible_shadow", "visible_diffuse", "visible_glossy", "visible_transmission"):
            if hasattr(obj, flag):
                setattr(obj, flag, False)


class Progress:
    """Prints "frame i/N" per rendered frame and records the render time per frame."""

    def __init__(self):
        self.label, self.total, self.done, self.start, self.times = "", 0, 0, 0.0, {}
        bpy.app.handlers.render_pre.append(self.pre)
        bpy.app.handlers.render_post.append(self.post)

    def begin(self, label, total):
        self.label, self.total, self.done = label, total, 0
        self.times[label] = []

    def pre(self, *_):
        self.start = time.perf_counter()

    def post(self, *_):
        seconds = time.perf_counter() - self.start
        self.done += 1
        self.times[self.label].append(round(seconds, 4))
        log("%s frame %d/%d (%.2f s)" % (self.label, self.done, self.total, seconds))


def render_animation(scene, camera, pattern, progress, label, n_frames):
    scene.camera = camera
    scene.render.filepath = pattern
    progress.begin(label, n_frames)
    bpy.ops.render.render(animation=True)


def render_still(scene, camera, path, progress, label):
    scene.camera = camera
    scene.frame_set(0)
    scene.render.filepath = path
    progress.begin(label, 1)
    bpy.ops.render.render(write_still=True)


# --- exports -------------------------------------------------------------------------

def collect_joints(actor, n_frames):
    import animate
    scene = bpy.context.scene
    frames = []
    for f in range(n_frames):
        scene.frame_set(f)
        frames.append(animate.joint_positions(actor["arm"], actor["bones"], actor["tails"]))
    return np.array(frames)


def check_projection(cams, calib, points):
    """Compare our OpenCV projection with Blender's own camera model (should be ~0)."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    scene = bpy.context.scene
    worst = 0.0
    for cam, c in zip(cams, calib):
        uv, _ = project(points, c["K"], c["R"], c["t"], c["dist"])
        w, h = c["image_size"]
        for p, mine in zip(points, uv):
            ndc = world_to_camera_view(scene, cam, Vector(p))
            theirs = (ndc.x * w - 0.5, (1.0 - ndc.y) * h - 0.5)
            worst = max(worst, abs(theirs[0] - mine[0]), abs(theirs[1] - mine[1]))
    if worst > 0.05:
        raise RuntimeError("camera conversion disagrees with Blender by %.3f px" % worst)
    return worst


def write_json(path, data):
    with open(path, "w") as handle:
        json.dump(data, handle, indent=1)


def encode_video(frame_dir, fps, path):
    command = ["ffmpeg", "-nostdin", "-loglevel", "error", "-y", "-framerate", "%g" % fps,
               "-i", os.path.join(frame_dir, "%06d.png"), "-c:v", "libx264", "-preset", "medium",
               "-crf", "14", "-pix_fmt", "yuv420p", "-threads", "2", "-movflags", "+faststart", path]
    subprocess.run(command, check=True)


def main():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    args = parse_args(argv)
    wall_start = time.perf_counter()
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    clear_scene()
    scene = bpy.context.scene
    actor = build_procedural(args) if args.actor == "procedural" else build_makehuman_actor(args)
    n_frames = actor["n_frames"]
    if n_frames < 1:
        raise SystemExit("no output frames in --frames %s at --fps %g" % (args.frames, args.fps))
    log("actor ready: %d output frames" % n_frames)
    scene_room.build_room(args.seed)
    configure_render(scene, args, n_frames)
    configure_engine(scene, args.engine)
    hide_actor_from_lighting(actor["objects"])

    joints3d = collect_joints(actor, n_frames)
    centre = joints3d[:, 0, :2].mean(axis=0)
    cams = [scene_room.add_camera(l) for l in scene_room.camera_layouts(args.seed, args.cameras, centre)]
    calib = [scene_room.opencv_calibration(c, args.width, args.height) for c in cams]
    projection_check = check_projection(cams, calib, joints3d[0])
    names = list(actor["bones"]) + list(actor["tails"])
    joints2d = {c["name"]: project(joints3d, c["K"], c["R"], c["t"], c["dist"]) for c in calib}

    progress = Progress()
    frame_dirs = {}
    for cam in cams:
        frame_dirs[cam.name] = os.path.join(out, "frames", cam.name)
        render_animation(scene, cam, os.path.join(frame_dirs[cam.name], "######"), progress,
                         "%s rgb" % cam.name, n_frames)
    for obj in actor["objects"]:
        obj.hide_render = True
    for cam in cams:
        render_still(scene, cam, os.path.join(out, "%s_plate.png" % cam.name), progress, "%s plate" % cam.name)
    for obj in actor["objects"]:
        obj.hide_render = False
    configure_mask_pass(scene, actor["objects"])
    for cam in cams:
        render_animation(scene, cam, os.path.join(out, "masks", cam.name, "######"), progress,
                         "%s mask" % cam.name, n_frames)

    frame_paths = {c.name: [os.path.join(frame_dirs[c.name], "%06d.png" % f) for f in range(n_frames)]
                   for c in cams}
    mask_paths = {c.name: [os.path.join(out, "masks", c.name, "%06d.png" % f) for f in range(n_frames)]
                  for c in cams}
    binarize_masks(mask_paths)
    for cam in cams:
        log("%s: encoding video" % cam.name)
        encode_video(frame_dirs[cam.name], args.fps, os.path.join(out, "%s.mp4" % cam.name))
    picks = sorted({int(round(x)) for x in np.linspace(0, n_frames - 1, min(4, n_frames))})
    import cv2
    sheet = contact_sheet.build(frame_paths, mask_paths, {k: v[0] for k, v in joints2d.items()}, names, picks)
    cv2.imwrite(os.path.join(out, "contact_sheet.png"), sheet)

    write_json(os.path.join(out, "calibration.json"), {
        "description": "kagemusha synthetic ground truth (Blender). OpenCV conventions: x_cam = R X_world + t "
                       "(metres), camera x right, y down, z forward; pixel centres at integer coordinates. "
                       "World: metres, +Z up, floor z = 0. dist is zero: Blender renders no lens distortion.",
        "cameras": calib})
    write_json(os.path.join(out, "joints3d.json"), {
        "joints": names, "fps": args.fps, "units": "m",
        "frames": np.round(joints3d, 6).tolist()})
    write_json(os.path.join(out, "joints2d.json"), {
        "joints": names, "fps": args.fps,
        "convention": "OpenCV pixels, centre of the top-left pixel is (0,0); not clipped to the image",
        "cameras": {k: {"uv": np.round(uv, 4).tolist(), "depth": np.round(z, 5).tolist()}
                    for k, (uv, z) in joints2d.items()}})
    write_json(os.path.join(out, "appearance.json"), actor["appearance"])
    write_json(os.path.join(out, "meta.json"), {
        "args": vars(args), "blender_version": bpy.app.version_string,
        "engine_samples": {"eevee": EEVEE_SAMPLES, "cycles": CYCLES_SAMPLES}.get(args.engine),
        "n_frames": n_frames, "render_seconds": progress.times,
        "projection_check_max_px": projection_check, "lens_distortion": "none (Blender cannot render it)",
        "mask": "workbench, no anti-aliasing: 255 where the actor is the visible surface at the pixel centre",
        "wall_seconds": round(time.perf_counter() - wall_start, 2), **actor["info"]})
    remove_tree(os.path.join(out, "frames"))
    log("done in %.1f s" % (time.perf_counter() - wall_start))


def binarize_masks(mask_paths):
    import cv2
    for paths in mask_paths.values():
        for path in paths:
            mask = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
            cv2.imwrite(path, np.where(mask > 127, 255, 0).astype(np.uint8))


def remove_tree(path):
    import shutil
    shutil.rmtree(path, ignore_errors=True)


if __name__ == "__main__":
    main()
