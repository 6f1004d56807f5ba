#!/usr/bin/env bash
# Creates (or reuses) the project's virtual environment, .venv, with Python 3.12 and installs
# the project into it. Sourced by scripts/demo.sh and scripts/test.sh; safe to rerun.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

find_python312() {
  local candidate
  for candidate in python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12 "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /root/.pyenv/versions/3.12*/bin/python3.12; do
    if "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' >/dev/null 2>&1; then
      command -v "$candidate" 2>/dev/null || echo "$candidate"
      return 0
    fi
  done
  return 1
}

# System packages. Offscreen rendering of the MuJoCo twin (MUJOCO_GL=egl): Debian's libegl1 and libgl1 (with their
# recommended Mesa drivers). MUJOCO_GL=osmesa with libosmesa6 works too.
# Video decoding: FFmpeg's shared libraries (Debian's ffmpeg package, FFmpeg 4 to 8 on current Debian and Ubuntu), which
# the torchcodec that LeRobot installs loads; without them every LeRobot command that reads a dataset logs torchcodec's
# loading traceback and falls back to PyAV (docs/video_decoding.md: the choice and its measured decode speed).
apt_install() {  # apt_install [apt-get options] PACKAGE...: as root, or with sudo
  local sudo=""; [ "$(id -u)" = 0 ] || sudo="sudo"
  echo "Installing system packages: $*"
  $sudo apt-get update -qq && $sudo apt-get install -y -qq -o DPkg::Lock::Timeout=300 "$@" >/dev/null
}
has_lib() { ldconfig -p | grep -F "$1" >/dev/null; }  # grep reads it all: no SIGPIPE under pipefail
if command -v apt-get >/dev/null 2>&1; then
  has_lib 'libEGL.so.1 ' || apt_install libegl1 libgl1
  has_lib 'libavcodec.so.' || apt_install --no-install-recommends ffmpeg
fi
if [ ! -x .venv/bin/python ]; then
  PY="$(find_python312)" || { echo "error: LeRobot 0.6 needs Python 3.12; no python3.12 found (tried PATH and pyenv)" >&2; exit 1; }
  echo "Creating .venv with $PY"
  "$PY" -m venv .venv
fi
# Reinstall only when the project's requirements changed.
STAMP=".venv/.feelworld-installed-$(sha1sum pyproject.toml | cut -c1-12)"
if [ ! -f "$STAMP" ]; then
  echo "Installing the project and its dependencies into .venv (LeRobot pulls a CUDA build of torch, ~6 GB)"
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -e ".[dev]"
  rm -f .venv/.feelworld-installed-*
  touch "$STAMP"
fi
export PATH="$ROOT/.venv/bin:$PATH"
export HF_HUB_OFFLINE="${HF_HUB_OFFLINE:-1}"
export WANDB_MODE="${WANDB_MODE:-disabled}"
# The MuJoCo twin renders offscreen with EGL (Debian's libegl1 libgl1, installed above).
export MUJOCO_GL="${MUJOCO_GL:-egl}"
