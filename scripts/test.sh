#!/usr/bin/env bash
# Sets up (idempotent) and runs the whole test suite, in the release profile that the app uses
# (one build for both). The end-to-end tests call the wam binary, which setup builds.
set -euo pipefail
cd "$(dirname "$0")/.."
t0=$SECONDS
# Builds the binary the tests run: with every feature (Rerun logging).
bash scripts/setup.sh --test
t_setup=$((SECONDS - t0))
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/wam-target}"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
status=0
cargo test --release --locked --no-fail-fast --workspace --features wam/rerun 2>&1 | tee "$log" || status=$?
# cargo prints one summary per test binary (doc tests last, often empty): add them up.
passed=$(grep -o '[0-9]* passed' "$log" | awk '{s += $1} END {print s + 0}')
failed=$(grep -o '[0-9]* failed' "$log" | awk '{s += $1} END {print s + 0}')
echo "tests: $passed passed, $failed failed"
t_tests=$((SECONDS - t0 - t_setup))
# House style (rustfmt.toml): formatting drift fails the run too, after the tests have reported.
if ! cargo fmt --all --check >/dev/null; then
    echo "cargo fmt --check: the code is not formatted; run cargo fmt" >&2
    status=1
fi
# Lints, as warnings-are-errors, over every crate and target (check mode: on a fresh machine a
# metadata-only pass over the dependencies, a few minutes; seconds once it has run).
if ! cargo clippy --release --locked --workspace --all-targets --features wam/rerun --quiet -- -D warnings; then
    echo "cargo clippy: warnings above (the house rule is none)" >&2
    status=1
fi
t_clippy=$((SECONDS - t0 - t_setup - t_tests))
# Wall times (issue 16: a fresh machine's setup and test commands, measured where they run).
echo "times: setup and build ${t_setup} s, tests ${t_tests} s, clippy ${t_clippy} s, total ${SECONDS} s"
exit "$status"
