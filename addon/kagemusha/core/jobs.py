"""Long native work off the main thread (plain Python, no bpy).

Blender's UI lives on the main thread; a capture takes minutes. The native
module releases the GIL while it works, so a worker thread runs the job and
the main thread (a modal operator's timer, or a test) polls its progress.
Progress callbacks come from the worker with the GIL held and only store
numbers here; returning False from them cancels the native job, which then
stops at its next progress report and leaves nothing behind.
"""
import threading
import time


class BackgroundJob:
    """Run ``work(progress)`` in a worker thread; ``progress(fraction, message)`` -> bool."""

    def __init__(self, work, name="kagemusha job"):
        self._work = work
        self._lock = threading.Lock()
        self._fraction = 0.0
        self._message = "starting"
        self._cancel = False
        self.result = None
        self.error = None
        self.started = None
        self.finished = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self):
        self.started = time.monotonic()
        self._thread.start()
        return self

    def _progress(self, fraction, message):
        with self._lock:
            self._fraction = max(self._fraction, float(fraction))
            self._message = message
            return not self._cancel

    def _run(self):
        try:
            self.result = self._work(self._progress)
        except BaseException as exc:  # handed to the main thread, which reports it
            self.error = exc
        finally:
            self.finished = time.monotonic()

    @property
    def done(self):
        return not self._thread.is_alive() and self.started is not None

    @property
    def progress(self):
        with self._lock:
            return self._fraction, self._message

    def cancel(self):
        with self._lock:
            self._cancel = True

    def wait(self, timeout=None):
        self._thread.join(timeout)
        return self.done
