#!/usr/bin/env bash
# Installs every dependency flare needs from Debian's packages. Idempotent: packages already present
# are skipped, and apt is only consulted when something is missing.
set -euo pipefail

PKGS=(
  build-essential cmake ninja-build pkg-config ccache git
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libmujoco-dev libqhull-dev libosmesa6-dev
  libeigen3-dev libabsl-dev
  libopencv-dev
  libhdf5-dev nlohmann-json3-dev libsqlite3-dev
  prometheus-cpp-dev libcurl4-openssl-dev libcpp-httplib-dev sqlite3 libjpeg-dev
  libgtest-dev libgmock-dev
  python3-h5py python3-numpy python3-pytest python3-grpcio python3-protobuf
  python3-matplotlib jupyter-nbconvert python3-nbclient python3-ipykernel
  ffmpeg
  prometheus docker-compose python3-yaml openssl libssl-dev
)
# libtorch is large; later issues need it. FLARE_SKIP_TORCH=1 leaves it out.
if [[ "${FLARE_SKIP_TORCH:-0}" != "1" ]]; then PKGS+=(libtorch-dev); fi

missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [[ ${#missing[@]} -eq 0 ]]; then
  echo "install-deps: all ${#PKGS[@]} packages present"
  exit 0
fi
echo "install-deps: installing ${missing[*]}"
SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
