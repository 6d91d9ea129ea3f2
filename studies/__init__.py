"""Studies built on the closed loop: ABC tuning, the paper's experiments, the fixed-point accuracy
analysis (and later robustness campaigns). Nothing below the studies layer imports them."""

import _afsmc_cache  # noqa: F401,E402  (numba cache keyed on all sources; see that module)
