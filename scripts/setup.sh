#!/usr/bin/env bash
# Sets up this machine for the WAM-TTT workstation and builds it (release).
#
#   1. Debian packages: OpenCV (dev), clang/libclang (OpenCV's bindings), pkg-config,
#      EGL + Mesa (offscreen MuJoCo rendering without a GPU or X server; libegl-dev: wam links
#      libEGL itself to release a job thread's context).
#   2. MuJoCo 3.17.0: the shared library from the PyPI wheel, into .deps/mujoco (no download at
#      build time; mujoco-rs 7.0.0 binds exactly this version).
#   3. The browser viewer's front-end packages from npm (web/package.json + lock: three.js,
#      embedded into the binary at build time, and playwright-core for the browser test).
#   4. cargo build --release -p wam (with --test: with the rerun feature, what the tests run),
#      into $CARGO_TARGET_DIR (default ~/.cache/wam-target, so several clones share one build).
#
# `--test` also installs what the tests drive: tmux (the terminal workstation), Debian's
# chromium (the browser viewer) and the Rerun CLI (from the rerun-sdk wheel, into .deps/, to read
# logged .rrd files back).
#
# Idempotent: each step is skipped when its result is already there, so a second run takes
# seconds. Needs root (or sudo) only when Debian packages are missing.
set -euo pipefail
cd "$(dirname "$0")/.."
WITH_TEST_TOOLS=0
[ "${1:-}" = "--test" ] && WITH_TEST_TOOLS=1
ROOT=$PWD
say() { printf '\033[1msetup:\033[0m %s\n' "$*"; }

APT_PACKAGES=(libopencv-dev clang libclang-dev pkg-config libegl1 libegl-dev libegl-mesa0 libgl1 libgl1-mesa-dri libopengl0)
# Node.js + npm fetch three.js for the viewer (any Node ≥ 18 will do: Debian's or another).
command -v npm >/dev/null 2>&1 || APT_PACKAGES+=(nodejs npm)
# The tests drive `wam` in tmux and the viewer in headless chromium.
((WITH_TEST_TOOLS)) && APT_PACKAGES+=(tmux chromium)
# pip fetches the MuJoCo wheel; any python3 with pip will do (Debian's or another).
python3 -m pip --version >/dev/null 2>&1 || APT_PACKAGES+=(python3 python3-pip)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  say "installing Debian packages: ${missing[*]}"
  SUDO=""
  if [ "$(id -u)" != 0 ]; then
    command -v sudo >/dev/null || { echo "setup: need root or sudo to install: ${missing[*]}" >&2; exit 1; }
    SUDO=sudo
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  say "Debian packages present"
fi

MJ_VERSION=3.17.0
MJ_DIR=.deps/mujoco
if [ ! -f "$MJ_DIR/mujoco/libmujoco.so.$MJ_VERSION" ]; then
  say "installing MuJoCo $MJ_VERSION (PyPI wheel) into $MJ_DIR"
  rm -rf "$MJ_DIR"
  python3 -m pip install --quiet --disable-pip-version-check --no-deps --target "$MJ_DIR" "mujoco==$MJ_VERSION"
else
  say "MuJoCo $MJ_VERSION present"
fi
mkdir -p "$MJ_DIR/lib"
ln -sfn "../mujoco/libmujoco.so.$MJ_VERSION" "$MJ_DIR/lib/libmujoco.so"
ln -sfn "../mujoco/libmujoco.so.$MJ_VERSION" "$MJ_DIR/lib/libmujoco.so.$MJ_VERSION"

RR_VERSION=0.36.3
RR_CLI=.deps/rerun-sdk/rerun_sdk/rerun_cli/rerun
if ((WITH_TEST_TOOLS)); then
  if [ ! -x "$RR_CLI" ] || ! "$RR_CLI" --version </dev/null 2>/dev/null | grep -q "rerun-cli $RR_VERSION"; then
    say "installing the Rerun CLI $RR_VERSION (PyPI rerun-sdk wheel) into .deps/rerun-sdk"
    rm -rf .deps/rerun-sdk
    python3 -m pip install --quiet --disable-pip-version-check --no-deps --target .deps/rerun-sdk "rerun-sdk==$RR_VERSION"
    "$RR_CLI" analytics disable </dev/null >/dev/null 2>&1 || true
  else
    say "Rerun CLI $RR_VERSION present"
  fi
fi

if [ ! -f web/node_modules/.package-lock.json ] || [ web/package-lock.json -nt web/node_modules/.package-lock.json ]; then
  say "installing the viewer's npm packages (web/package-lock.json)"
  (cd web && npm ci --no-audit --no-fund --loglevel=error)
else
  say "viewer npm packages present"
fi

command -v cargo >/dev/null || { echo "setup: cargo not found: install a Rust toolchain (rustup) first" >&2; exit 1; }
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/wam-target}"
# The tests run the binary with Rerun logging, whose dependencies change the features of shared
# crates (serde, tokio, syn, …) and so the build of nearly every crate: with --test, build that
# flavour alone instead of the plain one and then the other (issue 16: a fresh machine's test
# command spent ~12 min on a plain build that the tests did not use).
FEATURES=()
((WITH_TEST_TOOLS)) && FEATURES=(--features rerun)
say "building (release${FEATURES:+, with Rerun logging}) into $CARGO_TARGET_DIR"
cargo build --release --locked -p wam "${FEATURES[@]}"
# A copy of the library beside the binaries (see scripts/rpath.rs).
mkdir -p "$CARGO_TARGET_DIR/release/mujoco-lib"
cp -f "$MJ_DIR/mujoco/libmujoco.so.$MJ_VERSION" "$CARGO_TARGET_DIR/release/mujoco-lib/"
# Wall time (issue 16: a fresh machine's setup, measured where it runs; seconds once set up).
say "ready in ${SECONDS} s: scripts/wam --help   (binary: $CARGO_TARGET_DIR/release/wam)"
