#!/usr/bin/env bash
# Set up and run the whole test suite (README quick start, second command; .ci/run calls this).
set -euo pipefail
cd "$(dirname "$0")/.."

# System tools the HDL tests need (Icarus Verilog from apt); skipped when already present.
if ! command -v iverilog >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    if [ "$(id -u)" = "0" ]; then
        apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iverilog make g++ >/dev/null \
            || echo "warning: could not install iverilog from apt; HDL tests on Icarus will be skipped"
    fi
fi

python3 -m pip install -q -e ".[test]"

# Default: everything but the tests marked slow (long HDL replays, place and route, full peer
# comparisons); `bash scripts/test.sh -m slow` runs those, `bash scripts/test.sh -m ""` all.
# The default run uses every core (pytest-xdist; AFSMC_TEST_WORKERS=1 for one process), a test
# file per worker at a time (--dist loadfile: a module's fixtures, e.g. one simulator build, are
# built once); tests/conftest.py gives each worker its own HDL build folder.
if [ "$#" -eq 0 ]; then
    set -- -m "not slow" -n "${AFSMC_TEST_WORKERS:-auto}" --dist loadfile
fi
set +e
python3 -m pytest -q -p no:cacheprovider --durations=25 "$@"
rc=$?
set -e
if [ "$rc" = "5" ]; then
    echo "pytest collected no tests" >&2
    exit 1
fi
exit "$rc"
