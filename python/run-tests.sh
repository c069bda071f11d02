#!/usr/bin/env bash
# Builds the Python module sideslip_batch (the batch engine on Arrow data,
# crate sideslip-python) into a virtual environment with maturin and runs
# its tests, which compare it with the `sideslip` binary. CI runs it after
# client/python/run-tests.sh, in the same venv:
#
#     SIDESLIP_BIN=target/debug/sideslip python/run-tests.sh
#     python/run-tests.sh -k dask -v          # extra arguments go to pytest
#
# The venv is $SIDESLIP_VENV (default: .venv at the repository root),
# made with python3.11 (or another Python >= 3.10) if missing. The module
# is built by `maturin develop` in the workspace's target directory with
# the dev profile the Rust tests use (opt-level 1, dependencies at 2), so
# the dependencies the Rust tests built are reused where their features
# match. $SIDESLIP_BIN defaults to target/debug/sideslip (which must have
# Parquet support: `cargo build -p sideslip --features parquet`).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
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
    echo "python/run-tests.sh: need Python 3.10 or newer (python3.11 preferred); none found on PATH" >&2
    exit 2
fi
if [[ ! -x "$venv/bin/python" ]]; then
    echo "python/run-tests.sh: creating $venv with $python" >&2
    "$python" -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip install --quiet --disable-pip-version-check)
"${pip[@]}" --upgrade pip
"${pip[@]}" "maturin>=1.16,<2"

if [[ -n "${SIDESLIP_BIN:-}" && "${SIDESLIP_BIN}" != /* ]]; then
    export SIDESLIP_BIN="$PWD/$SIDESLIP_BIN"
fi
export SIDESLIP_BIN="${SIDESLIP_BIN:-$repo/target/debug/sideslip}"

# The abi3 module into the venv, with the test extras (pyarrow, pandas, dask,
# distributed, pytest).
start=$(date +%s)
VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" CARGO_INCREMENTAL=0 \
    "$venv/bin/maturin" develop --quiet -m "$here/Cargo.toml" --extras test
echo "python/run-tests.sh: maturin develop took $(( $(date +%s) - start )) s" >&2

cd "$here"
exec "$venv/bin/python" -m pytest -p no:cacheprovider "$@"
