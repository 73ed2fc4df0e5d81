// Deterministic f32 sums (nodes/src/raster/gpu/reduce.rs). `partial`: workgroup b adds
// the fixed block src[b * BLOCK .. (b + 1) * BLOCK) (each lane a fixed stride, then a
// fixed tree) into dst[b]. `finish`: one workgroup adds the cfg.count partials the same
// way into dst[cfg.slot]. No atomics, so the same inputs give the same bits every run.

struct Reduce {
    // Elements to add (partial) or partials to add (finish).
    count: u32,
    // Where `finish` writes its sum.
    slot: u32,
    _pad0: u32,
    _pad1: u32,
}

const LANES: u32 = 256u;
const PER_LANE: u32 = 8u;
const BLOCK: u32 = 2048u; // LANES * PER_LANE

@group(0) @binding(0) var<uniform> cfg: Reduce;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

var<workgroup> lanes: array<f32, LANES>;

// Adds the lanes pairwise (lane i gets i + half, halving each round); lane 0 ends with the sum.
fn tree(lane: u32) {
    for (var half = LANES / 2u; half > 0u; half = half / 2u) {
        if lane < half {
            lanes[lane] = lanes[lane] + lanes[lane + half];
        }
        workgroupBarrier();
    }
}

@compute @workgroup_size(256)
fn partial(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>,
           @builtin(num_workgroups) nwg: vec3<u32>) {
    let block = wid.x + wid.y * nwg.x;
    let base = block * BLOCK;
    var s = 0.0;
    for (var j = 0u; j < PER_LANE; j = j + 1u) {
        let i = base + j * LANES + lid.x;
        if i < cfg.count {
            s = s + src[i];
        }
    }
    lanes[lid.x] = s;
    workgroupBarrier();
    tree(lid.x);
    // Workgroups past the last block (2D dispatch rounding) write nothing.
    if lid.x == 0u && base < cfg.count {
        dst[block] = lanes[0];
    }
}

@compute @workgroup_size(256)
fn finish(@builtin(local_invocation_id) lid: vec3<u32>) {
    var s = 0.0;
    for (var i = lid.x; i < cfg.count; i = i + LANES) {
        s = s + src[i];
    }
    lanes[lid.x] = s;
    workgroupBarrier();
    tree(lid.x);
    if lid.x == 0u {
        dst[cfg.slot] = lanes[0];
    }
}
