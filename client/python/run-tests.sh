#!/usr/bin/env bash
# Runs the Python client's tests on a fresh machine: makes a virtual
# environment (python3.11 -m venv), installs client/python with its test
# extras and runs pytest. Usable from any directory; CI runs it from the
# repository root:
#
#     client/python/run-tests.sh            # all tests; builds the service with cargo for the e2e tests
#     SIDESLIP_BIN=target/debug/sideslip client/python/run-tests.sh   # use an already built binary
#     SIDESLIP_SKIP_E2E=1 client/python/run-tests.sh                  # codec and client tests only
#     client/python/run-tests.sh -k golden -v                         # extra arguments go to pytest
#
# The venv is $SIDESLIP_VENV (default: .venv at the repository root).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
venv="${SIDESLIP_VENV:-$repo/.venv}"

python=""
for candidate in python3.11 python3.12 python3.13 python3.10 python3; do
    if command -v "$candidate" >/dev/null 2>&1 &&
        "$candidate" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
        python="$candidate"
        break
    fi
done
if [[ -z "$python" ]]; then
    echo "run-tests.sh: need Python 3.10 or newer (python3.11 preferred); none found on PATH" >&2
    exit 2
fi

if [[ ! -x "$venv/bin/python" ]]; then
    echo "run-tests.sh: creating $venv with $python" >&2
    "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$here[test]"

# Relative SIDESLIP_BIN paths are taken from where the script was started.
if [[ -n "${SIDESLIP_BIN:-}" && "${SIDESLIP_BIN}" != /* ]]; then
    export SIDESLIP_BIN="$PWD/$SIDESLIP_BIN"
fi

cd "$here"
exec "$venv/bin/python" -m pytest -p no:cacheprovider "$@"
