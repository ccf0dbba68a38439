"""What every covering solver returns, and the checks of the settings they share."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import PlanInputError


@dataclass
class CoverResult:
    """A chosen sequence of candidate columns.

    Attributes
    ----------
    selected : list of int, candidate columns in acquisition order
    gains : list of float, area newly covered by each view
    new_points : list of int, samples newly covered by each view
    bridges : list of bool, whether each view was added only to keep the graph connected
    target_met : bool
    message : str, why the target was not met ('' when it was)
    seconds : float
    cost : float, sum of the chosen views' costs
    lower_bound : float or None, a proven lower bound on the optimal cost (best, exact)
    optimal : bool, whether the cost is proven optimal
    graph : dict, what building the candidates' registration graph took (RegistrationGraph.stats)
    replan_rounds : int, nbv's re-planning rounds run (0 for the other solvers)
    """

    selected: list = field(default_factory=list)
    gains: list = field(default_factory=list)
    new_points: list = field(default_factory=list)
    bridges: list = field(default_factory=list)
    target_met: bool = True
    message: str = ""
    seconds: float = 0.0
    cost: float = 0.0
    lower_bound: float | None = None
    optimal: bool = False
    graph: dict = field(default_factory=dict)
    replan_rounds: int = 0


def check_target(target) -> float:
    t = float(target)
    if not np.isfinite(t) or not 0.0 < t <= 1.0:
        raise PlanInputError(f"target coverage must be in (0, 1], got {target}")
    return t


def check_time_limit(value) -> float:
    t = float(value)
    if not np.isfinite(t) or t <= 0:
        raise PlanInputError(f"time limit must be a positive number of seconds, got {value}")
    return t
