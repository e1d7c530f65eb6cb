#!/usr/bin/env bash
# Sets up (idempotent) and runs the whole test suite, in the release profile that the app uses
# (one build for both). The end-to-end tests call the wam binary, which setup builds.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --test
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/wam-target}"
# The tests exercise every feature: the binary they run is built with Rerun logging.
cargo build --release --locked -p wam --features rerun
log=$(mktemp)
trap 'rm -f "$log"' EXIT
status=0
cargo test --release --locked --no-fail-fast --workspace --features wam/rerun 2>&1 | tee "$log" || status=$?
# cargo prints one summary per test binary (doc tests last, often empty): add them up.
passed=$(grep -o '[0-9]* passed' "$log" | awk '{s += $1} END {print s + 0}')
failed=$(grep -o '[0-9]* failed' "$log" | awk '{s += $1} END {print s + 0}')
echo "tests: $passed passed, $failed failed"
exit "$status"
