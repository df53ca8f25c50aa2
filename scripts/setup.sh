#!/usr/bin/env bash
# HiMAQ set-up: installs everything the build, the binaries and the tests need into
# a cache outside the repository, idempotently, from the package registries only.
#
#   scripts/setup.sh            install what is missing, verify what is there (the
#                               libtorch route stays the one chosen last: CPU at first)
#   scripts/setup.sh --cuda     switch the build to libtorch with CUDA (torch 2.13.0 and
#                               its nvidia-* wheels: 4 GB), installing it if missing
#   scripts/setup.sh --cpu      switch the build back to the CPU route
#   scripts/setup.sh --with-torch-reference
#                               also the PyTorch reference for `himaq bench codebook`
#                               (torch 2.13.0 with its CUDA wheels: 4.7 GB; never needed
#                               to build, test or train)
#
# Environment:
#   HIMAQ_CACHE   where to install (default: $HOME/.cache/himaq)
#
# Layout of the cache (each component carries a VERSION file that is checked):
#   libtorch-cpu/torch/{include,lib,build-version,ROUTE}
#                                                libtorch 2.13.0, CPU route (pruned wheel)
#   libtorch-cuda/{torch,nvidia}/                libtorch 2.13.0 with CUDA 13 and its libraries
#                                                (only after --cuda)
#   libtorch -> libtorch-cpu | libtorch-cuda     the route the build links (.cargo/config.toml)
#   mujoco/{include/mujoco,lib}                  libmujoco 4.0.1 and its headers
#   assets/adroit_hand/                          Adroit MJCF models, meshes, textures
#   venv/                                        Python reference implementations (tests only)
#   venv-torch/                                  PyTorch reference (only with --with-torch-reference)
#
# The repository gets one link, .himaq-deps -> the cache, through which
# .cargo/config.toml finds libtorch and MuJoCo wherever the cache lives.
set -euo pipefail

LIBTORCH_VERSION=2.13.0
CUDA_RUNTIME_WHEEL=nvidia-cuda-runtime==13.0.96
CUDA_CUPTI_WHEEL=nvidia-cuda-cupti==13.0.85
MUJOCO_VERSION=4.0.1
GYMNASIUM_ROBOTICS_VERSION=1.4.2
# libegl1, libegl-mesa0, libgl1-mesa-dri and ffmpeg: offscreen rendering
# (`himaq render`: EGL, Mesa's software renderer, the video encoder);
# chromium and chromium-driver: the study app's browser tests. openssl: the
# remote-actor tests make their TLS certificates with it.
APT_PACKAGES=(g++ pkg-config libhdf5-dev python3-venv libegl1 libegl-mesa0 libgl1-mesa-dri ffmpeg
  chromium chromium-driver openssl)

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cache=${HIMAQ_CACHE:-$HOME/.cache/himaq}

say() { printf '[setup] %s\n' "$*" >&2; }
die() {
  printf '[setup] error: %s\n' "$1" >&2
  [ $# -gt 1 ] && printf '[setup] fix: %s\n' "$2" >&2
  exit 1
}

# pip download of one wheel for CPython 3.11 / manylinux x86_64 into a folder.
fetch_wheel() {
  local dest=$1
  shift
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_25_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform any \
    -d "$dest" "$@" ||
    die "could not download $* from the Python package index" \
      "check that this machine reaches the registry (python3 -m pip download $*)"
}

check_cache_writable() {
  if ! mkdir -p "$cache" 2>/dev/null || ! touch "$cache/.write-test" 2>/dev/null; then
    die "the cache directory $cache is not writable" \
      "set HIMAQ_CACHE to a folder you can write, e.g. HIMAQ_CACHE=\$HOME/.cache/himaq"
  fi
  rm -f "$cache/.write-test"
}

# Fail before any download when a component is present at another version: it may
# belong to another checkout, so it is never replaced silently.
check_versions() {
  local file route
  for route in libtorch libtorch-cpu libtorch-cuda; do
    file=$cache/$route/torch/build-version
    if [ -e "$file" ] && [ "$(cat "$file")" != "$LIBTORCH_VERSION" ]; then
      die "libtorch in $cache/$route is version $(cat "$file"), HiMAQ needs $LIBTORCH_VERSION (tch 0.26.0)" \
        "remove it (rm -rf $cache/$route) and run scripts/setup.sh again, or set HIMAQ_CACHE to another folder"
    fi
  done
  file=$cache/mujoco/VERSION
  if [ -e "$file" ] && [ "$(cat "$file")" != "$MUJOCO_VERSION" ]; then
    die "MuJoCo in $cache/mujoco is version $(cat "$file"), HiMAQ needs $MUJOCO_VERSION" \
      "remove it (rm -rf $cache/mujoco) and run scripts/setup.sh again"
  fi
}

install_apt_packages() {
  local missing=() p
  for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return
  say "installing Debian packages: ${missing[*]}"
  local sudo=()
  [ "$(id -u)" -eq 0 ] || sudo=(sudo)
  "${sudo[@]}" apt-get update -qq &&
    DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null ||
    die "could not install ${missing[*]}" "apt-get install ${missing[*]}"
}

# Caches made before the CUDA route held the CPU route in libtorch/ itself.
move_legacy_libtorch() {
  if [ -d "$cache/libtorch" ] && [ ! -L "$cache/libtorch" ]; then
    [ -e "$cache/libtorch-cpu" ] && die "both $cache/libtorch and $cache/libtorch-cpu exist" \
      "remove the one you do not use (rm -rf $cache/libtorch) and run scripts/setup.sh again"
    mv "$cache/libtorch" "$cache/libtorch-cpu"
    echo cpu >"$cache/libtorch-cpu/torch/ROUTE"
  fi
}

install_libtorch_cpu() {
  local dest=$cache/libtorch-cpu
  if [ -f "$dest/torch/ROUTE" ] && [ -f "$dest/torch/lib/libtorch_cpu.so" ] &&
    [ -f "$dest/torch/lib/libcudart.so.13" ]; then
    return
  fi
  say "installing libtorch $LIBTORCH_VERSION (CPU route) into $dest"
  local tmp
  tmp=$(mktemp -d "$cache/.tmp-libtorch.XXXXXX")
  fetch_wheel "$tmp" "torch==$LIBTORCH_VERSION" "$CUDA_RUNTIME_WHEEL" "$CUDA_CUPTI_WHEEL"
  mkdir -p "$tmp/out"
  unzip -q "$tmp"/torch-*.whl 'torch/include/*' 'torch/lib/*' -d "$tmp/out"
  # The CUDA halves of the wheel are 0.5 GB and unused on CPU; libtorch_cpu.so itself
  # only needs the CUDA runtime and CUPTI, which the two small wheels provide.
  rm -f "$tmp"/out/torch/lib/{libtorch_cuda.so,libtorch_cuda_linalg.so,libc10_cuda.so,libtorch_nvshmem.so,libtorch_python.so,libcaffe2_nvrtc.so}
  unzip -q -j "$tmp"/nvidia_cuda_runtime-*.whl 'nvidia/cu13/lib/libcudart.so.13' -d "$tmp/out/torch/lib"
  unzip -q -j "$tmp"/nvidia_cuda_cupti-*.whl 'nvidia/cu13/lib/libcupti.so.13' -d "$tmp/out/torch/lib"
  # torch-sys links libtorch_cuda when the file exists; rust-lld and GNU ld disagree
  # about a missing one, an empty stand-in satisfies both.
  echo 'void himaq_libtorch_cuda_stand_in(void) {}' |
    gcc -shared -fPIC -x c - -o "$tmp/out/torch/lib/libtorch_cuda.so"
  finish_libtorch "$tmp/out" cpu "$dest"
  rm -rf "$tmp"
}

# The whole wheel and the nvidia-* wheels it requires, laid out as in site-packages:
# libtorch_cuda.so finds them through its rpath ($ORIGIN/../../nvidia/*/lib).
# An installed PyTorch reference of the same version is reused (hard links, no
# second download).
install_libtorch_cuda() {
  local dest=$cache/libtorch-cuda
  if [ -f "$dest/torch/ROUTE" ] && [ -f "$dest/torch/lib/libtorch_cuda.so" ] &&
    [ -d "$dest/nvidia/cu13/lib" ]; then
    return
  fi
  local tmp reference
  tmp=$(mktemp -d "$cache/.tmp-libtorch-cuda.XXXXXX")
  mkdir -p "$tmp/out/torch"
  reference=$(reference_torch_site_packages)
  if [ -n "$reference" ]; then
    say "installing libtorch $LIBTORCH_VERSION (CUDA route) into $dest from the PyTorch reference in $reference"
    cp -al "$reference/torch/include" "$reference/torch/lib" "$tmp/out/torch/" 2>/dev/null ||
      cp -a "$reference/torch/include" "$reference/torch/lib" "$tmp/out/torch/"
    cp -al "$reference/nvidia" "$tmp/out/" 2>/dev/null || cp -a "$reference/nvidia" "$tmp/out/"
  else
    say "installing libtorch $LIBTORCH_VERSION (CUDA route, about 4 GB) into $dest"
    python3 -m pip download --quiet --only-binary=:all: \
      --python-version 3.11 --implementation cp \
      --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
      --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform any \
      -d "$tmp" "torch==$LIBTORCH_VERSION" ||
      die "could not download torch==$LIBTORCH_VERSION and its CUDA wheels from the Python package index" \
        "check that this machine reaches the registry and that 8 GB are free in $cache"
    unzip -q "$tmp"/torch-*.whl 'torch/include/*' 'torch/lib/*' -d "$tmp/out"
    local wheel
    for wheel in "$tmp"/nvidia_*.whl; do
      unzip -q -o "$wheel" 'nvidia/*' -d "$tmp/out"
    done
  fi
  rm -f "$tmp/out/torch/lib/libtorch_python.so"
  finish_libtorch "$tmp/out" cuda "$dest"
  rm -rf "$tmp"
}

reference_torch_site_packages() {
  local python=$cache/venv-torch/bin/python
  [ -x "$python" ] || return 0
  "$python" - "$LIBTORCH_VERSION" 2>/dev/null <<'PY' || true
import os, sys, torch
if torch.__version__.split("+")[0] == sys.argv[1] and torch.version.cuda:
    print(os.path.dirname(os.path.dirname(torch.__file__)))
PY
}

# Stamps an unpacked route (build-version for torch-sys's check, ROUTE for the
# build scripts and `himaq doctor`) and moves it into place.
finish_libtorch() {
  local out=$1 route=$2 dest=$3
  echo "$LIBTORCH_VERSION" >"$out/torch/build-version"
  echo "$route" >"$out/torch/ROUTE"
  rm -rf "$dest"
  mv "$out" "$dest"
}

# Points libtorch at the chosen route. A switch touches the route's ROUTE file,
# which every build script watches: binaries are relinked, with rpaths to the
# new route, on the next cargo build.
select_libtorch_route() {
  local route=$1 link=$cache/libtorch
  if [ "$(readlink "$link" 2>/dev/null)" != "libtorch-$route" ]; then
    [ -L "$link" ] && say "switching the libtorch route to $route (the next build relinks)"
    rm -f "$link"
    ln -s "libtorch-$route" "$link"
    touch "$cache/libtorch-$route/torch/ROUTE"
  fi
}

current_libtorch_route() {
  case "$(readlink "$cache/libtorch" 2>/dev/null)" in
    libtorch-cuda) echo cuda ;;
    *) echo cpu ;;
  esac
}

install_mujoco() {
  local dest=$cache/mujoco
  if [ -f "$dest/VERSION" ] && [ -f "$dest/lib/libmujoco.so.$MUJOCO_VERSION" ] &&
    [ -f "$dest/include/mujoco/mujoco.h" ]; then
    return
  fi
  say "installing MuJoCo $MUJOCO_VERSION into $dest"
  local tmp
  tmp=$(mktemp -d "$cache/.tmp-mujoco.XXXXXX")
  fetch_wheel "$tmp" "mujoco-core==$MUJOCO_VERSION"
  unzip -q "$tmp"/mujoco_core-*.whl "mujoco/libmujoco.so.$MUJOCO_VERSION" 'mujoco/include/mujoco/*' -d "$tmp/out"
  mkdir -p "$tmp/out/mujoco/lib"
  mv "$tmp/out/mujoco/libmujoco.so.$MUJOCO_VERSION" "$tmp/out/mujoco/lib/"
  ln -s "libmujoco.so.$MUJOCO_VERSION" "$tmp/out/mujoco/lib/libmujoco.so"
  echo "$MUJOCO_VERSION" >"$tmp/out/mujoco/VERSION"
  rm -rf "$dest"
  mv "$tmp/out/mujoco" "$dest"
  rm -rf "$tmp"
}

install_assets() {
  local dest=$cache/assets
  local task ok=1
  for task in door hammer pen relocate; do
    [ -f "$dest/adroit_hand/adroit_$task.xml" ] || ok=0
  done
  if [ $ok -eq 1 ] && [ "$(cat "$dest/VERSION" 2>/dev/null)" = "gymnasium-robotics==$GYMNASIUM_ROBOTICS_VERSION" ]; then
    return
  fi
  say "installing the Adroit models (gymnasium-robotics $GYMNASIUM_ROBOTICS_VERSION) into $dest"
  local tmp
  tmp=$(mktemp -d "$cache/.tmp-assets.XXXXXX")
  fetch_wheel "$tmp" "gymnasium-robotics==$GYMNASIUM_ROBOTICS_VERSION"
  unzip -q "$tmp"/gymnasium_robotics-*.whl 'gymnasium_robotics/envs/assets/adroit_hand/*' -d "$tmp/out"
  mkdir -p "$tmp/assets"
  mv "$tmp/out/gymnasium_robotics/envs/assets/adroit_hand" "$tmp/assets/adroit_hand"
  echo "gymnasium-robotics==$GYMNASIUM_ROBOTICS_VERSION" >"$tmp/assets/VERSION"
  rm -rf "$dest"
  mv "$tmp/assets" "$dest"
  rm -rf "$tmp"
}

# The Python reference implementations the parity tests compare against. Never used
# by the binaries at run time.
install_reference_venv() {
  local dest=$cache/venv req=$repo/scripts/requirements-reference.txt
  local stamp
  stamp=$(sha256sum "$req" | cut -d' ' -f1)
  if [ -x "$dest/bin/python" ] && [ "$(cat "$dest/.requirements-sha256" 2>/dev/null)" = "$stamp" ]; then
    return
  fi
  say "installing the Python reference environment into $dest"
  rm -rf "$dest"
  python3 -m venv "$dest" || die "python3 -m venv failed" "apt-get install python3-venv"
  "$dest/bin/python" -m pip install --quiet --prefer-binary -r "$req" ||
    die "could not install the reference packages from $req" "check the Python package index is reachable"
  echo "$stamp" >"$dest/.requirements-sha256"
}

# One folder of links to every shared library, for processes started without the
# binaries' rpaths (doctests).
link_runtime_libs() {
  local dir=$cache/runtime-lib f
  rm -rf "$dir"
  mkdir -p "$dir"
  for f in "$cache"/libtorch/torch/lib/*.so* "$cache"/libtorch/nvidia/*/lib/*.so* "$cache"/mujoco/lib/*.so*; do
    [ -e "$f" ] && ln -sf "$f" "$dir/$(basename "$f")"
  done
}

install_torch_reference() {
  local dest=$cache/venv-torch
  if [ -x "$dest/bin/python" ] && "$dest/bin/python" -c "import torch; assert torch.__version__.startswith('$LIBTORCH_VERSION')" 2>/dev/null; then
    return
  fi
  say "installing the PyTorch reference (torch $LIBTORCH_VERSION, 4.7 GB) into $dest"
  rm -rf "$dest"
  python3 -m venv "$dest" || die "python3 -m venv failed" "apt-get install python3-venv"
  "$dest/bin/python" -m pip install --quiet "torch==$LIBTORCH_VERSION" numpy ||
    die "could not install torch==$LIBTORCH_VERSION into $dest" "check the Python package index is reachable and 5 GB of disk are free"
}

link_into_repo() {
  local link=$repo/.himaq-deps
  if [ "$(readlink "$link" 2>/dev/null)" != "$cache" ]; then
    rm -f "$link"
    ln -s "$cache" "$link"
  fi
}

main() {
  local with_torch=0 route="" arg
  for arg in "$@"; do
    case $arg in
      --with-torch-reference) with_torch=1 ;;
      --cuda) route=cuda ;;
      --cpu) route=cpu ;;
      *) die "unknown option $arg" "scripts/setup.sh [--cpu | --cuda] [--with-torch-reference]" ;;
    esac
  done
  command -v cargo >/dev/null || die "cargo is not installed" "install Rust 1.89 or newer (rustup)"
  command -v python3 >/dev/null || die "python3 is not installed" "apt-get install python3 python3-venv python3-pip"
  cache=$(mkdir -p "$cache" 2>/dev/null && cd "$cache" 2>/dev/null && pwd -P || echo "$cache")
  check_cache_writable
  check_versions
  install_apt_packages
  move_legacy_libtorch
  [ -n "$route" ] || route=$(current_libtorch_route)
  [ "$route" = cpu ] && install_libtorch_cpu
  install_mujoco
  install_assets
  install_reference_venv
  [ $with_torch -eq 1 ] && install_torch_reference
  [ "$route" = cuda ] && install_libtorch_cuda
  select_libtorch_route "$route"
  link_runtime_libs
  link_into_repo
  say "ready: $cache ($(du -sh "$cache" 2>/dev/null | cut -f1)), libtorch route: $route"
}

main "$@"
