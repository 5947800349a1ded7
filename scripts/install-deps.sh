#!/usr/bin/env bash
# Installs, through apt, the Debian 12 packages dekf needs that are not there yet.
# Safe to run again: it does nothing when everything is installed.
set -euo pipefail

packages=(
  cmake g++ make pkg-config
  libmrpt-dev mrpt-apps
  libeigen3-dev libopencv-dev libopencv-contrib-dev
  libpcl-dev liboctomap-dev libosmesa6-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  gnuplot-nox zlib1g-dev
)
# Extra packages of one script (scripts/fuzz.sh: clang-14 libclang-rt-14-dev) as arguments.
packages+=("$@")

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
sudo_cmd=()
if [ "$(id -u)" -ne 0 ]; then sudo_cmd=(sudo); fi
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
