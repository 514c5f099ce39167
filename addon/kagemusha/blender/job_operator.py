"""Operators whose work runs in a worker thread (core.jobs.BackgroundJob).

The native module releases the GIL, so the UI stays live: a modal timer
shows the job's progress in the status bar and on the window's progress
cursor, Esc cancels it, and the result is handed over on the main thread.
Under `blender -b` there is no event loop: the operator runs to the end
before returning, so batch scripts get the finished result.

A subclass sets `job_label` and provides `start_job(context)` (a started
BackgroundJob, or None after reporting why) and `finish_job(context, job)`.
"""
import bpy


class BackgroundJobOperator:
    job_label = "job"
    _job = None
    _timer = None

    def start_job(self, context):
        raise NotImplementedError

    def finish_job(self, context, job):
        raise NotImplementedError

    def execute(self, context):  # blocking: background mode and scripts
        job = self.start_job(context)
        if job is None:
            return {"CANCELLED"}
        job.wait()
        return self._hand_over(context, job)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        self._job = self.start_job(context)
        if self._job is None:
            return {"CANCELLED"}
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
        context.workspace.status_text_set(
            f"Kagemusha {self.job_label} {fraction * 100:.0f}%: {message}  (Esc to cancel)")
        if not self._job.done:
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        context.workspace.status_text_set(None)
        return self._hand_over(context, self._job)

    def _hand_over(self, context, job):
        if job.error is not None:
            self.report({"ERROR"}, f"Kagemusha {self.job_label} failed: {job.error}")
            return {"CANCELLED"}
        return self.finish_job(context, job)
