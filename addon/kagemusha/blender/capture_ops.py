"""Capture a video into a take from Blender without freezing it.

The work (silhouettes, initial pose, tracking: core.capture) runs in a worker
thread with the GIL released in the native module; a modal timer shows its
progress in the status bar and the window's progress cursor, Esc cancels it
(nothing is written then), and the result is reported on the main thread.
Under `blender -b` there is no event loop, so the operator runs to the end
before returning.
"""
import os

import bpy

from ..core import capture, jobs
from .initial_pose_ops import _native


def _capture_work(native, settings):
    video = bpy.path.abspath(settings.video_path)
    take = bpy.path.abspath(settings.take_dir).rstrip("/\\")
    silhouettes = {"calibration": bpy.path.abspath(settings.calibration_path) if settings.calibration_path else "",
                   "camera": settings.camera_name,
                   "frames": settings.frames}

    track = {"smoothing": settings.smoothing}

    def work(progress):
        return capture.capture(native, video, take, silhouettes=silhouettes, track=track, progress=progress)

    return work, video, take


class KAGEMUSHA_OT_capture(bpy.types.Operator):
    """Capture the video into a take: silhouettes, initial pose and tracking (Esc cancels)"""

    bl_idname = "kagemusha.capture"
    bl_label = "Capture Video"

    _job = None
    _timer = None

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
        return native

    def execute(self, context):  # blocking: background mode and scripts
        native = self._check(context)
        if native is None:
            return {"CANCELLED"}
        work, video, take = _capture_work(native, context.scene.kagemusha)
        job = jobs.BackgroundJob(work).start()
        job.wait()
        return self._finish(context, job, take)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        native = self._check(context)
        if native is None:
            return {"CANCELLED"}
        work, video, take = _capture_work(native, context.scene.kagemusha)
        self._take = take
        self._job = jobs.BackgroundJob(work, name="kagemusha capture").start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        fraction, message = self._job.progress
        context.window_manager.progress_update(int(fraction * 100))
        context.workspace.status_text_set(f"Kagemusha capture {fraction * 100:.0f}%: {message}  (Esc to cancel)")
        if not self._job.done:
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        context.workspace.status_text_set(None)
        return self._finish(context, self._job, self._take)

    def _finish(self, context, job, take):
        if job.error is not None:
            self.report({"ERROR"}, f"Kagemusha capture failed: {job.error}")
            return {"CANCELLED"}
        report = job.result["tracking"]
        context.scene.kagemusha.take_dir = take
        self.report({"INFO"}, "Kagemusha: captured %d frames into %s (%d re-initialised, mean silhouette IoU %.2f)"
                    % (report["frames"], take, len(report["reinitialised_frames"]), report["iou_mean"]))
        return {"FINISHED"}


CLASSES = (KAGEMUSHA_OT_capture,)
