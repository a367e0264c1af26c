#!/usr/bin/env bash
# The main job on a fresh machine: install SUMO and torch (cached), build, and run the paper's
# pipeline for PPO on the 5x5 grid: Phase I, Phase II (the CB-WCE), Phase III (robust
# retraining), then the Phase I and the DR controllers on the 12 demand groups; prints the report.
# Any arguments replace the default `run` arguments, e.g.
#   scripts/run.sh run --plugin ppo --budget smoke
#   scripts/run.sh compare --plugin fixed-time --plugin max-pressure --budget smoke
set -euo pipefail
cd "$(dirname "$0")/.."
eval "$(scripts/setup.sh)"
cargo build --release --workspace --quiet
if [ $# -eq 0 ]; then
  set -- run --plugin ppo --network grid5x5 --budget quick
fi
exec ./target/release/host "$@"
