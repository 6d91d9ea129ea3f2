"""The files a cocotb test module shares with the pytest side: vectors in (``AFSMC_HDL_VECTORS``),
what the RTL produced out (``AFSMC_HDL_RESULTS``); see hdl_ref/runner.py."""

import json
import os

from hdl_ref.runner import RESULTS_ENV, VECTORS_ENV


def load_vectors():
    with open(os.environ[VECTORS_ENV]) as fh:
        return json.load(fh)


def save_results(res):
    with open(os.environ[RESULTS_ENV], "w") as fh:
        json.dump(res, fh)
