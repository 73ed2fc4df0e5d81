#!/usr/bin/env bash
# Installs what the tests need beyond Rust: a Vulkan driver for the GPU rasteriser's tests
# (Mesa's software one when no Vulkan driver is present; apt, as root or with sudo) and
# onnxruntime's shared library from PyPI into target/onnxruntime/ (where iceg looks when
# ORT_DYLIB_PATH is unset). Idempotent; prints only the library's path on stdout.
# Needs python3 with pip (Debian: apt-get install python3-pip).
set -euo pipefail
cd "$(dirname "$0")/.."

if ! compgen -G "/usr/share/vulkan/icd.d/*.json" >/dev/null && ! compgen -G "/etc/vulkan/icd.d/*.json" >/dev/null; then
    as_root=""
    [ "$(id -u)" = 0 ] || as_root=sudo
    echo "test-deps.sh: installing Mesa's software Vulkan (mesa-vulkan-drivers libvulkan1)" >&2
    { $as_root apt-get update -q && $as_root apt-get install -y -q mesa-vulkan-drivers libvulkan1; } >&2 ||
        { echo "test-deps.sh could not install mesa-vulkan-drivers libvulkan1 (the GPU tests need a Vulkan driver)" >&2; exit 1; }
fi

version=1.32.0
dir=target/onnxruntime
lib="$dir/onnxruntime/capi/libonnxruntime.so.$version"
if [ ! -f "$lib" ]; then
    python3 -m pip --version >/dev/null 2>&1 ||
        { echo "test-deps.sh needs python3 with pip (Debian: sudo apt-get install python3-pip)" >&2; exit 1; }
    python3 -m pip install --quiet --disable-pip-version-check --no-deps --target "$dir" \
        "onnxruntime==$version" ||
        python3 -m pip install --quiet --disable-pip-version-check --no-deps --break-system-packages \
            --target "$dir" "onnxruntime==$version"
fi
test -f "$lib" || { echo "onnxruntime $version installed but $lib is missing" >&2; exit 1; }
echo "$PWD/$lib"
