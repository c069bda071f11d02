# The Python virtual environment of the test scripts, sourced (not run) by
# client/python/run-tests.sh and python/run-tests.sh with `repo` set to the
# repository root and `who` to the script's name for its messages. Sets
# `venv` ($SIDESLIP_VENV, default .venv at the repository root), made with
# the first Python >= 3.10 on PATH (python3.11 preferred) if missing, with
# pip upgraded, and `pip`, the array that installs into it quietly.

venv="${SIDESLIP_VENV:-$repo/.venv}"
if [[ ! -x "$venv/bin/python" ]]; then
    python=""
    for candidate in python3.11 python3.12 python3.13 python3.10 python3; do
        if command -v "$candidate" >/dev/null 2>&1 &&
            "$candidate" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
            python="$candidate"
            break
        fi
    done
    if [[ -z "$python" ]]; then
        echo "$who: need Python 3.10 or newer (python3.11 preferred); none found on PATH" >&2
        exit 2
    fi
    echo "$who: creating $venv with $python" >&2
    "$python" -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip install --quiet --disable-pip-version-check)
"${pip[@]}" --upgrade pip

# Relative SIDESLIP_BIN paths are taken from where the script was started.
if [[ -n "${SIDESLIP_BIN:-}" && "${SIDESLIP_BIN}" != /* ]]; then
    export SIDESLIP_BIN="$PWD/$SIDESLIP_BIN"
fi
