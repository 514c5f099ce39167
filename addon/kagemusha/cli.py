"""Headless front end of the kagemusha pipeline (no bpy here).

Each verb is a thin wrapper over the native module; errors from it become a
one-line message on stderr and exit status 2, so batch scripts can rely on the
exit code. Long jobs draw a progress line on stderr.
"""
import argparse
import json
import os
import sys
import time

EXIT_BAD_INPUT = 2
EXIT_MISSING_NATIVE = 3
SILHOUETTE_MODES = ["auto", "fast", "segment", "propagate", "quality"]


def _native():
    try:
        import kagemusha_native
    except ImportError as exc:
        sys.stderr.write(
            "kagemusha: the native module kagemusha_native is not built or does not load "
            f"({exc}).\nRun `make build` in the kagemusha checkout first.\n"
        )
        sys.exit(EXIT_MISSING_NATIVE)
    return kagemusha_native


class ProgressLine:
    """Rewrites one stderr line at most 10 times a second on a terminal; in a
    log (CI, batch jobs) prints a plain line every 10 %."""

    def __init__(self, enabled):
        self.enabled = enabled
        self.interactive = sys.stderr.isatty()
        self.last = 0.0
        self.last_decile = -1

    def __call__(self, fraction, message):
        if self.enabled and not self.interactive:
            decile = int(fraction * 10)
            if decile != self.last_decile:
                self.last_decile = decile
                sys.stderr.write(f"kagemusha: {fraction * 100:5.1f}%  {message}\n")
            return True
        now = time.monotonic()
        if self.enabled and (now - self.last > 0.1 or fraction >= 1.0):
            self.last = now
            bar = "#" * int(fraction * 30)
            sys.stderr.write(f"\r[{bar:<30}] {fraction * 100:5.1f}%  {message[:60]:<60}")
            if fraction >= 1.0:
                sys.stderr.write("\n")
            sys.stderr.flush()
        return True


def cmd_silhouettes(args):
    native = _native()
    output = os.path.abspath(args.output)
    os.makedirs(os.path.dirname(output), exist_ok=True)
    report = native.extract_silhouettes(
        args.video,
        output,
        frames=args.frames or "",
        clean_plate=args.clean_plate or "",
        mattes=args.mattes or "",
        calibration=args.calib or "",
        camera=args.camera or "",
        mode=args.mode,
        work_long_side=args.work_size,
        refine_boundary=not args.no_refine,
        segmenter_model=args.segmenter_model or "",
        key_frames=args.key_frames,
        person_check=not args.no_person_check,
        progress=ProgressLine(not args.quiet),
    )
    for warning in report.get("warnings", []):
        sys.stderr.write(f"kagemusha: note: {warning}\n")
    print(json.dumps({"take": output, **report}, indent=1))
    return 0


def cmd_build_db(args):
    native = _native()
    output = os.path.abspath(args.output or native.default_database_path())
    progress = ProgressLine(not args.quiet)
    started = time.monotonic()
    db = native.SilhouetteDatabase.build(poses=args.poses, yaws=args.yaws, seed=args.seed,
                                         progress=lambda f: progress(f, "rendering model silhouettes"))
    os.makedirs(os.path.dirname(output), exist_ok=True)
    db.save(output)
    print(json.dumps({"database": output, "entries": len(db), "poses": args.poses, "yaws": args.yaws,
                      "seed": args.seed, "seconds": round(time.monotonic() - started, 2),
                      "size_bytes": os.path.getsize(output)}, indent=1))
    return 0


def cmd_init(args):
    native = _native()
    report = native.estimate_take_initial_pose(
        os.path.abspath(args.take),
        output=os.path.abspath(args.output) if args.output else "",
        database=args.database or "",
        height=args.height or 0.0,
        stride=args.stride,
        confident=args.confident,
        run_ekf=not args.no_ekf,
        refine_lengths=not args.standard_limbs,
        resolve_facing=not args.no_facing,
        pose_prior=args.pose_prior,
        keypoints=not args.no_keypoints,
        progress=ProgressLine(not args.quiet),
    )
    print(json.dumps({"take": os.path.abspath(args.output or args.take), **report}, indent=1))
    return 0


def cmd_keypoints(args):
    native = _native()
    model = args.model or native.keypoint_model()
    if not model:
        sys.stderr.write("kagemusha: no keypoint model is installed; run tools/setup_keypoints.py "
                         "(it fetches BlazePose from npm once) or give --model ONNX\n")
        return EXIT_BAD_INPUT
    report = native.detect_take_keypoints(os.path.abspath(args.take),
                                          output=os.path.abspath(args.output) if args.output else "",
                                          model=model, progress=ProgressLine(not args.quiet))
    print(json.dumps({"take": os.path.abspath(args.output or args.take), "model": model, **report}, indent=1))
    return 0


def _tracker_settings(args):
    settings = {}
    if getattr(args, "no_silhouette", False):
        settings["use_silhouette"] = False
    if getattr(args, "pose_prior", None) is not None:
        settings["pose_prior_weight"] = args.pose_prior
    if getattr(args, "no_keypoints", False):
        settings["keypoint_weight"] = 0.0
    return settings


def _track_options(args):
    options = {"smoothing": args.smoothing, "recovery": not args.no_recovery, "lost_iou": args.lost_iou,
               "key_reach": args.key_reach,
               "settings": _tracker_settings(args), "fit_surface": not args.no_surface_fit,
               "fit_frame_surfaces": not args.no_frame_surfaces}
    follow = getattr(args, "frame_surfaces_follow", "auto")
    if follow != "auto":
        options["frame_surface"] = {"masks": "mattes" if follow == "closely" else "computed"}
    if getattr(args, "no_keypoints", False):
        options["keypoint_outvote"] = 0  # the keypoints' say in restarting the track goes with them
    return options


def cmd_track(args):
    native = _native()
    report = native.track_take(os.path.abspath(args.take), output=os.path.abspath(args.output) if args.output else "",
                               progress=ProgressLine(not args.quiet), **_track_options(args))
    print(json.dumps({"take": os.path.abspath(args.output or args.take), **report}, indent=1))
    return 0


def cmd_capture(args):
    from kagemusha.core import capture

    native = _native()
    silhouettes = {"frames": args.frames or "", "clean_plate": args.clean_plate or "", "mattes": args.mattes or "",
                   "calibration": args.calib or "", "camera": args.camera or "", "mode": args.mode}
    init = {"database": args.database or "", "height": args.height or 0.0}
    reports = capture.capture(native, args.video, args.output, silhouettes=silhouettes, init=init,
                              track=_track_options(args), progress=ProgressLine(not args.quiet),
                              keypoints=not args.no_keypoints)
    for warning in reports["silhouettes"].get("warnings", []):
        sys.stderr.write(f"kagemusha: note: {warning}\n")
    if reports["keypoints"].get("skipped") == capture.NO_KEYPOINT_MODEL:
        sys.stderr.write(f"kagemusha: note: {capture.NO_KEYPOINT_MODEL}\n")
    print(json.dumps(take_summary(native.read_take(reports["take"])) | {"take": reports["take"]}, indent=1))
    return 0


def cmd_texture(args):
    native = _native()
    report = native.texture_take(os.path.abspath(args.take), output=os.path.abspath(args.output) if args.output else "",
                                 size=args.size, stride=args.stride, hold_out_every=args.hold_out_every,
                                 robust_scale=args.robust, sharpness_floor=0.0 if args.no_sharpness else 0.05,
                                 room_scale=args.room_scale,
                                 frame_window=args.frame_window, frame_texture_size=args.frame_size,
                                 room_plate=not args.no_room_plate, progress=ProgressLine(not args.quiet))
    print(json.dumps({"take": os.path.abspath(args.output or args.take), **report}, indent=1))
    return 0


def _texture_choice(args):
    """True / False when asked for per-frame textures / the clip's atlas; None: by the view
    (render.uses_frame_textures)."""
    return True if args.frame_textures else False if args.clip_texture else None


def _render_frames(text):
    """'A:B' or 'A:B:STEP' -> ((A, B - 1), STEP)."""
    parts = text.split(":")
    try:
        numbers = [int(p) for p in parts]
    except ValueError:
        numbers = []
    if len(numbers) not in (2, 3) or numbers[1] <= numbers[0] or (len(numbers) == 3 and numbers[2] < 1):
        raise ValueError(f"--frames {text}: give A:B (source frames A..B-1) or A:B:STEP (every STEP-th of them), "
                         "with A < B and STEP >= 1")
    return (numbers[0], numbers[1] - 1), (numbers[2] if len(numbers) == 3 else 1)


def cmd_render(args):
    from kagemusha.core import render

    native = _native()
    if args.calib and not args.camera:
        sys.stderr.write("kagemusha render: --calib needs --camera NAME\n")
        return EXIT_BAD_INPUT
    if args.calib:
        view = {"calibration": os.path.abspath(args.calib), "camera": args.camera}
    elif args.orbit is None and args.elevation is None and args.distance is None:
        view = {"source": True}
    else:
        view = {"orbit": args.orbit or 0.0, "elevation": args.elevation or 0.0, "distance": args.distance or 0.0}
    try:
        frames, step = _render_frames(args.frames) if args.frames else (None, 1)
        summary = render.render(native, args.take, args.output, view, background=args.background,
                                colour=args.colour, image=args.image, engine=args.engine, samples=args.samples,
                                scale=args.scale, frames=frames, step=step, progress=ProgressLine(not args.quiet),
                                frame_textures=_texture_choice(args), lens=not args.pinhole)
    except (ValueError, RuntimeError) as exc:
        sys.stderr.write(f"kagemusha render: {exc}\n")
        return EXIT_BAD_INPUT
    print(json.dumps(summary | {"frames": len(summary["frames"])}, indent=1))
    return 0


def cmd_export(args):
    from kagemusha.core import export

    native = _native()
    if not args.joints:
        sys.stderr.write("kagemusha export: say what to export, e.g. --joints OUT.json\n")
        return EXIT_BAD_INPUT
    manifest = native.read_take(args.take)
    document = export.joints_document(native, manifest)
    posed = sum(1 for f in document["frames"] if f is not None)
    if posed == 0:
        sys.stderr.write(f"kagemusha export: {args.take} has no posed frames; run ./kagemusha capture (or init "
                         "and track) first\n")
        return EXIT_BAD_INPUT
    export.write_json_atomically(args.joints, document)
    print(json.dumps({"joints": os.path.abspath(args.joints), "frames": len(document["frames"]),
                      "posed_frames": posed, "frame": document["frame"]}, indent=1))
    return 0


def _motion_job(verb, job):
    """Runs a motion job; bad input becomes a one-line message and exit status 2."""
    from kagemusha.core import edits, mocap, skeletons

    try:
        summary = job()
    except (ValueError, edits.EditError, mocap.MocapError, skeletons.SkeletonMapError) as exc:
        sys.stderr.write(f"kagemusha {verb}: {exc}\n")
        return EXIT_BAD_INPUT
    print(json.dumps(summary, indent=1))
    return 0


def cmd_retarget(args):
    from kagemusha.core import motion_jobs

    native = _native()
    return _motion_job("retarget", lambda: {"take": os.path.abspath(args.output), **motion_jobs.retarget_take(
        native, args.take, args.bvh, args.output, mapping_path=args.mapping, in_place=args.in_place, fps=args.fps,
        progress=ProgressLine(not args.quiet))})


def cmd_edit(args):
    from kagemusha.core import motion_jobs

    native = _native()
    return _motion_job("edit", lambda: {"take": os.path.abspath(args.output), **motion_jobs.edit_take(
        native, args.take, args.edits, args.output, progress=ProgressLine(not args.quiet))})


def cmd_simulate(args):
    from kagemusha.core import motion_jobs

    native = _native()
    masses = {}
    for item in args.mass or []:
        part, _, kg = item.partition("=")
        try:
            masses[part] = float(kg)
        except ValueError:
            sys.stderr.write(f"kagemusha simulate: --mass {item}: expected PART=KG, e.g. left_forearm=3.5\n")
            return EXIT_BAD_INPUT
    return _motion_job("simulate", lambda: {"take": os.path.abspath(args.output), **motion_jobs.simulate_take(
        native, args.take, args.output, load_kg=args.load_kg, load_site=args.load_on, masses=masses, speed=args.speed,
        progress=ProgressLine(not args.quiet))})


def cmd_poses(args):
    from kagemusha.core import edits

    print(json.dumps({name: pose["description"] for name, pose in edits.pose_library().items()}, indent=1))
    return 0


def take_summary(manifest):
    """The JSON summary `info` prints: what a user or a script wants first."""
    frames = manifest["frames"]
    flagged = {}
    for frame in frames:
        for flag in frame["quality"]["flags"]:
            flagged.setdefault(flag, []).append(frame["index"])
    return {
        "format_version": manifest["format_version"],
        "source": manifest["source"]["path"],
        "frames": len(frames),
        "frame_range": [manifest["frame_range"]["begin"], manifest["frame_range"]["end"]],
        "fps": manifest["fps"],
        "size": [manifest["source"]["width"], manifest["source"]["height"]],
        "camera": {"name": manifest["camera"]["name"], "source": manifest["camera"]["source"]},
        "stages": {s["name"]: {"seconds": round(s["seconds"], 3), **s["settings"]} for s in manifest["stages"]},
        "frames_flagged": {flag: len(idx) for flag, idx in flagged.items()},
        "reinitialised_frames": flagged.get("reinitialised", []),
        "stage_seconds": {s["name"]: round(s["seconds"], 3) for s in manifest["stages"]},
        "initial_pose": _initial_pose_summary(manifest, flagged),
        "tracking": _tracking_summary(manifest, flagged),
        "warnings": manifest["warnings"],
    }


def _initial_pose_summary(manifest, flagged):
    stage = next((s for s in manifest["stages"] if s["name"] == "initial_pose"), None)
    if stage is None:
        return None
    body = manifest.get("body_model") or {}
    return {"confident_frames": flagged.get("init_confident", []), "manual_frames": flagged.get("init_manual", []),
            "best_frame": stage["summary"].get("best_frame"), "height": body.get("height"),
            "stature": body.get("stature"),
            "height_source": body.get("height_source"), "limb_length_scale": stage["summary"].get("length_scale"),
            "facing_swaps": stage["summary"].get("facing_swaps")}


def _tracking_summary(manifest, flagged):
    stage = next((s for s in manifest["stages"] if s["name"] == "tracking"), None)
    if stage is None:
        return None
    summary = stage["summary"]
    return {"tracked_frames": summary.get("frames"), "anchor_frame": summary.get("anchor_frame"),
            "lost_frames": flagged.get("track_lost", []), "reinitialised_frames": flagged.get("reinitialised", []),
            "key_frames": flagged.get("track_key", []), "iou_mean": summary.get("iou_mean"),
            "frames_per_second": summary.get("frames_per_second")}


def cmd_info(args):
    native = _native()
    print(json.dumps(take_summary(native.read_take(args.take)), indent=1))
    return 0


def cmd_validate(args):
    native = _native()
    problems = native.validate_take(args.take)
    for p in problems:
        sys.stderr.write(f"kagemusha: {p}\n")
    if not problems:
        print(f"{args.take}: valid kagemusha take")
    return 0 if not problems else EXIT_BAD_INPUT


def cmd_contact_sheet(args):
    native = _native()
    native.write_contact_sheet(args.take, os.path.abspath(args.output), args.tiles)
    print(os.path.abspath(args.output))
    return 0


def cmd_probe(args):
    native = _native()
    reader = native.VideoReader(args.video)
    print(json.dumps(reader.info, indent=1))
    return 0


def build_parser():
    parser = argparse.ArgumentParser(prog="kagemusha", description="Digital doubles from ordinary video.")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = verbs.add_parser("silhouettes", help="find the person in every frame; writes a take with masks")
    p.add_argument("video")
    p.add_argument("-o", "--output", required=True, metavar="TAKE", help="take folder to write (replaced atomically)")
    p.add_argument("--frames", metavar="A:B", help="source frames A..B-1 (default: all)")
    p.add_argument("--clean-plate", metavar="FILE", help="image or video of the empty scene from the same camera")
    p.add_argument("--mattes", metavar="DIR|PATTERN", help="use your own mattes (PNG/EXR sequence) instead")
    p.add_argument("--calib", metavar="FILE", help="calibration JSON ({cameras: [...]})")
    p.add_argument("--camera", metavar="NAME", help="camera name in --calib")
    p.add_argument("--mode", choices=SILHOUETTE_MODES, default="auto",
                   help="auto (default): fast background subtraction when the person moves about; for people "
                        "who stay on one spot, segment (learned segmenter on key frames, optional model from "
                        "tools/setup_isnet.py) or else propagate (GrabCut colour propagation); quality: the "
                        "background as in auto, then the segmenter draws every frame's outline (best masks, "
                        "about 3 s a frame, needs the optional model)")
    p.add_argument("--segmenter-model", metavar="ONNX", help="segmenter model (default: the one setup_isnet.py made)")
    p.add_argument("--key-frames", type=int, default=12, metavar="N", help="segmented key frames in mode segment")
    p.add_argument("--no-person-check", action="store_true",
                   help="mode quality: do not check the outlines against the keypoint network's person "
                        "segmentation (on by default where tools/setup_keypoints.py installed it)")
    p.add_argument("--work-size", type=int, default=480, metavar="PX", help="working resolution, longer side")
    p.add_argument("--no-refine", action="store_true", help="skip the full-resolution boundary refinement")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.set_defaults(run=cmd_silhouettes)

    p = verbs.add_parser("build-db", help="render the silhouette database of the body model (cached for 'init')")
    p.add_argument("-o", "--output", help="database file (default: the cache path 'init' uses)")
    p.add_argument("--poses", type=int, default=400, help="pose-set size (entries = poses x yaws x 3 elevations)")
    p.add_argument("--yaws", type=int, default=24, help="views around the body")
    p.add_argument("--seed", type=int, default=1, help="pose-set seed (same seed, same file)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_build_db)

    p = verbs.add_parser("init", help="initial pose of every frame of a take (silhouette database + EKF)")
    p.add_argument("take")
    p.add_argument("-o", "--output", help="write a new take here instead of replacing TAKE")
    p.add_argument("--database", help="silhouette database file (default: cached, built on first use)")
    p.add_argument("--height", type=float, help="the person's height in metres (default: from the floor "
                   "when calibrated, else 1.70)")
    p.add_argument("--stride", type=int, default=1, help="every Nth frame")
    p.add_argument("--confident", type=float, default=0.5, help="frame-confidence threshold (0..1)")
    p.add_argument("--no-ekf", action="store_true", help="matched pose only, without the per-part EKF")
    p.add_argument("--standard-limbs", action="store_true",
                   help="keep the standard adult's limb lengths (default: estimated from the silhouettes)")
    p.add_argument("--no-facing", action="store_true",
                   help="each frame's own front/back (default: chosen by continuity over the clip)")
    p.add_argument("--pose-prior", type=float, default=0.0, metavar="WEIGHT",
                   help="among the database's best matches, also prefer joint angles people take (the learned "
                        "prior; 0.02 is a good weight; default 0: off): docs/initial-pose.md")
    p.add_argument("--no-keypoints", action="store_true",
                   help="ignore the take's keypoints (default: they choose among the readings and join the EKF)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_init)

    p = verbs.add_parser("keypoints", help="the person's 2D joints in every masked frame (optional learned model)")
    p.add_argument("take")
    p.add_argument("-o", "--output", help="write a new take here instead of replacing TAKE")
    p.add_argument("--model", metavar="ONNX", help="keypoint model (default: the one setup_keypoints.py made)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_keypoints)

    p = verbs.add_parser("track", help="follow the initial pose through the take (model-based optical flow)")
    p.add_argument("take")
    p.add_argument("-o", "--output", help="write a new take here instead of replacing TAKE")
    _add_track_arguments(p)
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_track)

    p = verbs.add_parser("capture", help="video -> take in one go: silhouettes, initial pose, tracking, texture")
    p.add_argument("video")
    p.add_argument("-o", "--output", required=True, metavar="TAKE", help="take folder to write (replaced atomically)")
    p.add_argument("--calib", metavar="FILE", help="calibration JSON ({cameras: [...]}); poses then come in its world")
    p.add_argument("--camera", metavar="NAME", help="camera name in --calib")
    p.add_argument("--clean-plate", metavar="FILE", help="image or video of the empty scene from the same camera")
    p.add_argument("--frames", metavar="A:B", help="source frames A..B-1 (default: all)")
    p.add_argument("--mattes", metavar="DIR|PATTERN", help="use your own mattes (PNG/EXR sequence)")
    p.add_argument("--mode", choices=SILHOUETTE_MODES, default="auto",
                   help="silhouette mode (see `silhouettes --help`)")
    p.add_argument("--database", help="silhouette database file (default: cached, built on first use)")
    p.add_argument("--height", type=float, help="the person's height in metres")
    _add_track_arguments(p)
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_capture)

    p = verbs.add_parser("texture", help="gather the body mesh's texture atlas from a tracked take")
    p.add_argument("take")
    p.add_argument("-o", "--output", help="write a new take here instead of replacing TAKE")
    p.add_argument("--size", type=int, default=1024, help="atlas size in texels (default 1024)")
    p.add_argument("--stride", type=int, default=1, help="every Nth tracked frame")
    p.add_argument("--hold-out-every", type=int, default=0, metavar="N",
                   help="leave every Nth tracked frame out (to check the double against them)")
    p.add_argument("--robust", type=float, default=0.0, metavar="SCALE",
                   help="second pass weighing each sample by its agreement with the first (colour scale 0..1, "
                        "e.g. 0.08; default 0: off, one pass)")
    p.add_argument("--no-sharpness", action="store_true", help="do not favour the sharper views of a texel")
    p.add_argument("--room-scale", type=float, default=0.1, metavar="SCALE",
                   help="samples that look like the room behind the person (the room plate) count less, the "
                        "closer the less (colour scale 0..1; default 0.1; 0: off; needs the room plate)")
    p.add_argument("--frame-window", type=int, default=2, metavar="N",
                   help="per-frame textures from the tracked frames within N of each frame (default 2; 0: none)")
    p.add_argument("--frame-size", type=int, default=0,
                   help="per-frame texture size in texels (default 0: from the person's size on screen, 512 to 2048)")
    p.add_argument("--no-room-plate", action="store_true",
                   help="do not make the room without the person (room_plate.png, for render --background room)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_texture)

    p = verbs.add_parser("render", help="film the take's double from a chosen camera to a video (headless Blender)")
    p.add_argument("take")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mp4",
                   help="a video, or a folder (ending in /) for a lossless PNG per frame (000042.png: source frame 42)")
    p.add_argument("--calib", metavar="FILE", help="calibration JSON with the camera to film from")
    p.add_argument("--camera", metavar="NAME", help="camera name in --calib")
    p.add_argument("--orbit", type=float, metavar="DEG", help="degrees around the person from the source camera")
    p.add_argument("--elevation", type=float, metavar="DEG", help="degrees above the person's centre")
    p.add_argument("--distance", type=float, metavar="M", help="metres from the person (default: the source's)")
    p.add_argument("--engine", choices=["eevee", "cycles", "workbench"], default="eevee")
    p.add_argument("--samples", type=int, default=32, help="Cycles samples")
    p.add_argument("--background", choices=["color", "image", "plate", "room", "none"], default="color",
                   help="plain colour (--colour), an image (--image), the source video (source camera only), "
                   "the room without the person (the take's room plate; source camera only), or none: the person "
                   "alone, a PNG per frame with its alpha (-o FOLDER/ only), to composite elsewhere")
    p.add_argument("--colour", default="grey", help="background colour: grey, black, white, green, blue or #rrggbb")
    p.add_argument("--image", help="background image for --background image")
    p.add_argument("--scale", type=float, default=1.0, help="output size as a share of the source's (e.g. 0.5)")
    p.add_argument("--frames", metavar="A:B[:STEP]",
                   help="source frames A..B-1, every STEP-th of them (default: every posed frame)")
    textures = p.add_mutually_exclusive_group()
    textures.add_argument("--clip-texture", action="store_true",
                          help="the whole clip's atlas on every frame, also from the source camera")
    textures.add_argument("--frame-textures", action="store_true",
                          help="the take's per-frame textures also from a new viewpoint (default: from the source "
                          "camera only, the clip's atlas from any other)")
    p.add_argument("--pinhole", action="store_true",
                   help="leave the real camera's lens distortion out (Blender's pinhole image as it is)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_render)

    p = verbs.add_parser("export", help="write a take's tracked motion to other formats")
    p.add_argument("take")
    p.add_argument("--joints", metavar="OUT.json", help="3D joints per frame in the ground truth's joints3d.json layout")
    p.set_defaults(run=cmd_export)

    p = verbs.add_parser("retarget", help="another person's recorded motion (BVH) on the take's person; writes a new take")
    p.add_argument("take")
    p.add_argument("--bvh", required=True, metavar="CLIP", help="the motion, e.g. a CMU mocap BVH")
    p.add_argument("-o", "--output", required=True, metavar="TAKE2")
    p.add_argument("--mapping", metavar="FILE", help="skeleton map JSON for skeletons kagemusha does not know "
                   "(docs/motion.md); default: detected from the joint names")
    p.add_argument("--in-place", action="store_true", help="no travel: the root stays over its start (feet not planted)")
    p.add_argument("--fps", type=float, help="frame rate of the new take (default: the take's)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_retarget)

    p = verbs.add_parser("edit", help="apply joint-angle edits (pose library, offsets) to a take; writes a new take")
    p.add_argument("take")
    p.add_argument("--edits", required=True, metavar="FILE", help="edit file (docs/motion.md)")
    p.add_argument("-o", "--output", required=True, metavar="TAKE2")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_edit)

    p = verbs.add_parser("simulate", help="re-simulate the take's motion with physics (mass, load, speed); new take")
    p.add_argument("take")
    p.add_argument("-o", "--output", required=True, metavar="TAKE2")
    p.add_argument("--load-kg", type=float, default=0.0, metavar="KG", help="a carried load (default none)")
    p.add_argument("--load-on", choices=["hands", "back"], default="hands", help="where the load is carried")
    p.add_argument("--mass", action="append", metavar="PART=KG",
                   help="a body part's new mass, e.g. left_forearm=3.5 (repeatable; parts as in the take)")
    p.add_argument("--speed", type=float, default=1.0, help="play the motion this much faster (0.25..4)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(run=cmd_simulate)

    p = verbs.add_parser("poses", help="list the pose library that edit files can name")
    p.set_defaults(run=cmd_poses)

    p = verbs.add_parser("info", help="JSON summary of a take")
    p.add_argument("take")
    p.set_defaults(run=cmd_info)

    p = verbs.add_parser("validate", help="check a take folder against the take format")
    p.add_argument("take")
    p.set_defaults(run=cmd_validate)

    p = verbs.add_parser("contact-sheet", help="PNG grid of frames with their masks")
    p.add_argument("take")
    p.add_argument("-o", "--output", required=True, metavar="PNG")
    p.add_argument("--tiles", type=int, default=12)
    p.set_defaults(run=cmd_contact_sheet)

    p = verbs.add_parser("probe", help="print a video's frame count, fps, size and rotation")
    p.add_argument("video")
    p.set_defaults(run=cmd_probe)
    return parser


def _add_track_arguments(p):
    p.add_argument("--smoothing", type=float, default=-1.0, metavar="FRAMES",
                   help="temporal smoothing, Gaussian sigma in frames (0: off; default: a fifteenth of a "
                        "second, 4 frames at 60 fps)")
    p.add_argument("--key-reach", type=float, default=0.5, metavar="SECONDS",
                   help="how far to either side a frame posed by hand (a key) bends the track to pass through "
                        "it (default 0.5 s)")
    p.add_argument("--no-recovery", action="store_true",
                   help="do not re-initialise a lost track (by default it restarts on a confident initial "
                        "pose, or on any that fits the mask clearly better than the lost track)")
    p.add_argument("--lost-iou", type=float, default=0.5, metavar="IOU",
                   help="silhouette agreement below which the track counts as lost, and the least an "
                        "unconfident initial pose must reach to restart it (default 0.5)")
    p.add_argument("--no-silhouette", action="store_true", help="brightness only, without the mask term (drifts)")
    p.add_argument("--pose-prior", type=float, default=None, metavar="WEIGHT",
                   help="weight of the pull of the joint angles one view leaves open towards those of everyday "
                        "motion capture (a learned prior; default 10; 0: off): see docs/tracking.md")
    p.add_argument("--no-keypoints", action="store_true",
                   help="without the learned keypoints: neither their pull on the limb joints nor their "
                        "outvote of a track that turned round (default: used where the take has them; capture "
                        "finds them when tools/setup_keypoints.py has installed the model)")
    p.add_argument("--no-surface-fit", action="store_true",
                   help="keep the body mesh as the part solids make it (default: its surface is fitted to the "
                        "masks of 40 well-tracked frames, so the double has the person's outline; docs/body-mesh.md)")
    p.add_argument("--no-frame-surfaces", action="store_true",
                   help="one surface for the whole clip (default: every tracked frame also gets its own, within "
                        "4.5 cm of it - 8 cm for your own mattes -, fitted to that frame's mask: the outline of "
                        "the moment; docs/body-mesh.md)")
    p.add_argument("--frame-surfaces-follow", choices=["auto", "closely", "loosely"], default="auto",
                   help="how closely each frame's surface follows its mask: closely (within 8 cm, smoothed over "
                        "one frame: for exact mattes), loosely (within 4.5 cm, smoothed: a computed mask's "
                        "noise stays out of the outline); auto (default): closely where the take's masks are "
                        "your own mattes (silhouettes --mattes), else loosely")


def main(argv):
    args = build_parser().parse_args(argv)
    native_errors = ()
    try:
        import kagemusha_native

        native_errors = (kagemusha_native.Error,)
    except ImportError:
        pass
    try:
        return args.run(args)
    except native_errors as exc:
        sys.stderr.write(f"\nkagemusha {args.verb}: error: {exc}\n")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        sys.stderr.write("\nkagemusha: interrupted; nothing was written\n")
        return 130
