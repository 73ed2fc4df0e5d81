// Per-tile backward of compositing (raster::composite::backward_tile_scalar): one workgroup
// per 16x16 tile, 64 invocations of 4 pixels each (rows y, y + 4, y + 8, y + 12). Each pixel
// walks its tile list back to front from `last`, recovering T_i = T_{i+1} / (1 - alpha_i)
// from the final transmittance. Entries go in batches of BATCH: each invocation sums its 4
// pixels' terms per entry, then invocation u sums value u of the batch over the 64
// invocations in index order (no float atomics: the same bits every run) into the
// (tile, Gaussian) pair's record: d mean2d (2), d conic (3), d opacity, d colour (3), then
// d features (channels). Batching keeps barriers (slow on every GPU, very slow on CPU
// drivers) to two per batch.

struct Opts {
    // 1 when an alpha-output gradient is bound.
    has_alpha: u32,
    // Feature channels with a gradient (0 = none); the record stride is 9 + channels.
    channels: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<uniform> opts: Opts;
@group(0) @binding(2) var<storage, read> splats: array<Splat>;
@group(0) @binding(3) var<storage, read> tile_offsets: array<u32>;
@group(0) @binding(4) var<storage, read> tile_ids: array<u32>;
@group(0) @binding(5) var<storage, read> final_trans: array<f32>;
@group(0) @binding(6) var<storage, read> last: array<u32>;
@group(0) @binding(7) var<storage, read> d_color: array<f32>;
@group(0) @binding(8) var<storage, read> d_alpha: array<f32>;
// Per-Gaussian features (N * channels) and their output gradients (h * w * channels).
@group(0) @binding(9) var<storage, read> features: array<f32>;
@group(0) @binding(10) var<storage, read> d_features: array<f32>;
// Per-pixel feature sums behind the current entry (h * w * channels, starts at zero).
@group(0) @binding(11) var<storage, read_write> feature_behind: array<f32>;
@group(0) @binding(12) var<storage, read_write> pair_grads: array<f32>;

const LANES: u32 = 64u;
const PER_LANE: u32 = 4u;
const FIXED: u32 = 9u;
// BATCH * FIXED values of 64 lanes fit WebGPU's minimum 16 KiB of workgroup memory, and
// each of the 63 values has its own summing lane.
const BATCH: u32 = 7u;
const VALUES: u32 = 63u; // BATCH * FIXED

// Lane k's value u at k * VALUES + u: both the writes (stride 63) and the summing reads
// (consecutive) avoid bank conflicts.
var<workgroup> sums: array<f32, 4032>; // LANES * VALUES
var<workgroup> max_last_atomic: atomic<u32>;
var<workgroup> shared_word: u32;

// raster::fastmath::exp_f32 step by step, so alphas match the CPU's closely. n comes from
// round() (ties to even, as the CPU's add-and-subtract 1.5 * 2^23): drivers may fold that
// trick's (a + b) - b to a.
fn exp_fast(x_in: f32) -> f32 {
    let x = clamp(x_in, -87.0, 88.0);
    let n = round(x * 1.442695041);
    let r = (x - n * 0.69314575) - n * 1.4286068e-6;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let scale = bitcast<f32>(u32(i32(n) + 127) << 23u);
    return p * scale;
}

// Lane `lane` sums value `lane` of the batch over all lanes, in lane order, into the record
// of pair `first_pair + b` at offset `offset + v` (value lane = b * per_entry + v).
// Called in uniform control flow with the same arguments everywhere.
fn sum_lanes(lane: u32, entries: u32, per_entry: u32, first_pair: u32, stride: u32, offset: u32) {
    workgroupBarrier();
    if lane < entries * per_entry {
        var total = 0.0;
        for (var k = 0u; k < LANES; k++) {
            total += sums[k * VALUES + lane];
        }
        let b = lane / per_entry;
        let v = lane % per_entry;
        pair_grads[(first_pair + b) * stride + offset + v] = total;
    }
    workgroupBarrier();
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let tile = wg.y * view.tiles_x + wg.x;
    let ch = opts.channels;
    let stride = FIXED + ch;
    let tile_x0 = i32(wg.x * TILE_SIZE);
    let tile_y0 = i32(wg.y * TILE_SIZE);
    let tile_x1 = min(tile_x0 + i32(TILE_SIZE), i32(view.width)) - 1;
    let tile_y1 = min(tile_y0 + i32(TILE_SIZE), i32(view.height)) - 1;
    let background = vec3<f32>(view.bg_r, view.bg_g, view.bg_b);

    // Per pixel of this lane; pixels outside the image: transmittance 1, nothing walked.
    var px: array<u32, 4>;
    var py: array<u32, 4>;
    var pix: array<u32, 4>;
    var inside: array<bool, 4>;
    var trans = array<f32, 4>(1.0, 1.0, 1.0, 1.0);
    var t_final = array<f32, 4>(1.0, 1.0, 1.0, 1.0);
    var my_last = array<u32, 4>();
    var v_color = array<vec3<f32>, 4>();
    var v_out_alpha = array<f32, 4>();
    var behind = array<vec3<f32>, 4>();
    var lane_max = 0u;
    for (var m = 0u; m < PER_LANE; m++) {
        px[m] = wg.x * TILE_SIZE + lane % TILE_SIZE;
        py[m] = wg.y * TILE_SIZE + lane / TILE_SIZE + 4u * m;
        inside[m] = px[m] < view.width && py[m] < view.height;
        pix[m] = py[m] * view.width + px[m];
        if inside[m] {
            let q = pix[m];
            trans[m] = final_trans[q];
            t_final[m] = trans[m];
            my_last[m] = last[q];
            v_color[m] = vec3<f32>(d_color[q * 3u], d_color[q * 3u + 1u], d_color[q * 3u + 2u]);
            if opts.has_alpha != 0u {
                v_out_alpha[m] = d_alpha[q];
            }
            lane_max = max(lane_max, my_last[m]);
        }
    }

    if lane == 0u {
        atomicStore(&max_last_atomic, 0u);
    }
    workgroupBarrier();
    atomicMax(&max_last_atomic, lane_max);
    workgroupBarrier();
    if lane == 0u {
        shared_word = atomicLoad(&max_last_atomic);
    }
    let max_last = workgroupUniformLoad(&shared_word);
    let start = tile_offsets[tile];

    // Blend weights of this batch per (entry, pixel), for the feature records.
    var weights: array<f32, 28>; // BATCH * PER_LANE
    var hi = max_last;
    while hi > 0u {
        let lo = hi - min(hi, BATCH);
        let entries = hi - lo;
        for (var k = 0u; k < entries; k++) {
            let slot = hi - 1u - k;
            let b = slot - lo;
            let id = tile_ids[start + slot];
            let s = splats[id];
            var rec = array<f32, 9>();
            // The splat's pixel box clipped to the tile (the same for every invocation).
            let bx0 = max(s.box_x0, tile_x0);
            let bx1 = min(s.box_x1, tile_x1);
            let by0 = max(s.box_y0, tile_y0);
            let by1 = min(s.box_y1, tile_y1);
            for (var m = 0u; m < PER_LANE; m++) {
                weights[b * PER_LANE + m] = 0.0;
                let x = i32(px[m]);
                let y = i32(py[m]);
                if !inside[m] || x < bx0 || x > bx1 || y < by0 || y > by1 || slot >= my_last[m] {
                    continue;
                }
                let dx = s.mean_x - (f32(px[m]) + 0.5);
                let dy = s.mean_y - (f32(py[m]) + 0.5);
                let power = -(0.5 * (s.conic_a * dx * dx + s.conic_c * dy * dy)) - s.conic_b * dx * dy;
                let raw = s.opacity * exp_fast(max(power, -80.0));
                let alpha = min(raw, ALPHA_CAP);
                if power > 0.0 || alpha < ALPHA_MIN {
                    continue;
                }
                let one_minus = 1.0 - alpha;
                let t_before = trans[m] / one_minus;
                let w = alpha * t_before;
                weights[b * PER_LANE + m] = w;
                let c = vec3<f32>(s.color_r, s.color_g, s.color_b);
                let vc = v_color[m];
                var v_alpha = 0.0;
                for (var i = 0u; i < 3u; i++) {
                    rec[6u + i] += w * vc[i];
                    let bh = behind[m][i] + t_final[m] * background[i];
                    v_alpha = v_alpha + vc[i] * (c[i] * t_before - bh / one_minus);
                }
                behind[m] += w * c;
                if opts.has_alpha != 0u {
                    v_alpha = v_alpha + v_out_alpha[m] * t_final[m] / one_minus;
                }
                for (var f = 0u; f < ch; f++) {
                    let q = pix[m] * ch + f;
                    let v = d_features[q];
                    let feat = features[id * ch + f];
                    v_alpha = v_alpha + v * (feat * t_before - feature_behind[q] / one_minus);
                    feature_behind[q] = feature_behind[q] + w * feat;
                }
                trans[m] = t_before;
                if raw < ALPHA_CAP {
                    rec[5] += v_alpha * (raw / s.opacity);
                    let v_power = v_alpha * alpha;
                    rec[0] -= v_power * (s.conic_a * dx + s.conic_b * dy);
                    rec[1] -= v_power * (s.conic_b * dx + s.conic_c * dy);
                    rec[2] -= v_power * 0.5 * dx * dx;
                    rec[3] -= v_power * dx * dy;
                    rec[4] -= v_power * 0.5 * dy * dy;
                }
            }
            for (var v = 0u; v < FIXED; v++) {
                sums[lane * VALUES + b * FIXED + v] = rec[v];
            }
        }
        sum_lanes(lane, entries, FIXED, start + lo, stride, 0u);
        // Feature records, FIXED channels of every entry per round.
        for (var f0 = 0u; f0 < ch; f0 += FIXED) {
            let n = min(FIXED, ch - f0);
            for (var b = 0u; b < entries; b++) {
                for (var v = 0u; v < n; v++) {
                    var term = 0.0;
                    for (var m = 0u; m < PER_LANE; m++) {
                        let w = weights[b * PER_LANE + m];
                        if w != 0.0 {
                            term += w * d_features[pix[m] * ch + f0 + v];
                        }
                    }
                    sums[lane * VALUES + b * n + v] = term;
                }
            }
            sum_lanes(lane, entries, n, start + lo, stride, FIXED + f0);
        }
        hi = lo;
    }
}
