#!/usr/bin/env bash
# Installs the real parts drmarl runs on into a cache outside the checkout:
#   SUMO 1.28.0 (eclipse-sumo wheel) in a Python virtual environment keyed by version.
# Idempotent: a second run only checks what is there and takes seconds.
# Prints nothing on stdout but `export` lines, so `eval "$(scripts/setup.sh)"` works.
set -euo pipefail

SUMO_VERSION=1.28.0
CACHE="${DRMARL_CACHE:-$HOME/.cache/drmarl}"
VENV="$CACHE/sumo-$SUMO_VERSION"
log() { echo "setup: $*" >&2; }

# SUMO's binaries need a few X/GL libraries even headless (toolchain.md §A).
missing=()
for lib in libGL.so.1 libX11.so.6 libXext.so.6 libXrender.so.1; do
  ldconfig -p | grep -q "$lib" || missing+=("$lib")
done
if ((${#missing[@]})); then
  log "installing system libraries for SUMO (missing: ${missing[*]})"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libgl1 libx11-6 libxext6 libxrender1 >&2
fi

if [ ! -f "$VENV/.complete" ]; then
  log "installing eclipse-sumo==$SUMO_VERSION into $VENV"
  rm -rf "$VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q --disable-pip-version-check "eclipse-sumo==$SUMO_VERSION" >&2
  touch "$VENV/.complete"
fi

SUMO_HOME="$("$VENV/bin/python" -c 'import sumo; print(sumo.SUMO_HOME)')"
[ -f "$SUMO_HOME/lib64/libsumocpp.so" ] || { log "error: $SUMO_HOME/lib64/libsumocpp.so missing; delete $VENV and rerun"; exit 1; }
# The libsumo build script reads this file when SUMO_HOME is not set, so a plain
# `cargo build` works after setup without exporting anything.
printf '%s\n' "$SUMO_HOME" > "$CACHE/sumo-home"
echo "export SUMO_HOME=$SUMO_HOME"
