#!/usr/bin/env bash
# The main job on a fresh machine: install SUMO (cached), build, and evaluate the max-pressure
# baseline on the paper's 5x5 grid over its 12 demand groups; prints the table.
# Any arguments replace the default `run` arguments, e.g.
#   scripts/run.sh compare --plugin fixed-time --plugin max-pressure --budget smoke
set -euo pipefail
cd "$(dirname "$0")/.."
eval "$(scripts/setup.sh)"
cargo build --release --workspace --quiet
if [ $# -eq 0 ]; then
  set -- run --plugin max-pressure --network grid5x5 --budget quick
fi
exec ./target/release/host "$@"
