"""Modal or blocking, as bl_pkg's `_ExtCmdMixIn`: one execute/invoke/modal/cancel for the operators whose work
is an `addon.job.Job` (Plan, Verify).

With a user interface the job runs in a worker thread while a 0.1 s timer updates the progress bar and the
status text, and Esc asks the job to stop; in background mode, or called from a script, it runs blocking.
Nothing in the scene changes until the job has ended: then `_apply` (the subclass's) builds what it made,
on the main thread. A job cancelled by Esc (even one that has just ended) or by Blender is dropped.
"""

import threading

import bpy


class JobOperator:
    """Mixin for a bpy.types.Operator. Subclasses give

    - `_start(context) -> bool`: checks, reads the scene (main thread) and sets `self.job`, or reports why not;
    - `_apply(context) -> set`: uses `self.job.result` (main thread), reports, returns {'FINISHED'};
    - `job_label` (the status text's "Scan Planner: ...") and `cancelled_message` (Esc's report).
    """

    job_label = "Scan Planner"
    cancelled_message = "Cancelled; the scene is unchanged"

    def _is_modal(self, context):
        """Modal (a worker thread, progress, Esc) only with a user interface; blocking in background mode."""
        return not bpy.app.background and context.window is not None

    def _finish(self, context):
        job = self.job
        if job.cancel_requested:        # Esc (or Blender's cancel): even a run that has just ended is dropped
            self.report({"WARNING"}, self.cancelled_message)
            return {"CANCELLED"}
        if job.error:
            self.report({"ERROR"}, job.error)
            return {"CANCELLED"}
        return self._apply(context)

    def execute(self, context):
        # Blocking: background mode, or called from a script.
        if not self._start(context):
            return {"CANCELLED"}
        self.job.run()
        return self._finish(context)

    def invoke(self, context, event):
        if not self._is_modal(context):
            return self.execute(context)
        if not self._start(context):
            return {"CANCELLED"}
        self.thread = threading.Thread(target=self.job.run, name="scan-planner", daemon=True)
        wm = context.window_manager
        self.timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0.0, 1.0)
        wm.modal_handler_add(self)
        self.thread.start()
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self.job
        if event.type == "ESC":
            job.cancel_requested = True
        if event.type != "TIMER" and not job.cancel_requested:
            return {"PASS_THROUGH"}
        context.window_manager.progress_update(job.progress)
        context.workspace.status_text_set(f"{self.job_label}: {job.text} ({100 * job.progress:.0f}%), "
                                          "Esc to cancel")
        if self.thread.is_alive():
            return {"RUNNING_MODAL"}
        self._end_modal(context)
        return self._finish(context)

    def cancel(self, context):
        # Blender ends the modal operator (file closed, window gone): stop the worker, change nothing.
        self.job.cancel_requested = True
        self.thread.join()
        self._end_modal(context)

    def _end_modal(self, context):
        if self.timer is None:          # ended already
            return
        wm = context.window_manager
        wm.event_timer_remove(self.timer)
        self.timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
