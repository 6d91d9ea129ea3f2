"""Shared test set-up. Under pytest-xdist (scripts/test.sh runs the suite on every core) each worker
builds its HDL simulators in a folder of its own: two workers building the same design in one
folder would clobber each other's build (hdl_ref.runner.build_root)."""

import os

_worker = os.environ.get("PYTEST_XDIST_WORKER")
if _worker and "AFSMC_HDL_BUILD" not in os.environ:
    from hdl_ref.runner import build_root

    os.environ["AFSMC_HDL_BUILD"] = str(build_root() / f"xdist-{_worker}")
