#!/bin/sh
# Installs the Debian packages vMDM needs (SPEC §8). Idempotent: prints nothing
# and touches nothing when every package is already present.
set -eu
PACKAGES="build-essential cmake ccache pkg-config python3-dev xvfb xauth \
libtorch-dev libdnnl-dev pybind11-dev libeigen3-dev libgtest-dev libbenchmark-dev \
libcli11-dev nlohmann-json3-dev zlib1g-dev libzip-dev libspdlog-dev libopenblas0-pthread \
python3-pytest python3-numpy python3-matplotlib ffmpeg blender xz-utils \
libgloo-dev iproute2 \
clang libclang-rt-14-dev \
python3-hypothesis \
assimp-utils patchelf"
missing=""
for p in $PACKAGES; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
[ -z "$missing" ] && exit 0
echo "install_deps: installing:$missing"
if [ "$(id -u)" != 0 ]; then SUDO=sudo; else SUDO=; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
# shellcheck disable=SC2086
$SUDO apt-get install -y -qq $missing >/dev/null
