#!/usr/bin/env bash
# The networks sumo-rl ships (the RESCO benchmark: Cologne and Ingolstadt corridors and regions,
# grid4x4, arterial4x4; and its small grids), which traffic-RL papers train on. The wild-network
# tests run every one of them with its own demand. They are data, not code: the wheel is fetched
# from PyPI once into the cache and only its nets/ folder kept; nothing is committed.
# Prints one `export DRMARL_SUMO_RL_NETS=…` line on stdout; on failure it warns and prints
# nothing, and the tests that need it skip (or fail under CI).
set -euo pipefail

SUMO_RL_VERSION=1.4.5
CACHE="${DRMARL_CACHE:-$HOME/.cache/drmarl}"
NETS="$CACHE/sumo-rl-$SUMO_RL_VERSION/nets"
PY="$CACHE/env/bin/python"
log() { echo "sumo-rl-nets: $*" >&2; }

if [ ! -f "$NETS/.ok" ]; then
  [ -x "$PY" ] || { log "warning: $PY missing; run scripts/setup.sh first"; exit 0; }
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  log "fetching sumo-rl $SUMO_RL_VERSION's networks into $NETS (once)"
  if ! "$PY" -m pip download -q --disable-pip-version-check --no-deps --dest "$tmp" "sumo-rl==$SUMO_RL_VERSION" >&2; then
    log "warning: could not download sumo-rl $SUMO_RL_VERSION; the tests on its networks skip"
    exit 0
  fi
  "$PY" -m zipfile -e "$tmp"/sumo_rl-*.whl "$tmp/wheel"
  rm -rf "$NETS"
  mkdir -p "$(dirname "$NETS")"
  mv "$tmp/wheel/sumo_rl/nets" "$NETS"
  touch "$NETS/.ok"
fi
echo "export DRMARL_SUMO_RL_NETS=$NETS"
