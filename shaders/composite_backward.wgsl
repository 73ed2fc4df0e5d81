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
// Blend weight per (pixel, entry of the batch), h * w * BATCH, only when features have a
// gradient (their records are summed after the batch's fixed ones).
@group(0) @binding(13) var<storage, read_write> batch_weights: array<f32>;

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

// One pixel's saved state and running sums (four per lane, each its own variable: drivers
// keep those in registers, where an array indexed in a loop may go to memory).
struct Pixel {
    x: u32,
    y: u32,
    index: u32,
    inside: bool,
    trans: f32,
    t_final: f32,
    last: u32,
    v_color: vec3<f32>,
    v_alpha: f32,
    behind: vec3<f32>,
}

// One entry's terms summed over a lane's pixels.
struct Rec {
    mean: vec2<f32>,
    conic: vec3<f32>,
    opacity: f32,
    color: vec3<f32>,
}

fn load_pixel(x: u32, y: u32) -> Pixel {
    var p = Pixel(x, y, y * view.width + x, x < view.width && y < view.height, 1.0, 1.0, 0u,
        vec3<f32>(0.0), 0.0, vec3<f32>(0.0));
    if p.inside {
        let q = p.index;
        p.trans = final_trans[q];
        p.t_final = p.trans;
        p.last = last[q];
        p.v_color = vec3<f32>(d_color[q * 3u], d_color[q * 3u + 1u], d_color[q * 3u + 2u]);
        if opts.has_alpha != 0u {
            p.v_alpha = d_alpha[q];
        }
    }
    return p;
}

// Pixel p's step back over entry `slot` (splat s, scene index id, pixel box clipped to the
// tile): adds its terms to rec, updates p's running state, returns its blend weight.
fn step(p: ptr<function, Pixel>, rec: ptr<function, Rec>, s: Splat, id: u32, slot: u32, bx: vec4<i32>) -> f32 {
    let x = i32((*p).x);
    let y = i32((*p).y);
    if !(*p).inside || x < bx.x || x > bx.y || y < bx.z || y > bx.w || slot >= (*p).last {
        return 0.0;
    }
    let dx = s.mean_x - (f32((*p).x) + 0.5);
    let dy = s.mean_y - (f32((*p).y) + 0.5);
    let power = -(0.5 * (s.conic_a * dx * dx + s.conic_c * dy * dy)) - s.conic_b * dx * dy;
    let raw = s.opacity * exp_fast(max(power, -80.0));
    let alpha = min(raw, ALPHA_CAP);
    if power > 0.0 || alpha < ALPHA_MIN {
        return 0.0;
    }
    let one_minus = 1.0 - alpha;
    let t_before = (*p).trans / one_minus;
    let t_final = (*p).t_final;
    let w = alpha * t_before;
    let c = vec3<f32>(s.color_r, s.color_g, s.color_b);
    let vc = (*p).v_color;
    (*rec).color += w * vc;
    let bh = (*p).behind + t_final * vec3<f32>(view.bg_r, view.bg_g, view.bg_b);
    let terms = vc * (c * t_before - bh / one_minus);
    var v_alpha = terms.x + terms.y + terms.z;
    (*p).behind += w * c;
    if opts.has_alpha != 0u {
        v_alpha = v_alpha + (*p).v_alpha * t_final / one_minus;
    }
    let ch = opts.channels;
    for (var f = 0u; f < ch; f++) {
        let q = (*p).index * ch + f;
        let v = d_features[q];
        let feat = features[id * ch + f];
        v_alpha = v_alpha + v * (feat * t_before - feature_behind[q] / one_minus);
        feature_behind[q] = feature_behind[q] + w * feat;
    }
    (*p).trans = t_before;
    if raw < ALPHA_CAP {
        (*rec).opacity += v_alpha * (raw / s.opacity);
        let v_power = v_alpha * alpha;
        (*rec).mean -= v_power * vec2<f32>(s.conic_a * dx + s.conic_b * dy, s.conic_b * dx + s.conic_c * dy);
        (*rec).conic -= v_power * vec3<f32>(0.5 * dx * dx, dx * dy, 0.5 * dy * dy);
    }
    return w;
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

    let x = wg.x * TILE_SIZE + lane % TILE_SIZE;
    let y = wg.y * TILE_SIZE + lane / TILE_SIZE;
    var p0 = load_pixel(x, y);
    var p1 = load_pixel(x, y + 4u);
    var p2 = load_pixel(x, y + 8u);
    var p3 = load_pixel(x, y + 12u);

    if lane == 0u {
        atomicStore(&max_last_atomic, 0u);
    }
    workgroupBarrier();
    atomicMax(&max_last_atomic, max(max(p0.last, p1.last), max(p2.last, p3.last)));
    workgroupBarrier();
    if lane == 0u {
        shared_word = atomicLoad(&max_last_atomic);
    }
    let max_last = workgroupUniformLoad(&shared_word);
    let start = tile_offsets[tile];

    var hi = max_last;
    while hi > 0u {
        let lo = hi - min(hi, BATCH);
        let entries = hi - lo;
        for (var k = 0u; k < entries; k++) {
            let slot = hi - 1u - k;
            let b = slot - lo;
            let id = tile_ids[start + slot];
            let s = splats[id];
            let bx = vec4<i32>(max(s.box_x0, tile_x0), min(s.box_x1, tile_x1), max(s.box_y0, tile_y0),
                min(s.box_y1, tile_y1));
            var rec = Rec();
            var w0 = 0.0;
            var w1 = 0.0;
            var w2 = 0.0;
            var w3 = 0.0;
            // Binning keeps only tiles the box (alpha >= 1/255) reaches; a guard all the same.
            if bx.x <= bx.y && bx.z <= bx.w {
                w0 = step(&p0, &rec, s, id, slot, bx);
                w1 = step(&p1, &rec, s, id, slot, bx);
                w2 = step(&p2, &rec, s, id, slot, bx);
                w3 = step(&p3, &rec, s, id, slot, bx);
            }
            let at = lane * VALUES + b * FIXED;
            sums[at] = rec.mean.x;
            sums[at + 1u] = rec.mean.y;
            sums[at + 2u] = rec.conic.x;
            sums[at + 3u] = rec.conic.y;
            sums[at + 4u] = rec.conic.z;
            sums[at + 5u] = rec.opacity;
            sums[at + 6u] = rec.color.x;
            sums[at + 7u] = rec.color.y;
            sums[at + 8u] = rec.color.z;
            // Only pixels in the image: the index of one outside aliases another tile's pixel.
            if ch > 0u {
                store_weight(p0, b, w0);
                store_weight(p1, b, w1);
                store_weight(p2, b, w2);
                store_weight(p3, b, w3);
            }
        }
        sum_lanes(lane, entries, FIXED, start + lo, stride, 0u);
        // Feature records, FIXED channels of every entry per round.
        for (var f0 = 0u; f0 < ch; f0 += FIXED) {
            let n = min(FIXED, ch - f0);
            for (var b = 0u; b < entries; b++) {
                for (var v = 0u; v < n; v++) {
                    let f = f0 + v;
                    var term = 0.0;
                    term += feature_term(p0, b, f);
                    term += feature_term(p1, b, f);
                    term += feature_term(p2, b, f);
                    term += feature_term(p3, b, f);
                    sums[lane * VALUES + b * n + v] = term;
                }
            }
            sum_lanes(lane, entries, n, start + lo, stride, FIXED + f0);
        }
        hi = lo;
    }
}

fn store_weight(p: Pixel, b: u32, w: f32) {
    if p.inside {
        batch_weights[p.index * BATCH + b] = w;
    }
}

// Pixel p's term of feature channel f for entry b of the batch: w * dL/d(feature).
fn feature_term(p: Pixel, b: u32, f: u32) -> f32 {
    if !p.inside {
        return 0.0;
    }
    let w = batch_weights[p.index * BATCH + b];
    if w == 0.0 {
        return 0.0;
    }
    return w * d_features[p.index * opts.channels + f];
}
