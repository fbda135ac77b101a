#!/usr/bin/env bash
# Install tectum and everything it needs into the current Python environment.
# System part (Debian/Ubuntu, as root): headless OpenGL (EGL on Mesa's software renderer) so MuJoCo can
# render trial pictures on a machine with no GPU and no screen. Skipped where it is already there.
set -euo pipefail
cd "$(dirname "$0")"
GL_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0"
if command -v apt-get >/dev/null && ! dpkg -s $GL_PACKAGES >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq --no-install-recommends $GL_PACKAGES >/dev/null
  else
    echo "setup.sh: for trial pictures install (as root): apt-get install $GL_PACKAGES" >&2
  fi
fi
python -m pip install -q --upgrade pip
python -m pip install -q -e '.[dev]'
