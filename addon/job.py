"""Long runs off the main thread: the jobs the modal Plan and Verify operators run in a worker thread."""

from ..core.errors import PlanCancelled, PlanInputError
from ..core.pipeline import plan_scan
from ..core.verify import verify_plan


class Job:
    """One long run's state, shared by a modal operator (main thread) and its worker thread.

    The worker only runs `run`: numpy and the ray caster, never bpy; the operator
    reads `progress` / `text` and sets `cancel_requested`. After `run`, either
    `result` (what `work` returned) is set or `error` says why not ("cancelled"
    when the request to stop was seen). Subclasses give the work.
    """

    def __init__(self):
        self.progress, self.text, self.cancel_requested = 0.0, "starting", False
        self.result, self.error = None, None

    def _progress(self, fraction, text):
        self.progress, self.text = fraction, text

    def _should_cancel(self):
        return self.cancel_requested

    def work(self):
        """The run itself (in the worker thread): returns the result; raises PlanCancelled when stopped."""
        raise NotImplementedError

    def run(self):
        try:
            self.result = self.work()
        except PlanCancelled:
            self.error = "cancelled"
        except PlanInputError as exc:
            self.error = str(exc)
        except Exception as exc:        # reported, not raised: the modal handler must end cleanly
            self.error = f"internal error: {exc.__class__.__name__}: {exc}"


class PlanJob(Job):
    """One planning run (`core.pipeline.plan_scan`); `result` is its PlanResult."""

    def __init__(self, mesh, settings, caster, blender_version, memory=None):
        super().__init__()
        self.mesh, self.settings, self.caster, self.blender_version = mesh, settings, caster, blender_version
        self.memory = memory            # core.budget.check's answer, when the operator has it already

    def work(self):
        return plan_scan(self.mesh, self.settings, self.caster, progress=self._progress,
                         should_cancel=self._should_cancel, blender_version=self.blender_version,
                         budget=self.memory)


class VerifyJob(Job):
    """One verification (`core.verify.verify_plan`) of the plan `doc` on the fine `mesh`; `result` is its
    Verification. With `keep_scans`, `scans` collects each view's (view id, points (k, 3)) in plan order."""

    def __init__(self, doc, mesh, caster, max_rays, keep_scans=False):
        super().__init__()
        self.doc, self.mesh, self.caster, self.max_rays = doc, mesh, caster, max_rays
        self.keep_scans = keep_scans
        self.scans = []

    def _keep(self, s):
        self.scans.append((s.view, s.points))

    def work(self):
        return verify_plan(self.doc, self.mesh, self.caster, max_rays=self.max_rays,
                           on_scan=self._keep if self.keep_scans else None, progress=self._progress,
                           should_cancel=self._should_cancel)
