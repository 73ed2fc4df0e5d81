#!/usr/bin/env bash
# The GPU checks of issue 11 on a machine with a real GPU, as one script under 10 minutes.
# The device machine has no network, so build on the host and carry the binaries:
#
#   cargo build --release -j 2 --example bench_gpu_raster && cargo build --release -j 2
#   mkdir -p shared && cp -r ../shared/data/lego shared/lego     # 11 MB of views, untracked
#   (device) bash examples/gpu_device_check.sh                    # carry: target/release/iceg,
#                                                                 # target/release/examples/bench_gpu_raster, shared/lego
#
# Writes $OUT (default out/device): the adapter, the raster benchmark (1M Gaussians at 1080p
# and the 800x800 rows, CPU beside GPU), lego trained 7000 steps on each backend (seconds,
# held-out PSNR), and the colour demo end to end on each backend.
# Smoke test anywhere (software adapter): ITERS=20 DEMO_ITERS=20 ROWS="256x256:1000" bash examples/gpu_device_check.sh
set -euo pipefail
ITERS="${ITERS:-7000}"
DEMO_ITERS="${DEMO_ITERS:-2000}"
ROWS="${ROWS:-1920x1080:1000000 800x800:100000 800x800:10000}"
OUT="${OUT:-out/device}"
LEGO="${LEGO:-shared/lego}"
mkdir -p "$OUT"
iceg=target/release/iceg
bench=target/release/examples/bench_gpu_raster
(nvidia-smi || true) > "$OUT/adapter.txt" 2>&1

echo "== raster: forward, forward+backward"
only=()
for r in $ROWS; do only+=(--only "$r"); done
"$bench" --reps 5 "${only[@]}" | tee "$OUT/bench.md"

echo "== lego, $ITERS steps, downscale 4"
for backend in gpu cpu; do
    # The CPU run is the baseline on the same machine; it is skipped when time is short.
    if [ "$backend" = cpu ] && [ "${SKIP_CPU_LEGO:-0}" = 1 ]; then continue; fi
    start=$(date +%s.%N)
    "$iceg" train "$LEGO" --out "$OUT/lego_$backend.ply" --iters "$ITERS" --downscale 4 --backend "$backend" --json \
        > "$OUT/lego_$backend.json"
    echo "$backend: $(echo "$(date +%s.%N) - $start" | bc) s wall; $(tail -c 400 "$OUT/lego_$backend.json")"
done

echo "== colour demo end to end"
for backend in gpu cpu; do
    rm -rf "$OUT/cache_$backend"
    start=$(date +%s.%N)
    "$iceg" run graphs/demo.ron --cache "$OUT/cache_$backend" --set backend="$backend" --set iters="$DEMO_ITERS" --json > "$OUT/demo_$backend.json"
    echo "$backend: $(echo "$(date +%s.%N) - $start" | bc) s wall"
done
