#!/usr/bin/env bash
# Sets up (idempotent) and runs the whole test suite, in the release profile that the app uses
# (one build for both). The end-to-end tests call the wam binary, which setup builds.
set -euo pipefail
cd "$(dirname "$0")/.."
t0=$SECONDS
bash scripts/setup.sh --test
t_setup=$((SECONDS - t0))
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/wam-target}"
# The tests exercise every feature: the binary they run is built with Rerun logging.
cargo build --release --locked -p wam --features rerun
t_build=$((SECONDS - t0 - t_setup))
log=$(mktemp)
trap 'rm -f "$log"' EXIT
status=0
cargo test --release --locked --no-fail-fast --workspace --features wam/rerun 2>&1 | tee "$log" || status=$?
# cargo prints one summary per test binary (doc tests last, often empty): add them up.
passed=$(grep -o '[0-9]* passed' "$log" | awk '{s += $1} END {print s + 0}')
failed=$(grep -o '[0-9]* failed' "$log" | awk '{s += $1} END {print s + 0}')
echo "tests: $passed passed, $failed failed"
# House style (rustfmt.toml): formatting drift fails the run too, after the tests have reported.
if ! cargo fmt --all --check >/dev/null; then
    echo "cargo fmt --check: the code is not formatted; run cargo fmt" >&2
    status=1
fi
# Wall times (issue 16: a fresh machine's setup and test commands, measured where they run).
echo "times: setup ${t_setup} s, build with Rerun ${t_build} s, tests $((SECONDS - t0 - t_setup - t_build)) s, total ${SECONDS} s"
exit "$status"
