"""Exceptions shared by the planner.

`PlanInputError` is raised for anything the user gave that cannot be planned
with (bad settings, bad meshes, bad files); its message is one sentence meant
to be shown as is. `PlanTooLarge`, one of them, says a run would not fit in
the memory available (with the estimate and what would fit). `PlanCancelled`
is raised when a `should_cancel()` callback returned True during a long stage.
"""


class PlanInputError(ValueError):
    """Invalid user input; the message names the problem."""


class PlanTooLarge(PlanInputError):
    """Sizes whose run would need more memory than the process may use (core/budget.py)."""


class PlanCancelled(Exception):
    """A long stage was cancelled through its `should_cancel` callback."""


class PlanFormatError(PlanInputError):
    """A view-plan JSON document that cannot be read (wrong format, newer version, missing key)."""
