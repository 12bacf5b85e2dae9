#!/usr/bin/env bash
# Builds the edge agent for the robot (Jetson TX2 class, aarch64).
#
#   cross/build-edge.sh            static aarch64-unknown-linux-musl binary, V4L2 included:
#                                  target/aarch64-unknown-linux-musl/release/semlink-edge
#   cross/build-edge.sh --openni2  glibc (dynamic) aarch64-unknown-linux-gnu binary with
#                                  V4L2 + OpenNI2: OpenNI2 is a glibc C++ library that
#                                  dlopen()s its drivers, so it cannot be linked statically.
#                                  Linked by cargo-zigbuild against glibc 2.27 symbols, so
#                                  it runs on JetPack 4 / Ubuntu 18.04 (the TX2's) and later.
#                                  target/aarch64-unknown-linux-gnu/release/semlink-edge
#   --quick (with either)          the test suite's build: same code, target, features and
#                                  static linking, but opt-level 1, thin local LTO and
#                                  parallel codegen instead of opt-level 3 and fat LTO in
#                                  one codegen unit: it is run under qemu on 5 frames, so
#                                  only its compile time counts (fat LTO costs ~4 min a
#                                  build on 2 cores, opt-level 3 more). Ship the build
#                                  without --quick.
#
# Installs what it needs first (Debian's cross gcc, qemu-user-static, the rustup
# target; for --openni2 the arm64 libopenni2-dev). The linker setup is in
# .cargo/config.toml. Cargo builds in $CARGO_TARGET_DIR (scripts/env.sh) and the
# binary is copied to the repo's target/ path above.
set -euo pipefail
cd "$(dirname "$0")/.."

variant=static
quick=no
for arg in "$@"; do
  case "$arg" in
    --openni2) variant=openni2 ;;
    --quick) quick=yes ;;
    -h|--help) sed -n '2,23p' "$0"; exit 0 ;;
    *) echo "usage: $0 [--openni2] [--quick]" >&2; exit 2 ;;
  esac
done

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

need_pkgs=()
command -v aarch64-linux-gnu-gcc >/dev/null || need_pkgs+=(gcc-aarch64-linux-gnu g++-aarch64-linux-gnu)
command -v qemu-aarch64-static >/dev/null || need_pkgs+=(qemu-user-static)
# bindgen (V4L2 headers) needs libclang.
ls /usr/lib/llvm-*/lib/libclang.so* >/dev/null 2>&1 || need_pkgs+=(libclang-dev)
command -v cmake >/dev/null || need_pkgs+=(cmake)
if [ "$variant" = openni2 ]; then
  if ! dpkg --print-foreign-architectures | grep -qx arm64; then
    as_root dpkg --add-architecture arm64
    as_root apt-get update -qq
  fi
  dpkg -s libopenni2-dev:arm64 >/dev/null 2>&1 || need_pkgs+=(libopenni2-dev:arm64)
  # cargo-zigbuild brings zig, whose linker targets an older glibc than Debian's.
  command -v cargo-zigbuild >/dev/null || python3 -m pip install --quiet --disable-pip-version-check cargo-zigbuild
fi
if [ ${#need_pkgs[@]} -gt 0 ]; then
  echo "installing ${need_pkgs[*]}" >&2
  as_root apt-get update -qq || true
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_pkgs[@]}" >/dev/null
fi

if [ "$variant" = static ]; then
  target=aarch64-unknown-linux-musl
  features=v4l2
else
  target=aarch64-unknown-linux-gnu
  features=v4l2,openni2
  export OPENNI2_REDIST=/usr/lib/aarch64-linux-gnu
fi
rustup target list --installed | grep -qx "$target" || rustup target add "$target"

source scripts/env.sh
tgt=${target//-/_}
# cc-rs and cmake (libjpeg-turbo, zstd, ring) use the same cross gcc as the linker.
export "CC_${tgt}=aarch64-linux-gnu-gcc" "CXX_${tgt}=aarch64-linux-gnu-g++" "AR_${tgt}=aarch64-linux-gnu-ar"
# bindgen parses videodev2.h for the target: the arm64 kernel headers come with the cross gcc.
export "BINDGEN_EXTRA_CLANG_ARGS_${tgt}=-I/usr/aarch64-linux-gnu/include"
# A small binary for the robot: one codegen unit, fat LTO, symbols stripped.
export CARGO_PROFILE_RELEASE_STRIP=symbols CARGO_PROFILE_RELEASE_DEBUG=false
if [ "$quick" = yes ]; then
  export CARGO_PROFILE_RELEASE_LTO=false CARGO_PROFILE_RELEASE_CODEGEN_UNITS=16 \
    CARGO_PROFILE_RELEASE_OPT_LEVEL=1
else
  export CARGO_PROFILE_RELEASE_LTO=fat CARGO_PROFILE_RELEASE_CODEGEN_UNITS=1
fi

if [ "$variant" = static ]; then
  cargo build --release --locked --target "$target" -p semlink-edge --features "$features"
else
  cargo zigbuild --release --locked --target "$target.2.27" -p semlink-edge --features "$features"
fi

built="$CARGO_TARGET_DIR/$target/release/semlink-edge"
out="target/$target/release/semlink-edge"
mkdir -p "$(dirname "$out")"
if [ "$(realpath -m "$built")" != "$(realpath -m "$out")" ]; then
  cp -f "$built" "$out"
fi
info=$(file -b "$out")
echo "$out: $(stat -c %s "$out") bytes; $info"
if [ "$variant" = static ] && ! grep -q "statically linked" <<<"$info"; then
  echo "error: $out is not statically linked" >&2
  exit 1
fi
