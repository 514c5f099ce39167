"""Capture a video into a take from Blender without freezing it.

The work (silhouettes, initial pose, tracking: core.capture) runs in a worker
thread (job_operator.BackgroundJobOperator): progress in the status bar, Esc
cancels it (nothing is written then), blocking under `blender -b`.
"""
import os

import bpy

from ..core import capture, jobs
from .initial_pose_ops import _native
from .job_operator import BackgroundJobOperator


def _capture_work(native, settings):
    video = bpy.path.abspath(settings.video_path)
    take = bpy.path.abspath(settings.take_dir).rstrip("/\\")
    silhouettes = {"calibration": bpy.path.abspath(settings.calibration_path) if settings.calibration_path else "",
                   "camera": settings.camera_name,
                   "frames": settings.frames,
                   "clean_plate": bpy.path.abspath(settings.clean_plate_path) if settings.clean_plate_path else "",
                   "mode": settings.mask_mode}

    track = {"smoothing": settings.smoothing, "settings": {"pose_prior_weight": settings.pose_prior},
             "fit_surface": settings.fit_surface, "fit_frame_surfaces": settings.fit_surface}
    if not settings.use_keypoints:
        track["settings"]["keypoint_weight"] = 0.0
        track["keypoint_outvote"] = 0

    def work(progress):
        return capture.capture(native, video, take, silhouettes=silhouettes, track=track, progress=progress,
                               keypoints=settings.use_keypoints)

    return work, video, take


class KAGEMUSHA_OT_capture(BackgroundJobOperator, bpy.types.Operator):
    """Capture the video into a take: silhouettes, initial pose and tracking (Esc cancels)"""

    bl_idname = "kagemusha.capture"
    bl_label = "Capture Video"
    job_label = "capture"

    def _check(self, context):
        settings = context.scene.kagemusha
        native = _native(self)
        if native is None:
            return None
        video = bpy.path.abspath(settings.video_path)
        if not settings.video_path or not os.path.isfile(video):
            self.report({"ERROR"}, f"Kagemusha: video '{video}' not found (set Video in the Capture panel)")
            return None
        if not settings.take_dir:
            self.report({"ERROR"}, "Kagemusha: set Take Folder (where the take is written)")
            return None
        if settings.clean_plate_path and not os.path.exists(bpy.path.abspath(settings.clean_plate_path)):
            self.report({"ERROR"}, "Kagemusha: clean plate '%s' not found" % bpy.path.abspath(settings.clean_plate_path))
            return None
        if settings.mask_mode == "quality" and not native.segmenter_model():
            self.report({"ERROR"}, "Kagemusha: Masks 'Quality' needs the optional segmenter model: run "
                                   "tools/setup_isnet.py once (or choose Auto or Fast)")
            return None
        return native

    def start_job(self, context):
        native = self._check(context)
        if native is None:
            return None
        work, video, self._take = _capture_work(native, context.scene.kagemusha)
        return jobs.BackgroundJob(work, name="kagemusha capture").start()

    def finish_job(self, context, job):
        report = job.result["tracking"]
        context.scene.kagemusha.take_dir = self._take
        self.report({"INFO"}, "Kagemusha: captured %d frames into %s (%d re-initialised, mean silhouette IoU %.2f)"
                    % (report["frames"], self._take, len(report["reinitialised_frames"]), report["iou_mean"]))
        return {"FINISHED"}


CLASSES = (KAGEMUSHA_OT_capture,)
