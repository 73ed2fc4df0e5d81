#!/usr/bin/env bash
# Installs what the tests need beyond Rust: onnxruntime's shared library from PyPI into
# target/onnxruntime/ (where iceg looks when ORT_DYLIB_PATH is unset). Idempotent; prints the
# library's path. Needs python3 with pip (Debian: apt-get install python3-pip).
set -euo pipefail
cd "$(dirname "$0")/.."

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
