#!/usr/bin/env bash
# Installs the Debian libraries the Python wheels need on a fresh machine.
# open3d's wheel links libusb-1.0; the dashboard browser test uses chromium.
set -euo pipefail
need=()
ldconfig -p | grep -q 'libusb-1.0.so.0' || need+=(libusb-1.0-0)
[ "${EVAC_BROWSER:-1}" = 1 ] && ! command -v chromium >/dev/null 2>&1 && need+=(chromium)
[ ${#need[@]} -eq 0 ] && exit 0
sudo=""
[ "$(id -u)" -ne 0 ] && sudo="sudo"
echo "installing system packages: ${need[*]}"
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need[@]}"
