"""HIL proper: CAN bus transports, fault injection, plant and ECU nodes, sessions, replay."""

import _afsmc_cache  # noqa: F401,E402  (numba cache keyed on all sources; see that module)
