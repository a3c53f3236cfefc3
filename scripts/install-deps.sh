#!/usr/bin/env bash
# Installs every Debian package that voltree's build, tests, benchmarks and demo need.
# Idempotent: packages already present are skipped, and apt is only called when needed.
set -euo pipefail

PACKAGES=(
  build-essential cmake pkg-config ninja-build
  liblmdb-dev lmdb-utils libzstd-dev zstd xz-utils
  libboost-dev
  libegl-dev libgl-dev libegl-mesa0 libgl1-mesa-dri libgbm1 mesa-utils-bin
  libepoxy-dev
  libgtest-dev libgmock-dev
  libcli11-dev nlohmann-json3-dev libspdlog-dev libfmt-dev
  libpng-dev zlib1g-dev libxxhash-dev
  libgdcm-dev libtiff-dev     # import of DICOM series and TIFF stacks
  libniftiio-dev libnifti2-dev libznz-dev   # nifti1_io.h needs nifti1.h (libnifti2-dev) and znzlib
  redis-server memcached libhiredis-dev libmemcached-dev
  gnuplot-nox
  libglfw3-dev libimgui-dev   # voltree view: the window and the panel (imgui backends compiled in)
  xvfb xauth xdotool          # tests/view: a real X server and real input events
  openmpi-bin libopenmpi-dev paraview-dev   # voltree-mpi (mpi/): MPI, and IceT (shipped in paraview-dev)
  invesalius-examples mricron-data
)
# make fuzz only (scripts/install-deps.sh --fuzz): clang with libFuzzer and the sanitizer runtimes.
FUZZ_PACKAGES=(clang-14 libclang-rt-14-dev)
# A developer's machine (scripts/install-deps.sh --dev): ccache, which the Makefile uses when
# it is installed, so that checkouts and worktrees share objects. CI builds without it.
DEV_PACKAGES=(ccache)
case ${1:-} in
  --fuzz) PACKAGES+=("${FUZZ_PACKAGES[@]}") ;;
  --dev) PACKAGES+=("${DEV_PACKAGES[@]}") ;;
esac

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if ((${#missing[@]} == 0)); then
  echo "install-deps: all ${#PACKAGES[@]} packages present"
  exit 0
fi

SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
# Debian starts these services on install; the benchmarks start their own instances.
for svc in redis-server memcached; do
  (command -v systemctl >/dev/null && $SUDO systemctl stop "$svc" 2>/dev/null) || true
done
echo "install-deps: done"
