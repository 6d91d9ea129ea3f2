"""The offline closed loop: the one compiled sample step (plant sub-steps, sensors, CAN
quantisation, the controller call, recording), the fused float and fixed loops, the stepwise
plant the HIL nodes drive, the batch evaluator, and the one controller registry."""

import _afsmc_cache  # noqa: F401,E402  (numba cache keyed on all sources; see that module)
