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
who=client/python/run-tests.sh
# shellcheck source=../../.ci/venv.sh
source "$repo/.ci/venv.sh"
"${pip[@]}" -e "$here[test]"

cd "$here"
exec "$venv/bin/python" -m pytest -p no:cacheprovider "$@"
