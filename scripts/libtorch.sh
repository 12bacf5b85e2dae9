#!/usr/bin/env bash
# Installs the CPU part of libtorch 2.13.0 (what `tch` 0.26 links) from PyPI into a cache
# outside the clone and prints the directory to use as LIBTORCH.
#
# The PyPI wheel of torch is a CUDA build; only libtorch_cpu, libc10, libtorch, libgomp and
# the two small CUDA runtime/CUPTI libraries libtorch_cpu needs at load time are unpacked.
# libtorch_cuda.so is left out on purpose: torch-sys links it whenever it is in LIBTORCH/lib.
# With a full torch install and a GPU, set LIBTORCH_USE_PYTORCH=1 instead.
#
#   eval "$(bash scripts/libtorch.sh --env)"   # exports LIBTORCH and LD_LIBRARY_PATH
set -euo pipefail

TORCH_VERSION=2.13.0
CACHE="${SEMLINK_CACHE:-$HOME/.cache/semlink}"
WHEELS="$CACHE/torch-wheels"
DEST="$CACHE/libtorch-$TORCH_VERSION"

if [[ ! -f "$DEST/.complete" ]]; then
    mkdir -p "$WHEELS"
    if ! ls "$WHEELS"/torch-"$TORCH_VERSION"-*.whl >/dev/null 2>&1; then
        echo "downloading torch==$TORCH_VERSION (~540 MB, once) into $WHEELS" >&2
        python3 -m pip download --quiet --no-deps -d "$WHEELS" \
            "torch==$TORCH_VERSION" nvidia-cuda-runtime nvidia-cuda-cupti >&2
    fi
    tmp="$(mktemp -d "$CACHE/libtorch-unpack.XXXXXX")"
    trap 'rm -rf "$tmp"' EXIT
    torch_whl="$(ls "$WHEELS"/torch-"$TORCH_VERSION"-*.whl | head -n1)"
    unzip -q "$torch_whl" 'torch/include/*' 'torch/lib/libc10.so' 'torch/lib/libtorch.so' \
        'torch/lib/libtorch_cpu.so' 'torch/lib/libgomp.so.1' -d "$tmp" >&2
    unzip -q -o "$(ls "$WHEELS"/nvidia_cuda_runtime-*.whl | head -n1)" '*/lib/libcudart.so.*' -d "$tmp/nv" >&2
    unzip -q -o "$(ls "$WHEELS"/nvidia_cuda_cupti-*.whl | head -n1)" '*/lib/libcupti.so.*' -d "$tmp/nv" >&2
    mkdir -p "$tmp/torch/lib"
    find "$tmp/nv" -name 'lib*.so.*' -exec mv {} "$tmp/torch/lib/" \;
    echo "$TORCH_VERSION" > "$tmp/torch/build-version"
    touch "$tmp/torch/.complete"
    rm -rf "$DEST"
    mv "$tmp/torch" "$DEST"
    echo "libtorch $TORCH_VERSION (CPU) installed in $DEST" >&2
fi

if [[ "${1:-}" == "--env" ]]; then
    echo "export LIBTORCH='$DEST'"
    echo "export LD_LIBRARY_PATH='$DEST/lib'\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
else
    echo "$DEST"
fi
