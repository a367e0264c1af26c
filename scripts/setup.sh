#!/usr/bin/env bash
# Installs the real parts drmarl runs on into one cached Python environment outside the checkout:
#   SUMO 1.28.0 (eclipse-sumo wheel): sumo, netconvert, libsumo's headers and libsumocpp.so
#   torch 2.13.0 (the PyPI wheel): libtorch for tch 0.26, which needs exactly this version
# Each component is installed once and marked done by version; a second run takes seconds.
# `--video` also installs xvfb and ffmpeg (apt), which `host replay --video` renders with; without
# root or sudo it warns and goes on (the video test then skips, except under CI=true).
# Prints only `export` lines on stdout, so `eval "$(scripts/setup.sh)"` prepares a shell for cargo:
# SUMO_HOME for the libsumo binding, and LIBTORCH_USE_PYTORCH=1 with the environment's python
# first on PATH for torch-sys. `DRMARL_NO_TORCH=1` skips torch (the baselines do not need it).
set -euo pipefail

SUMO_VERSION=1.28.0
TORCH_VERSION=2.13.0
CACHE="${DRMARL_CACHE:-$HOME/.cache/drmarl}"
VENV="$CACHE/env"
log() { echo "setup: $*" >&2; }
VIDEO=0
for arg in "$@"; do
  case "$arg" in
    --video) VIDEO=1 ;;
    *) log "error: unknown argument $arg (the one option is --video)"; exit 2 ;;
  esac
done

# SUMO's binaries need a few X/GL libraries even headless (toolchain.md §A).
# (ldconfig's list is read once: `ldconfig -p | grep -q` under pipefail fails at random when grep
# exits early and ldconfig dies of SIGPIPE, which looked like a missing library.)
missing=()
libs="$(ldconfig -p)"
for lib in libGL.so.1 libX11.so.6 libXext.so.6 libXrender.so.1; do
  grep -qF "$lib" <<<"$libs" || missing+=("$lib")
done
# The report's figures draw their text with DejaVu Sans (host/src/plots.rs).
font=()
[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] || font=(fonts-dejavu-core)
if ((${#missing[@]} + ${#font[@]})); then
  log "installing system packages (missing: ${missing[*]} ${font[*]})"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libgl1 libx11-6 libxext6 libxrender1 "${font[@]}" >&2
fi

if ((VIDEO)) && ! { command -v xvfb-run && command -v xauth && command -v ffmpeg; } >/dev/null; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  if [ -z "$SUDO" ] || sudo -n true 2>/dev/null; then
    log "installing xvfb and ffmpeg for host replay --video"
    { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq xvfb xauth ffmpeg; } >&2 \
      || log "warning: apt could not install xvfb and ffmpeg; host replay --video will not work"
  else
    log "warning: cannot install xvfb and ffmpeg without root or sudo; host replay --video will not work"
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  log "creating the Python environment $VENV"
  python3 -m venv "$VENV"
fi
pip_install() {  # name version marker
  if [ ! -f "$VENV/.$3" ]; then
    log "installing $1==$2 into $VENV (once)"
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check "$1==$2" >&2
    touch "$VENV/.$3"
  fi
}
pip_install eclipse-sumo "$SUMO_VERSION" "sumo-$SUMO_VERSION.ok"
if [ -z "${DRMARL_NO_TORCH:-}" ]; then
  pip_install torch "$TORCH_VERSION" "torch-$TORCH_VERSION.ok"
fi

SUMO_HOME="$("$VENV/bin/python" -c 'import sumo; print(sumo.SUMO_HOME)')"
[ -f "$SUMO_HOME/lib64/libsumocpp.so" ] || { log "error: $SUMO_HOME/lib64/libsumocpp.so missing; delete $VENV and rerun"; exit 1; }
# The libsumo build script reads this file when SUMO_HOME is not set.
printf '%s\n' "$SUMO_HOME" > "$CACHE/sumo-home"
echo "export SUMO_HOME=$SUMO_HOME"
if [ -z "${DRMARL_NO_TORCH:-}" ]; then
  echo "export VIRTUAL_ENV=$VENV"
  echo "export PATH=$VENV/bin:\$PATH"
  echo "export LIBTORCH_USE_PYTORCH=1"
fi
