"""Set covering of the measurability matrix: the solvers and their dispatch.

- `solvers`       `solve`: a method by name (SOLVERS), the strategies of best and exact
- `result`        CoverResult and the shared setting checks
- `greedy`        greedy, registration-greedy, the acquisition order
- `nbv`           Low & Lastra's next-best-view loop on the matrix with sampling densities
- `instance`      CoverInstance and the primal steps the heuristics share
- `lagrangian`    the subgradient bound and column-fixing dives
- `best`          the `best` heuristic (numpy alone)
- `local_search`  RWLS and a penalty search with adaptive row weights
- `exact`         HiGHS models: the cover IP with the registration flow, the LP bound
- `orlib`         the OR-Library file reader
"""

from .result import CoverResult, check_target, check_time_limit
from .solvers import SOLVERS, solve

__all__ = ["SOLVERS", "CoverResult", "check_target", "check_time_limit", "solve"]
