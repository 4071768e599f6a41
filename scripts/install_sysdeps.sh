#!/usr/bin/env bash
# Installs the Debian packages the project needs when they are missing: OSMesa for headless
# rendering (libosmesa6), Mesa's EGL (libegl1, libegl-mesa0) for `--gl egl`, and libusb-1.0-0,
# which the open3d-cpu wheel links against (`simloc reconstruct`, `--refine icp`).
set -euo pipefail
missing=()
for pkg in libosmesa6 libegl1 libegl-mesa0 libgl1 libusb-1.0-0; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing Debian packages: ${missing[*]}"
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
