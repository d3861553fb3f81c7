"""The add-on's one job framework: long engine calls with a progress bar and Esc.

A long operator (orient SfM / bundle, build mesh, texture, ortho render) is split in three:

* ``prepare(context) -> work`` on the main thread: reads the properties and the scene into
  engine objects (bad options fail here, before anything runs) and returns
  ``work(progress) -> payload``, the engine call.  ``work`` must not touch ``bpy``: in the UI it
  runs in a worker thread;
* ``work(progress)``: ``progress(fraction, message) -> bool`` is the engine's one progress
  protocol (:mod:`engine.progress`); it returns False once Esc was pressed, so the engine raises
  :class:`engine.errors.Cancelled` at its next report, before writing anything;
* ``finish(context, payload) -> message`` on the main thread: builds the Blender data.

:class:`JobOperator` runs the three under the one guarded runner (:func:`addon.guard.guarded`:
a failure or a cancel anywhere leaves the scene as it was).  Invoked from the panel in the UI
(and with ``use_job`` on, the default) it runs ``work`` as a :class:`Job` in a worker thread
with a timer, the window manager's progress bar and the stage in the status bar, Esc
cancelling; ``execute`` (scripts, ``bpy.ops`` with EXEC), background mode (``bpy.app.background``)
and ``use_job=False`` run it synchronously.
"""
from __future__ import annotations

import threading

import bpy
from bpy.props import BoolProperty

from .engine.errors import Cancelled
from .guard import SceneSnapshot, guarded

__all__ = ["Job", "JobOperator"]


def _keep_going(fraction, message):
    return True


class Job:
    """A worker thread running ``work(progress)`` (see the module docstring).

    :meth:`progress` records ``fraction`` / ``message`` for the UI and returns False once
    :meth:`cancel` was called.  ``output`` holds the payload, ``error`` the exception the work
    raised; :meth:`result` returns the one or raises the other.
    """

    def __init__(self, work, name: str = "pglab-job"):
        self.work = work
        self.fraction, self.message = 0.0, "starting"
        self.cancelled = False
        self.done = False
        self.output = None
        self.error = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def progress(self, fraction, message) -> bool:
        with self._lock:
            self.fraction = min(max(float(fraction), 0.0), 1.0) if fraction == fraction else 0.0
            self.message = str(message)
        return not self.cancelled

    def state(self) -> tuple[float, str]:
        """``(fraction, message)`` of the last report."""
        with self._lock:
            return self.fraction, self.message

    def _run(self):
        try:
            self.output = self.work(self.progress)
        except BaseException as err:  # noqa: BLE001 - handed to the main thread
            self.error = err
        finally:
            self.done = True

    def start(self) -> "Job":
        self._thread.start()
        return self

    def cancel(self) -> None:
        self.cancelled = True

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the worker (at most ``timeout`` s); True when it has ended."""
        self._thread.join(timeout)
        return self.done

    def close(self) -> None:
        """Give a cancelled worker time to reach its next progress report (at most 30 s)."""
        self.wait(30)

    def result(self):
        """The payload, or the worker's exception raised here (on the main thread); after
        :meth:`cancel` always ``Cancelled`` (Esc leaves the scene unchanged even when the work
        ended before its next progress report)."""
        if self.error is not None:
            raise self.error
        if self.cancelled:
            raise Cancelled("cancelled")
        return self.output


class JobOperator:
    """Mixin of the long operators: ``prepare``, ``finish`` (and optionally ``abort``,
    ``start_job``, ``runs_modal``) as in the module docstring."""

    use_job: BoolProperty(name="Run as Job", default=True, options={'SKIP_SAVE'},
                          description="From the panel: run in a worker thread with a progress bar "
                                      "(Esc cancels); off: wait for the result")

    #: seconds between two updates of the progress bar
    timer_step = 0.2
    #: a failure of a modal job restores the scene as it was when the job *started* (True: the
    #: job changes the scene while it runs, e.g. a render camera) or when it *finished* (False:
    #: the worker never touches the scene, and what the user did meanwhile stays)
    snapshot_at_start = False
    _job = None
    _timer = None
    _snapshot = None

    # ------------------------------------------------------------------ the parts
    def prepare(self, context):
        raise NotImplementedError

    def finish(self, context, payload):
        raise NotImplementedError

    def abort(self, context) -> None:
        """Called when the job fails or is cancelled, before the scene is restored (undo what
        ``start_job`` did outside the data blocks, e.g. render settings)."""

    def start_job(self, context, work):
        """Start ``work`` without blocking; the default is a :class:`Job` thread.  Any object
        with ``done``, ``cancelled``, ``state()``, ``cancel()``, ``close()`` and ``result()``
        as :class:`Job` will do (the ortho render returns Blender's render job)."""
        return Job(work, name=f"pglab-{self.bl_idname}").start()

    def runs_modal(self, context) -> bool:
        """Whether ``invoke`` runs as a modal job (the UI, ``use_job`` on)."""
        return bool(self.use_job) and not bpy.app.background and getattr(context, "window", None) is not None

    def _finished(self, context, payload_of):
        try:
            return self.finish(context, payload_of())
        except BaseException:
            self.abort(context)
            raise

    # ------------------------------------------------------------------ synchronous
    def execute(self, context):
        def run():
            work = self.prepare(context)
            return self._finished(context, lambda: work(_keep_going))
        return guarded(self, context, run)

    # ------------------------------------------------------------------ modal
    def invoke(self, context, event):
        if not self.runs_modal(context):
            return self.execute(context)

        def start():
            work = self.prepare(context)
            try:
                self._job = self.start_job(context, work)
            except BaseException:
                self.abort(context)
                raise
            return {'RUNNING_MODAL'}

        self._snapshot = SceneSnapshot(context) if self.snapshot_at_start else None
        out = guarded(self, context, start, snapshot=self._snapshot)
        if out != {'RUNNING_MODAL'}:
            return out
        wm = context.window_manager
        self._timer = wm.event_timer_add(self.timer_step, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        self._status(context, "starting (Esc cancels)")
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._job
        if event.type == 'ESC' and event.value == 'PRESS':
            job.cancel()
            self._status(context, "cancelling…")
            return {'PASS_THROUGH'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        fraction, message = job.state()
        context.window_manager.progress_update(int(round(100 * fraction)))
        if not job.cancelled:
            self._status(context, f"{100 * fraction:.0f} % {message} (Esc cancels)")
        if not job.done:
            return {'PASS_THROUGH'}
        self._end(context)
        snapshot, self._snapshot = self._snapshot, None
        return guarded(self, context, lambda: self._finished(context, job.result), snapshot=snapshot)

    def cancel(self, context):
        """Blender ends the operator (file loaded, window closed): stop the worker, undo."""
        if self._job is not None:
            self._job.cancel()
            self._job.close()
        self._end(context)
        try:
            self.abort(context)
        except ReferenceError:
            pass  # the file (and its scene) is already gone

    def _status(self, context, text):
        workspace = getattr(context, "workspace", None)
        if workspace is not None:
            workspace.status_text_set(f"{self.bl_label}: {text}")

    def _end(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        workspace = getattr(context, "workspace", None)
        if workspace is not None:
            try:
                workspace.status_text_set(None)
            except (AttributeError, TypeError):
                pass
