#!/usr/bin/env bash
# Builds anchordist's C library and installs it into a prefix, for pkg-config and CMake:
#
#   bash capi/install.sh --prefix /usr/local [--profile dist|release] [--no-build]
#
# PREFIX/include/anchordist.h, PREFIX/lib/libanchordist_c.a, the shared library
# PREFIX/lib/libanchordist_c.so.VERSION with its soname link libanchordist_c.so.ABI and the
# development link libanchordist_c.so, PREFIX/lib/pkgconfig/anchordist.pc and
# PREFIX/lib/cmake/anchordist/ (find_package(anchordist): anchordist::anchordist, shared, and
# anchordist::anchordist_static). Every installed file is relocatable: the prefix may be moved.
# --profile: cargo's profile (default dist: fat LTO, stripped; release builds faster);
# --no-build: install what the profile's target folder already holds. Linux (ELF) only.
set -euo pipefail

usage() { sed -n '2,13s/^# \{0,1\}//p' "$0"; }
prefix="" profile=dist build=1
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix=${2:?--prefix needs a folder}; shift 2 ;;
    --prefix=*) prefix=${1#--prefix=}; shift ;;
    --profile) profile=${2:?--profile needs a name}; shift 2 ;;
    --profile=*) profile=${1#--profile=}; shift ;;
    --no-build) build=0; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "install.sh: unknown argument $1" >&2; usage >&2; exit 2 ;;
  esac
done
[ -n "$prefix" ] || { echo "install.sh: give --prefix FOLDER" >&2; usage >&2; exit 2; }
mkdir -p "$prefix"
prefix=$(cd "$prefix" && pwd)  # relative to the caller's folder, before the cd below
cd "$(dirname "$0")/.."
[ "$(uname -s)" = Linux ] || { echo "install.sh: Linux only (an ELF soname)" >&2; exit 1; }

version=$(sed -n 's/^version = "\(.*\)"$/\1/p' capi/Cargo.toml | head -n1)
abi=$(sed -n 's/^#define AD_ABI_VERSION \([0-9]*\)$/\1/p' capi/include/anchordist.h)
[ -n "$version" ] && [ -n "$abi" ] || { echo "install.sh: no version or ABI found" >&2; exit 1; }
major=${version%%.*}

if [ "$build" = 1 ]; then
  cargo build --profile "$profile" -p anchordist-capi
fi
case "$profile" in dev) dir=debug ;; *) dir=$profile ;; esac
built="${CARGO_TARGET_DIR:-target}/$dir"
for f in libanchordist_c.so libanchordist_c.a; do
  [ -f "$built/$f" ] || { echo "install.sh: $built/$f is missing (build it, or drop --no-build)" >&2; exit 1; }
done

mkdir -p "$prefix/include" "$prefix/lib/pkgconfig" "$prefix/lib/cmake/anchordist"
install -m 644 capi/include/anchordist.h "$prefix/include/anchordist.h"
install -m 644 "$built/libanchordist_c.a" "$prefix/lib/libanchordist_c.a"
install -m 755 "$built/libanchordist_c.so" "$prefix/lib/libanchordist_c.so.$version"
ln -sfn "libanchordist_c.so.$version" "$prefix/lib/libanchordist_c.so.$abi"
ln -sfn "libanchordist_c.so.$abi" "$prefix/lib/libanchordist_c.so"
fill() {
  sed -e "s|@VERSION@|$version|g" -e "s|@ABI@|$abi|g" -e "s|@MAJOR@|$major|g" \
      -e "s|@STATIC_LIBS@|-lpthread -ldl -lm|g" "$1" > "$2"
  chmod 644 "$2"
}
fill capi/packaging/anchordist.pc.in "$prefix/lib/pkgconfig/anchordist.pc"
fill capi/packaging/anchordistConfig.cmake.in "$prefix/lib/cmake/anchordist/anchordistConfig.cmake"
fill capi/packaging/anchordistConfigVersion.cmake.in \
  "$prefix/lib/cmake/anchordist/anchordistConfigVersion.cmake"
echo "installed anchordist $version (ABI $abi) into $prefix"
