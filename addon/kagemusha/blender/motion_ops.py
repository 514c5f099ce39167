"""Change the double's motion in Blender: joint-angle edits, another person's BVH, physics.

The captured Action is never changed: it is moved onto the NLA track
"KM Capture", and every change goes on a track of its own above it - edits
as a strip in Combine mode (a layer of rotations on top of the capture, fade
it with the strip's influence), a retargeted or simulated motion as a strip
in Replace mode. Mute a track to compare. The work is in core (edits,
retarget, motion_jobs); this module only moves data in and out of Blender.
"""
import builtins
import contextlib
import os

import bpy
import numpy as np

from ..core import double, edits, jobs, mocap, motion_jobs, retarget, skeletons
from ..core import motion_takes
from .double_ops import ACTION_NAME, action_from_keys, build_action
from .initial_pose_ops import ARMATURE_NAME, _bone_axes, _native_and_take
from .job_operator import BackgroundJobOperator

TRACK_CAPTURE = "KM Capture"
TRACK_EDITS = "KM Edits"
TRACK_RETARGET = "KM Retarget"
TRACK_PHYSICS = "KM Physics"
MOTION_ERRORS = (ValueError, edits.EditError, mocap.MocapError, skeletons.SkeletonMapError)


# --- NLA plumbing ---------------------------------------------------------------------

def _take_and_double(operator, context):
    """(native, take folder, manifest, the double's armature); the armature None after reporting why."""
    native, take, manifest = _native_and_take(operator, context)
    armature = double_armature(operator) if manifest is not None else None
    return native, take, manifest, armature


def double_armature(operator):
    armature = bpy.data.objects.get(ARMATURE_NAME)
    if armature is None or armature.type != "ARMATURE":
        operator.report({"ERROR"}, "Kagemusha: import the take first (Import Take as Double)")
        return None
    return armature


def capture_on_nla(armature):
    """Move the captured Action onto its own NLA track (once), so layers can go above it."""
    data = armature.animation_data_create()
    track = data.nla_tracks.get(TRACK_CAPTURE)
    if track is not None:
        return track
    action = data.action or bpy.data.actions.get(ACTION_NAME)
    if action is None:
        raise ValueError("the double has no captured motion: import the take again")
    track = data.nla_tracks.new()
    track.name = TRACK_CAPTURE
    track.strips.new(action.name, int(action.frame_range[0]), action)
    data.action = None
    return track


def put_on_track(armature, action, track_name, blend_type):
    """A strip of `action` on a fresh track `track_name` at the top of the stack."""
    data = armature.animation_data
    old = data.nla_tracks.get(track_name)
    if old is not None:
        data.nla_tracks.remove(old)
    track = data.nla_tracks.new()
    track.name = track_name
    strip = track.strips.new(action.name, int(action.frame_range[0]), action)
    strip.blend_type = blend_type
    strip.extrapolation = "NOTHING"
    return strip


def _keys(armature, manifest):
    return double.motion_keys(manifest, _bone_axes(armature), np.array(armature.data.bones["torso"].head_local))


def add_edit_layer(armature, manifest, edited_manifest, name):
    """The edits as a Combine strip over the capture; returns the strip."""
    capture_on_nla(armature)
    captured_keys, captured_locations = _keys(armature, manifest)
    edited_keys, edited_locations = _keys(armature, edited_manifest)
    deltas, offsets = edits.delta_keys(captured_keys, captured_locations, edited_keys, edited_locations)
    action = action_from_keys(armature, deltas, offsets, "KM Edit " + name)
    return put_on_track(armature, action, TRACK_EDITS, "COMBINE")


def add_motion_strip(armature, manifest, track_name, action_name):
    """A whole new motion (retargeted, simulated) replacing the capture while it plays."""
    capture_on_nla(armature)
    action, frames = build_action(armature, manifest, name=action_name, assign=False)
    strip = put_on_track(armature, action, track_name, "REPLACE")
    return strip, frames


# --- Blender's BVH importer as a motion source ------------------------------------------------

def import_bvh_clip(context, path, fps, mapping=None, keep_source=False):
    """Import PATH with Blender's own BVH importer and sample the mapped joints at `fps`."""
    if not os.path.isfile(path):
        raise mocap.MocapError(f"{path}: BVH file not found")
    frame_time = mocap.bvh_frame_time(path)
    before = set(bpy.data.objects)
    with _bvh_importer_fixed_for_python_311():
        result = bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, frame_start=1, use_fps_scale=False,
                                         update_scene_fps=False, update_scene_duration=False, rotate_mode="NATIVE")
    created = [o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"]
    if result != {"FINISHED"} or not created:
        raise mocap.MocapError(f"{path}: Blender's BVH importer could not read it")
    source = created[0]
    try:
        names = [bone.name for bone in source.data.bones]
        mapping = mapping or skeletons.detect_map(names)
        skeletons.check_map_fits(mapping, names)
        action = source.animation_data.action
        count = int(round(action.frame_range[1] - action.frame_range[0])) + 1
        times = mocap.bvh.source_times(0, count - 1, 1.0 / frame_time, fps)
        joints, toes = _sample_tracks(context, source, mapping, 1.0 + times)
        return mocap.MocapClip(path, fps, mapping, joints, toes)
    finally:
        if not keep_source:
            action = source.animation_data.action if source.animation_data else None
            data = source.data
            bpy.data.objects.remove(source, do_unlink=True)
            bpy.data.armatures.remove(data)
            if action is not None and action.users == 0:
                bpy.data.actions.remove(action)


@contextlib.contextmanager
def _bvh_importer_fixed_for_python_311():
    """Blender 3.4's BVH importer opens files with mode 'rU', which Python 3.11 (what
    Debian's Blender 3.4.1 runs on) no longer accepts. While we import, its module sees
    an `open` that drops the 'U'; newer importers that use 'r' are unaffected."""
    try:
        from io_anim_bvh import import_bvh
    except ImportError:   # the importer add-on is not there: bpy.ops reports that itself
        yield
        return
    import_bvh.open = lambda file, mode="r", *args, **kwargs: builtins.open(file, mode.replace("U", ""), *args,
                                                                           **kwargs)
    try:
        yield
    finally:
        del import_bvh.open


def _sample_tracks(context, source, mapping, scene_frames):
    scene = context.scene
    keep = scene.frame_current
    wanted = list(mapping["joints"].values()) + [mapping["toes"]["left"], mapping["toes"]["right"]]
    tracks = {name: [] for name in wanted}
    world = source.matrix_world
    for frame in scene_frames:
        scene.frame_set(int(np.floor(frame)), subframe=float(frame - np.floor(frame)))
        for name in wanted:
            bone = source.pose.bones[name[:-4] if name.endswith(":end") else name]
            point = bone.tail if name.endswith(":end") else bone.head
            tracks[name].append(tuple(world @ point))
    scene.frame_set(keep)
    arrays = {name: np.array(values, float) for name, values in tracks.items()}
    found = skeletons.source_tracks(mapping, lambda name: arrays[name])
    return found["joints"], found["toes"]


# --- operators ----------------------------------------------------------------------------

class KAGEMUSHA_OT_apply_edits(bpy.types.Operator):
    """Layer joint-angle edits over the captured motion (an NLA strip in Combine mode): the edit
    file if one is set, else the chosen library pose over the chosen frames"""

    bl_idname = "kagemusha.apply_edits"
    bl_label = "Apply Pose Edit"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        native, take, manifest, armature = _take_and_double(self, context)
        if armature is None:
            return {"CANCELLED"}
        settings = context.scene.kagemusha
        try:
            if settings.edit_file:
                chosen = edits.load_edits(bpy.path.abspath(settings.edit_file))
            else:
                chosen = edits.validate_edits(_library_edit(settings), "panel")
            up = retarget.take_placement(native, manifest).up
            edited = edits.apply_edits(native, manifest, chosen, up)
            edited_manifest = motion_takes.with_poses_on_video_frames(manifest, edited, "edited")
            strip = add_edit_layer(armature, manifest, edited_manifest, chosen[0]["name"])
        except MOTION_ERRORS + (native.Error,) as exc:
            self.report({"ERROR"}, f"Kagemusha: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Kagemusha: {len(edited)} frames edited, on NLA track '{TRACK_EDITS}' "
                              f"(strip '{strip.name}', Combine)")
        return {"FINISHED"}


def _library_edit(settings):
    edit = {"pose": settings.edit_pose, "blend_frames": settings.edit_blend_frames, "weight": settings.edit_weight}
    if settings.edit_last >= settings.edit_first and settings.edit_last > 0:
        edit["frames"] = [settings.edit_first, settings.edit_last]
    return {"format": edits.FORMAT, "format_version": edits.FORMAT_VERSION, "edits": [edit]}


class KAGEMUSHA_OT_retarget_bvh(bpy.types.Operator):
    """Put another person's recorded motion (BVH, read by Blender's importer) on the double:
    bone lengths, root travel and planted feet follow the captured person"""

    bl_idname = "kagemusha.retarget_bvh"
    bl_label = "Retarget BVH"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        native, take, manifest, armature = _take_and_double(self, context)
        if armature is None:
            return {"CANCELLED"}
        settings = context.scene.kagemusha
        path = bpy.path.abspath(settings.bvh_path)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            mapping = skeletons.load_map(bpy.path.abspath(settings.mapping_path)) if settings.mapping_path else None
            clip = import_bvh_clip(context, path, manifest["fps"], mapping)
            result = retarget.retarget(native, manifest, clip, retarget.RetargetSettings(in_place=settings.in_place),
                                       progress=lambda f, m: wm.progress_update(int(f * 100)))
            motion = motion_takes.with_synthetic_frames(manifest, result.poses, clip.fps,
                                                        {"path": path, "codec": "bvh"})
            strip, frames = add_motion_strip(armature, motion, TRACK_RETARGET,
                                             "KM Retarget " + os.path.splitext(os.path.basename(path))[0])
        except MOTION_ERRORS + (native.Error, RuntimeError) as exc:
            self.report({"ERROR"}, f"Kagemusha: {exc}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        context.scene.frame_start, context.scene.frame_end = int(frames.min()), int(frames.max())
        self.report({"INFO"}, "Kagemusha: %s (%s) on '%s': %d frames, left/right foot on the floor "
                    "%d%% / %d%% of the time" % (os.path.basename(path), clip.mapping["name"], TRACK_RETARGET, len(result.poses),
                       100 * result.contacts[:, 0].mean(), 100 * result.contacts[:, 1].mean()))
        return {"FINISHED"}


class KAGEMUSHA_OT_simulate(BackgroundJobOperator, bpy.types.Operator):
    """Re-simulate the double's captured motion with physics (MuJoCo): a carried load, a part's
    new mass, a faster or slower motion; the result is a Replace strip on 'KM Physics' (Esc cancels)"""

    bl_idname = "kagemusha.simulate"
    bl_label = "Simulate"
    job_label = "simulate"

    def start_job(self, context):
        native, take, manifest, armature = _take_and_double(self, context)
        if armature is None:
            return None
        settings = context.scene.kagemusha
        masses = {settings.mass_part: settings.mass_kg} if settings.mass_part and settings.mass_kg > 0 else {}
        options = {"load_kg": settings.load_kg, "load_site": settings.load_site, "masses": masses,
                   "speed": settings.speed}

        def work(progress):
            return motion_jobs.simulate_motion(native, manifest, progress=progress, **options)

        return jobs.BackgroundJob(work, name="kagemusha simulate").start()

    def finish_job(self, context, job):
        armature = bpy.data.objects.get(ARMATURE_NAME)
        if armature is None:
            self.report({"ERROR"}, "Kagemusha: the double was removed while simulating")
            return {"CANCELLED"}
        motion, summary = job.result
        add_motion_strip(armature, motion, TRACK_PHYSICS, "KM Physics")
        self.report({"INFO"}, "Kagemusha: simulated %d frames on '%s': %.1f mm from the input on average, trunk "
                    "lean %+.1f deg, pelvis %+.0f mm" % (
                        summary["frames"], TRACK_PHYSICS, summary["joint_error_mm_mean"],
                        summary["trunk_lean_deg"] - summary["trunk_lean_deg_reference"],
                        1000 * (summary["pelvis_height_m"] - summary["pelvis_height_m_reference"])))
        return {"FINISHED"}


CLASSES = (KAGEMUSHA_OT_apply_edits, KAGEMUSHA_OT_retarget_bvh, KAGEMUSHA_OT_simulate)
