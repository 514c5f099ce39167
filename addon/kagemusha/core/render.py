"""`./kagemusha render`: the take's double filmed from a chosen camera, composited over a background,
written to a video (plain Python around a headless Blender; no bpy here).

Blender renders the person alone (transparent film); the background is laid in here:
a plain colour, an image, the source video's own frames - the plate - or the room without
the person (the take's room plate, made by the texture stage). The last two are seen only
from the source camera (any other camera would need the scene behind the person in 3D);
the room is the one to re-film an edited or retargeted motion into, where the plate would
still show the original person.
"""
import json
import os
import shutil
import subprocess
import tempfile

import cv2
import numpy as np

from . import double, motion_takes, views

ADDON_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCRIPT = os.path.join(ADDON_ROOT, "kagemusha", "blender", "render_script.py")
NAMED_COLOURS = {"grey": (128, 128, 128), "black": (0, 0, 0), "white": (255, 255, 255), "green": (0, 177, 64),
                 "blue": (255, 120, 0)}


def _srgb_to_linear_table():
    code = np.arange(256, dtype=np.float64) / 255.0
    return np.where(code <= 0.04045, code / 12.92, ((code + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _linear_to_srgb_table(steps=65536):
    light = np.arange(steps, dtype=np.float64) / (steps - 1)
    code = np.where(light <= 0.0031308, light * 12.92, 1.055 * light ** (1 / 2.4) - 0.055)
    return (255.0 * code).astype(np.float32)


# The sRGB transfer curve both ways (IEC 61966-2-1, Blender's "Standard" view), as tables.
TO_LINEAR = _srgb_to_linear_table()
TO_SRGB = _linear_to_srgb_table()


def over(person_srgb, alpha, base_srgb):
    """The person (8-bit sRGB, straight alpha as Blender writes it) laid over the background in linear
    light, as a camera's pixel mixes the person's edge with what is behind: mixing the sRGB code values
    instead makes every rim pixel darker than the camera saw it (half a bright shirt over a dark wall:
    ~10 grey levels). `alpha` float in [0, 1], one channel; returns 8-bit sRGB."""
    light = TO_LINEAR[base_srgb] * (1.0 - alpha) + TO_LINEAR[person_srgb] * alpha
    return _to_srgb(light)


def _to_srgb(light):
    steps = TO_SRGB.size - 1
    return TO_SRGB[np.clip(light * steps + 0.5, 0, steps).astype(np.int32)].round().astype(np.uint8)


def parse_colour(text):
    """'grey', '#rrggbb' -> BGR tuple."""
    if text in NAMED_COLOURS:
        return NAMED_COLOURS[text]
    if len(text) == 7 and text.startswith("#"):
        r, g, b = (int(text[i:i + 2], 16) for i in (1, 3, 5))
        return (b, g, r)
    raise ValueError(f"background colour '{text}': use a name ({', '.join(NAMED_COLOURS)}) or #rrggbb")


def render(native, take, output, view, background="color", colour="grey", image=None, engine="eevee", samples=32,
           scale=1.0, frames=None, step=1, blender="blender", progress=None, frame_textures=None, lens=True):
    """Render; returns a summary dict. `view`: {"source": True} or {"orbit", "elevation", "distance"} or
    {"calibration", "camera"}. `frames`: (first, last) source frames, inclusive; `step`: every step-th of
    them, counted from first. `frame_textures`: the take's per-frame textures where it has them (else the
    whole clip's atlas); None: from the source camera only (see uses_frame_textures). `lens`: a real
    camera's lens distortion applied (else Blender's pinhole image).
    Raises ValueError for choices that cannot work."""
    check_output(output)
    frame_textures = uses_frame_textures(view) if frame_textures is None else frame_textures
    step = int(step)
    if step < 1:
        raise ValueError(f"frame step {step}: render every step-th frame with a step of 1 or more")
    manifest = native.read_take(take)
    if background == "plate" and not motion_takes.frames_follow_video(manifest):
        raise ValueError("this take's motion was not filmed (it comes from %s): it has no plate; use --background "
                         "color or image" % os.path.basename(manifest["source"]["path"]))
    if background == "plate" and not view.get("source"):
        raise ValueError("the source plate is only seen from the source camera; use --background color or image "
                         "for a new viewpoint (or render the source view)")
    if background == "none" and not is_frame_folder(output):
        raise ValueError("--background none keeps the person's alpha, which an MPEG-4 video cannot hold: name a "
                         "folder (ending in /) for a PNG per frame with its alpha")
    if background == "room":
        image = room_plate(manifest, take, view)
    if background == "image" and not (image and os.path.isfile(image)):
        raise ValueError(f"background image '{image}' not found")
    fill = parse_colour(colour) if background == "color" else None
    # Before Blender starts: a calibration without the named camera is a clear error here.
    camera = real_camera_of_view(native, manifest, view)
    first, last = frames if frames else (manifest["frame_range"]["begin"], manifest["frame_range"]["end"] - 1)
    work = tempfile.mkdtemp(prefix=".kagemusha-render-", dir=os.path.dirname(os.path.abspath(output)))
    try:
        settings_path = os.path.join(work, "settings.json")
        json.dump({"addon_root": ADDON_ROOT, "take": os.path.abspath(take), "frames_dir": work, "view": view,
                   "engine": engine, "samples": samples, "scale": scale, "first": first, "last": last,
                   "step": step, "frame_textures": bool(frame_textures)},
                  open(settings_path, "w"))
        if progress:
            progress(0.05, "rendering in Blender")
        result = subprocess.run([blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python", SCRIPT,
                                 "--", settings_path], capture_output=True, text=True)
        line = next((l for l in result.stdout.splitlines() if l.startswith("KAGEMUSHA_RENDER ")), None)
        if result.returncode != 0 or line is None:
            raise RuntimeError("Blender failed to render the take:\n" + (result.stdout + result.stderr)[-2000:])
        summary = json.loads(line.split(" ", 1)[1])
        if not summary["frames"]:
            raise ValueError(f"{take}: no posed frame in {first}..{last} to render")
        if progress:
            progress(0.8, "compositing and encoding")
        # Blender films through a pinhole; the real camera's lens bends the image a little (a few pixels
        # at the edges of a 1080p frame), so the render is warped the same way before it meets the plate.
        maps = views.lens_distortion_maps(camera, *summary["size"]) if camera and lens else None
        summary["lens_distortion"] = maps is not None
        summary["frame_textures"] = bool(frame_textures) and double.frame_textures(take, manifest) is not None
        _encode(native, manifest, work, summary, output, background, fill, image, maps, step)
        summary["output"] = os.path.abspath(output)
        return summary
    finally:
        shutil.rmtree(work, ignore_errors=True)


def uses_frame_textures(view):
    """Per-frame textures by default from the source camera only. Each holds the moment as the source camera
    saw it - its light, its folds, and the colours landed where that frame's tracking put them - which is
    what a re-filmed source view needs; from another camera the clip's atlas, gathered over all the frames,
    does better. The shared recording's cam02-04 (2026-12-24): 10.47 dB PSNR with the clip's atlas against
    10.42 with per-frame atlases of 512 texels and 10.39 with the 2048 the texture stage now gives a person
    that size (docs/body-mesh.md)."""
    return bool(view.get("source"))


def room_plate(manifest, take, view):
    """The take's room without the person (room_plate.png) for the source view, or ValueError saying why not."""
    if not view.get("source"):
        raise ValueError("the room plate is the source camera's view of the room; use --background color or image "
                         "for a new viewpoint (or render the source view)")
    record = manifest.get("room")
    if not record:
        raise ValueError("this take has no room plate (it was textured before kagemusha made one, or too few of its "
                         "frames have a mask); run ./kagemusha texture on it, or use --background plate, color or image")
    path = double.room_plate_path(take, manifest)
    if path is None:
        raise ValueError(f"the take's room plate {record['plate']} is missing; run ./kagemusha texture on the take "
                         "again")
    return path


def real_camera_of_view(native, manifest, view):
    """The real camera a view films from (the source camera, a calibration camera), whose lens the render gets,
    or None for a virtual orbit camera."""
    if view.get("source"):
        return manifest["camera"]
    if view.get("calibration"):
        return views.calibration_camera(native, view["calibration"], view["camera"])
    return None


def _encode(native, manifest, work, summary, output, background, fill, image, maps=None, step=1):
    """Composite every rendered frame (warped by `maps`, lens_distortion_maps, when given) over the
    background and write the video atomically."""
    width, height = summary["size"]
    backdrop = None
    if background in ("image", "room"):
        backdrop = cv2.imread(image)
        if backdrop is None:
            raise ValueError(f"background image '{image}' cannot be read")
        backdrop = cv2.resize(backdrop, (width, height), interpolation=cv2.INTER_AREA)
    reader = native.VideoReader(manifest["source"]["path"]) if background == "plate" else None
    # Every step-th frame plays at fps/step: the motion keeps its speed.
    sink = (_PngFrames if is_frame_folder(output) else _Video)(output, manifest["fps"] / step, (width, height))
    try:
        for index in summary["frames"]:
            rgba = cv2.imread(os.path.join(work, "%06d.png" % index), cv2.IMREAD_UNCHANGED)
            if background == "plate":
                reader.seek(index)
                base = cv2.resize(reader.read(), (width, height), interpolation=cv2.INTER_AREA)
            elif backdrop is not None:
                base = backdrop
            elif fill is None:
                base = None  # background "none": the person alone
            else:
                base = np.full((height, width, 3), fill, np.uint8)
            alpha = rgba[..., 3:4].astype(np.float32) / 255.0
            if maps is None:
                # No background: the frame as Blender wrote it (straight alpha, sRGB colour).
                sink.write(index, rgba if base is None else over(rgba[..., :3], alpha, base))
                continue
            # Premultiplied linear light, so the warp blends the rim with nothing and mixes light.
            person = TO_LINEAR[rgba[..., :3]] * alpha
            warped = cv2.remap(np.dstack([person, alpha]), maps[0], maps[1], cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            person, alpha = warped[..., :3], warped[..., 3:4]
            if base is None:
                colour = _to_srgb(np.clip(person / np.maximum(alpha, 1e-6), 0.0, 1.0))
                sink.write(index, np.dstack([colour, np.round(alpha * 255.0).astype(np.uint8)]))
            else:
                sink.write(index, _to_srgb(TO_LINEAR[base] * (1.0 - alpha) + person))
        sink.commit()
    finally:
        sink.discard()


def is_frame_folder(output):
    """An output that names a folder (ends in a slash, or is one) gets a PNG per frame instead of a video."""
    return output.endswith(("/", os.sep)) or os.path.isdir(output)


def check_output(output):
    """ValueError when the render could not be written there (before Blender starts)."""
    if is_frame_folder(output):
        if os.path.isdir(output) and os.listdir(output):
            raise ValueError(f"{output} is a folder with files in it; give a new or empty folder for the PNG frames")
    elif not output.lower().endswith((".mp4", ".m4v", ".mov")):
        raise ValueError(f"{output}: write an .mp4 video, or name a folder (ending in /) for a PNG per frame")
    parent = os.path.dirname(os.path.abspath(output))  # abspath drops a folder's trailing slash
    if not os.path.isdir(parent):
        raise ValueError(f"{parent} does not exist: create it first")


class _Video:
    """An MPEG-4 video, written beside its place and moved there when complete."""

    def __init__(self, output, fps, size):
        self.output = output
        handle, self.temporary = tempfile.mkstemp(suffix=".mp4", dir=os.path.dirname(os.path.abspath(output)))
        os.close(handle)
        self.writer = cv2.VideoWriter(self.temporary, cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if not self.writer.isOpened():
            self.discard()
            raise RuntimeError(f"OpenCV cannot write an MPEG-4 video to {output}")

    def write(self, index, frame):
        self.writer.write(frame)

    def commit(self):
        self.writer.release()
        os.chmod(self.temporary, 0o666 & ~_umask())   # mkstemp makes it private; a video is for everyone
        os.replace(self.temporary, self.output)

    def discard(self):
        if os.path.exists(self.temporary):
            os.unlink(self.temporary)


class _PngFrames:
    """A lossless PNG per frame, named by its source frame (000042.png), for compositing and for
    measuring (the MPEG-4 video re-encodes a real frame of the ground-truth walk at 33.6 dB PSNR in
    the person). Written into a folder beside the target and moved into place when complete."""

    def __init__(self, output, fps, size):
        self.output = os.path.abspath(output)
        self.staging = tempfile.mkdtemp(prefix=".kagemusha-frames-", dir=os.path.dirname(self.output))

    def write(self, index, frame):
        if not cv2.imwrite(os.path.join(self.staging, "%06d.png" % index), frame):
            raise RuntimeError(f"cannot write frame {index} into {self.staging}")

    def commit(self):
        os.chmod(self.staging, 0o777 & ~_umask())
        if os.path.isdir(self.output):
            os.rmdir(self.output)  # empty (check_output): the finished frames take its place
        os.replace(self.staging, self.output)

    def discard(self):
        shutil.rmtree(self.staging, ignore_errors=True)


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask
