#!/usr/bin/env bash
# All tests on a fresh machine: install SUMO (cached), build the workspace (the host binary and
# the plugin libraries the integration tests load), and run every test with cargo-nextest, one
# process per test (libsumo holds one simulation per process). --video: the replay test renders
# a video with xvfb and ffmpeg. The sweep test submits to a real Slurm: a one-node cluster is
# started here (scripts/slurm-local.sh) unless SLURM_CONF names one already, and stopped after.
# sumo-rl's networks (the RESCO benchmark) are fetched once into the cache for the tests on them.
set -euo pipefail
cd "$(dirname "$0")/.."
eval "$(scripts/setup.sh --video)"
eval "$(scripts/sumo-rl-nets.sh)"
if ! cargo nextest --version >/dev/null 2>&1; then
  echo "test: installing cargo-nextest" >&2
  cargo install cargo-nextest --locked --quiet
fi
cargo build --release --workspace --quiet
if [ -z "${SLURM_CONF:-}" ]; then
  if slurm_env="$(scripts/slurm-local.sh start)"; then
    eval "$slurm_env"
    trap 'scripts/slurm-local.sh stop "$DRMARL_SLURM_DIR"' EXIT
  else
    echo "test: no local Slurm cluster (the Slurm sweep test skips, or fails under CI)" >&2
  fi
fi
cargo nextest run --release --workspace --no-fail-fast "$@"
