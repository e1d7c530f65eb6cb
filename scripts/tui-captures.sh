#!/usr/bin/env bash
# Drives the terminal workstation in tmux through the whole loop and writes a text capture of
# every screen to docs/tui.md (frames show as half blocks; tmux keeps the text, not colours).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/wam-target}"
work=$(mktemp -d)
sock="wam-captures-$$"
trap 'tmux -L "$sock" kill-server 2>/dev/null || true; rm -rf "$work"' EXIT
scripts/wam demo --task deliver-drink --variant right --setting new --embodiment human --seed 5 --out "$work/human-right.mp4" >/dev/null
t() { tmux -L "$sock" "$@"; }
wait_for() { for _ in $(seq 600); do t capture-pane -p | grep -q "$1" && return 0; sleep 0.1; done; echo "never saw: $1" >&2; exit 1; }
out=docs/tui.md
shot() {
  { echo; echo "### $1"; echo; echo '```text'; t capture-pane -p; echo '```'; } >> "$out"
}
t new-session -d -x 120 -y 36 "cd $work && WAM_LIBRARY=$work/lib $PWD/scripts/wam"
wait_for "No demos yet"
cat > "$out" <<'MD'
# The terminal workstation, screen by screen

Captured by `scripts/tui-captures.sh` (tmux, 120×36): the whole loop on the shipped model —
load a human demo, adapt, preview, roll out, save. Frames are drawn in half blocks (`▀`, upper
pixel as foreground, lower as background); a text capture keeps the characters, not the colours.
MD
shot "Start (empty)"
t send-keys o; t send-keys -l "human-r"; t send-keys Tab; sleep 0.3
shot "Loading a demo (path prompt with Tab completion)"
t send-keys Enter; wait_for "loaded"
shot "1 Demos"
t send-keys 2 v v v n n e e e Enter; wait_for "adapted"
shot "2 Adapt (after 3 inner steps)"
t send-keys 3 Enter; wait_for "preview ready"
shot "3 Preview"
t send-keys 4 Enter; sleep 3
shot "4 Rollout (running)"
t send-keys c; wait_for "rollout cancelled"
t send-keys 5 S; t send-keys -l "drink-right"; t send-keys Enter; wait_for "saved drink-right"
shot "5 Library"
t send-keys "?"; sleep 0.3
shot "Help (?)"
t send-keys x q
echo "wrote $out"
