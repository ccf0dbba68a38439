"""Skip markers for the tests that need an optional package; the core tier itself needs numpy and pytest only.

Detection is the project's own (`highs_status`, `embree_status`), so a test is skipped exactly when the
planner would refuse the feature, and the reason is the planner's own message.
"""

import pytest

from core.covering.exact import highs_status
from core.raycast import embree_status

HAVE_HIGHSPY, HIGHSPY_MESSAGE = highs_status()
HAVE_EMBREE, EMBREE_MESSAGE = embree_status()

needs_highspy = pytest.mark.skipif(not HAVE_HIGHSPY, reason=HIGHSPY_MESSAGE)
needs_embree = pytest.mark.skipif(not HAVE_EMBREE, reason=EMBREE_MESSAGE)

# Ray-cast backends core provides, for tests parametrised over them: every one runs where installed.
CORE_BACKENDS = ["numpy", pytest.param("embree", marks=needs_embree)]

from core.compiled import status as compiled_status  # noqa: E402

HAVE_NUMBA, NUMBA_MESSAGE = compiled_status()
needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason=NUMBA_MESSAGE)

# The measurability's pair stage both ways, for tests parametrised over it: numpy always, the kernels where
# numba is installed.
KERNELS = [False, pytest.param(True, marks=needs_numba)]
