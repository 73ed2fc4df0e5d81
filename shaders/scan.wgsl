// Exclusive prefix sum of u32 values, in place, in blocks of BLOCK = 1024 values: `scan_blocks`
// scans each block and writes its total to `sums`; the caller scans `sums` the same way
// (recursively) and `add_block_offsets` adds each block's offset back. Additions saturate at
// 0xffffffff (associative for non-negative values), so an overflowing total reads as the
// maximum instead of wrapping to a small, wrong size.

struct ScanParams {
    // Number of values in `data`.
    n: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> params: ScanParams;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

const WG: u32 = 256u;
const PER_THREAD: u32 = 4u;
const BLOCK: u32 = 1024u;

var<workgroup> partial: array<u32, 256>;

fn add_sat(a: u32, b: u32) -> u32 {
    let s = a + b;
    return select(s, 0xffffffffu, s < a);
}

@compute @workgroup_size(256)
fn scan_blocks(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let block = wid.x + wid.y * nwg.x;
    let blocks = (params.n + BLOCK - 1u) / BLOCK;
    // Workgroups past the end (the 2D spread rounds up) have nothing to do; uniform per group.
    if block >= blocks {
        return;
    }
    let base = block * BLOCK + lid * PER_THREAD;
    var before: array<u32, 4>;
    var total = 0u;
    for (var k = 0u; k < PER_THREAD; k++) {
        let i = base + k;
        var x = 0u;
        if i < params.n {
            x = data[i];
        }
        before[k] = total;
        total = add_sat(total, x);
    }
    partial[lid] = total;
    workgroupBarrier();
    // Inclusive scan of the per-thread totals (Hillis-Steele: log2(256) steps).
    for (var offset = 1u; offset < WG; offset <<= 1u) {
        var add = 0u;
        if lid >= offset {
            add = partial[lid - offset];
        }
        workgroupBarrier();
        partial[lid] = add_sat(partial[lid], add);
        workgroupBarrier();
    }
    var exclusive = 0u;
    if lid > 0u {
        exclusive = partial[lid - 1u];
    }
    for (var k = 0u; k < PER_THREAD; k++) {
        let i = base + k;
        if i < params.n {
            data[i] = add_sat(exclusive, before[k]);
        }
    }
    if lid == WG - 1u {
        sums[block] = partial[WG - 1u];
    }
}

@compute @workgroup_size(256)
fn add_block_offsets(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i < params.n {
        data[i] = add_sat(data[i], sums[i / BLOCK]);
    }
}
