#!/usr/bin/env bash
# Builds the Python module sideslip_batch (the batch engine on Arrow data,
# crate sideslip-python) into a virtual environment and runs its tests,
# which compare it with the `sideslip` binary. CI runs it after
# client/python/run-tests.sh, in the same venv:
#
#     SIDESLIP_BIN=target/debug/sideslip python/run-tests.sh
#     python/run-tests.sh -k dask -v          # extra arguments go to pytest
#
# The venv is $SIDESLIP_VENV (default: .venv at the repository root),
# made with python3.11 (or another Python >= 3.10) if missing.
# $SIDESLIP_BIN defaults to target/debug/sideslip (which must have Parquet
# support: `cargo build -p sideslip --features parquet`).
#
# The module is installed in one of two ways, both editable (the package's
# Python files from python/py, the extension module beside them):
#
# - `maturin develop` (the default): the abi3 extension built by maturin in
#   the workspace's target directory, dev profile.
# - SIDESLIP_NATIVE=target/debug/libsideslip_native.so: an extension
#   already built by cargo, copied in as sideslip_native.abi3.so, and the
#   test dependencies installed with pip. CI does this: `cargo build
#   --workspace --all-features --lib --tests` builds the cdylib with the
#   features of the workspace's test build, so it reuses every dependency
#   that build compiled, where maturin (which builds the one package, with
#   its own feature set) would compile most of them again.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
who=python/run-tests.sh
# shellcheck source=../.ci/venv.sh
source "$repo/.ci/venv.sh"
export SIDESLIP_BIN="${SIDESLIP_BIN:-$repo/target/debug/sideslip}"

start=$(date +%s)
if [[ -n "${SIDESLIP_NATIVE:-}" ]]; then
    native="$(cd "$(dirname "$SIDESLIP_NATIVE")" && pwd)/$(basename "$SIDESLIP_NATIVE")"
    if [[ ! -f "$native" ]]; then
        echo "python/run-tests.sh: SIDESLIP_NATIVE=$SIDESLIP_NATIVE is not a file" >&2
        exit 2
    fi
    # The test extra of pyproject.toml (tomllib: Python 3.11 and later).
    mapfile -t deps < <("$venv/bin/python" - "$here/pyproject.toml" <<'PY'
import sys, tomllib
with open(sys.argv[1], "rb") as f:
    project = tomllib.load(f)["project"]
print("\n".join(project["dependencies"] + project["optional-dependencies"]["test"]))
PY
)
    "${pip[@]}" "${deps[@]}"
    cp "$native" "$here/py/sideslip_batch/sideslip_native.abi3.so"
    site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
    echo "$here/py" > "$site/sideslip_batch_dev.pth"
else
    "${pip[@]}" "maturin>=1.16,<2"
    VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" CARGO_INCREMENTAL=0 \
        "$venv/bin/maturin" develop --quiet -m "$here/Cargo.toml" --extras test
fi
echo "python/run-tests.sh: installing the module took $(( $(date +%s) - start )) s" >&2

cd "$here"
exec "$venv/bin/python" -m pytest -p no:cacheprovider "$@"
