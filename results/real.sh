#!/bin/sh
# Regenerates results/real.md: `sideslip evaluate` with every filter kind on
# the race-track log (committed) and on the 31 ME227 logs (converted from
# their public source, not committed: see data/me227/README.md), with the
# default model and again with the a_y bias state (--augment ay-bias).
#
#   results/real.sh ME227_DIR [EXTRA EVALUATE OPTIONS...]
#
# ME227_DIR holds the CSVs that data/convert/me227.py wrote. Extra options
# (say a model option) are passed to both runs and named in the output.
# SIDESLIP may name a built `sideslip` binary; by default it is built and run
# with cargo (dev profile, a few minutes on two cores).
set -eu
cd "$(dirname "$0")/.."
[ $# -ge 1 ] || { echo "usage: results/real.sh ME227_DIR [EXTRA EVALUATE OPTIONS...]" >&2; exit 2; }
me227=$1
shift
[ -d "$me227" ] || { echo "$me227: not a directory; convert the ME227 logs first (data/me227/README.md)" >&2; exit 2; }
if [ -z "${SIDESLIP:-}" ]; then
    cargo build -q -p sideslip
    SIDESLIP="${CARGO_TARGET_DIR:-target}/debug/sideslip"
fi
kinds="ckf srckf mcc-ckf imcc-ckf aickf imcc-aickf imcc-aickf-sqrt ekf ukf"
extra="$*"
out=results/real.md
tmp=$out.tmp
{
    echo "# Every filter on real logs"
    echo
    echo "Made by \`results/real.sh ME227_DIR${extra:+ $extra}\` (ME227_DIR: the CSVs of \`data/convert/me227.py\`, see \`data/me227/README.md\`), which runs"
    echo
    echo "    sideslip evaluate --input data/race-track/250lm.csv.gz --config data/race-track/vehicle.toml --filter $kinds${extra:+ $extra}"
    echo "    sideslip evaluate --input ME227_DIR --config data/me227/vehicle.toml --filter $kinds${extra:+ $extra}"
    echo
    echo "Causal runs, one fresh tracker per log and filter, every filter with the vehicle's config and otherwise the default settings (only the kind differs); RMSE over the rows with true speed ≥ 5 m/s (SPEC §6.3). β = 0 is the baseline of answering no sideslip; \`β / CKF\` is a filter's β RMSE over the CKF's."
    echo
    echo "## Race track (MBDS, 550 s, up to 1.7 g)"
    echo
    echo "\`data/race-track\`: the INS yaw rate and speed are both inputs and truth (the log has no wheel speeds), so r and u say how far a filter strays from its own measurements."
    echo
    # shellcheck disable=SC2086
    "$SIDESLIP" evaluate --input data/race-track/250lm.csv.gz --config data/race-track/vehicle.toml --filter $kinds "$@"
    echo
    echo "## ME227 (VW GTI, 31 logs, up to 13 m/s)"
    echo
    echo "Speed = the rear axle's wheel speeds, truth = OxTS. The first table pools every log; \`vehicles with β ≤ 0.9 × CKF\` counts logs (of those with rows above 5 m/s); \`diverged\` counts logs."
    echo
    # shellcheck disable=SC2086
    "$SIDESLIP" evaluate --input "$me227" --config data/me227/vehicle.toml --filter $kinds "$@"
    echo
    echo "## The a_y bias state (\`augment = \"ay-bias\"\`, SPEC §1.7)"
    echo
    echo "The same two runs with the fourth state an offset of the lateral accelerometer instead of the default's stiffness scale: \`--augment ay-bias\`, which overrides the vehicle file's \`augment\` as \`[vehicle] augment = \"ay-bias\"\` would (its noise is the estimator's constant, not fitted to these logs)."
    echo
    echo "    sideslip evaluate --input data/race-track/250lm.csv.gz --config data/race-track/vehicle.toml --filter $kinds --augment ay-bias${extra:+ $extra}"
    echo "    sideslip evaluate --input ME227_DIR --config data/me227/vehicle.toml --filter $kinds --augment ay-bias${extra:+ $extra}"
    echo
    echo "### Race track, a_y bias"
    echo
    # shellcheck disable=SC2086
    "$SIDESLIP" evaluate --input data/race-track/250lm.csv.gz --config data/race-track/vehicle.toml --filter $kinds --augment ay-bias "$@"
    echo
    echo "### ME227, a_y bias"
    echo
    # shellcheck disable=SC2086
    "$SIDESLIP" evaluate --input "$me227" --config data/me227/vehicle.toml --filter $kinds --augment ay-bias "$@"
} > "$tmp"
mv "$tmp" "$out"
echo "wrote $out" >&2
