#!/usr/bin/env bash
# All tests on a fresh machine: install SUMO (cached), build the workspace (the host binary and
# the plugin libraries the integration tests load), and run every test with cargo-nextest, one
# process per test (libsumo holds one simulation per process). --video: the replay test renders
# a video with xvfb and ffmpeg.
set -euo pipefail
cd "$(dirname "$0")/.."
eval "$(scripts/setup.sh --video)"
if ! cargo nextest --version >/dev/null 2>&1; then
  echo "test: installing cargo-nextest" >&2
  cargo install cargo-nextest --locked --quiet
fi
cargo build --release --workspace --quiet
exec cargo nextest run --release --workspace --no-fail-fast "$@"
