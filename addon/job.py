"""One planning run off the main thread: the job the modal Plan operator runs in a worker thread."""

from ..core.errors import PlanCancelled, PlanInputError
from ..core.pipeline import plan_scan


class PlanJob:
    """One planning run's state, shared by the modal operator (main thread) and its worker thread.

    The worker only runs `run`: numpy and the ray caster, never bpy; the operator
    reads `progress` / `text` and sets `cancel_requested`. After `run`, either
    `result` (a core PlanResult) is set or `error` says why not ("cancelled" when
    the request to stop was seen).
    """

    def __init__(self, mesh, settings, caster, blender_version, memory=None):
        self.mesh, self.settings, self.caster, self.blender_version = mesh, settings, caster, blender_version
        self.memory = memory            # core.budget.check's answer, when the operator has it already
        self.progress, self.text, self.cancel_requested = 0.0, "starting", False
        self.result, self.error = None, None

    def _progress(self, fraction, text):
        self.progress, self.text = fraction, text

    def run(self):
        try:
            self.result = plan_scan(self.mesh, self.settings, self.caster, progress=self._progress,
                                    should_cancel=lambda: self.cancel_requested,
                                    blender_version=self.blender_version, budget=self.memory)
        except PlanCancelled:
            self.error = "cancelled"
        except PlanInputError as exc:
            self.error = str(exc)
        except Exception as exc:        # reported, not raised: the modal handler must end cleanly
            self.error = f"internal error: {exc.__class__.__name__}: {exc}"
