// One pass of a stable LSD radix sort of (u32 key, u32 value) pairs on the 8-bit digit at
// `shift`. Each workgroup owns a block of BLOCK = 2048 consecutive pairs:
// - `histogram` counts the block's digits into `hist[digit * blocks + block]` (digit-major,
//   so an exclusive scan of `hist` gives every (digit, block) its first output position);
// - `scatter` writes each pair to its digit's position plus its rank among equal digits
//   earlier in the block. The rank comes from per-digit bit masks of the 256 threads of a
//   round (atomicOr, then popcounts), so it is exact and the same on every run: integer
//   work only, no order-dependent atomics.

struct SortParams {
    n: u32,
    shift: u32,
    blocks: u32,
    _p0: u32,
}

@group(0) @binding(0) var<uniform> params: SortParams;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read_write> hist: array<u32>;
@group(0) @binding(3) var<storage, read> values_in: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> values_out: array<u32>;

const WG: u32 = 256u;
const ROUNDS: u32 = 8u;
const BLOCK: u32 = 2048u;
const RADIX: u32 = 256u;
// 256 threads = 8 words of 32 bits per digit.
const WORDS: u32 = 8u;

var<workgroup> counts: array<atomic<u32>, 256>;
var<workgroup> masks: array<atomic<u32>, 2048>;
var<workgroup> running: array<u32, 256>;

fn digit_of(key: u32) -> u32 {
    return (key >> params.shift) & (RADIX - 1u);
}

@compute @workgroup_size(256)
fn histogram(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let block = wid.x + wid.y * nwg.x;
    if block >= params.blocks {
        return;
    }
    atomicStore(&counts[lid], 0u);
    workgroupBarrier();
    for (var r = 0u; r < ROUNDS; r++) {
        let i = block * BLOCK + r * WG + lid;
        if i < params.n {
            atomicAdd(&counts[digit_of(keys_in[i])], 1u);
        }
    }
    workgroupBarrier();
    hist[lid * params.blocks + block] = atomicLoad(&counts[lid]);
}

@compute @workgroup_size(256)
fn scatter(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let block = wid.x + wid.y * nwg.x;
    if block >= params.blocks {
        return;
    }
    // Thread lid keeps digit lid's next output position.
    running[lid] = hist[lid * params.blocks + block];
    let word = lid / 32u;
    let below = (1u << (lid % 32u)) - 1u;
    for (var r = 0u; r < ROUNDS; r++) {
        for (var w = 0u; w < WORDS; w++) {
            atomicStore(&masks[lid * WORDS + w], 0u);
        }
        workgroupBarrier();
        let i = block * BLOCK + r * WG + lid;
        let valid = i < params.n;
        var key = 0u;
        var digit = 0u;
        if valid {
            key = keys_in[i];
            digit = digit_of(key);
            atomicOr(&masks[digit * WORDS + word], 1u << (lid % 32u));
        }
        workgroupBarrier();
        if valid {
            var rank = countOneBits(atomicLoad(&masks[digit * WORDS + word]) & below);
            for (var w = 0u; w < word; w++) {
                rank += countOneBits(atomicLoad(&masks[digit * WORDS + w]));
            }
            let dst = running[digit] + rank;
            keys_out[dst] = key;
            values_out[dst] = values_in[i];
        }
        workgroupBarrier();
        var in_round = 0u;
        for (var w = 0u; w < WORDS; w++) {
            in_round += countOneBits(atomicLoad(&masks[lid * WORDS + w]));
        }
        running[lid] += in_round;
        workgroupBarrier();
    }
}
