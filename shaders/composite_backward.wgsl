// Per-tile backward of compositing (raster::composite::backward_tile_scalar): one workgroup
// per 16x16 tile, one invocation per pixel. Each pixel walks its tile list back to front
// from `last`, recovering T_i = T_{i+1} / (1 - alpha_i) from the final transmittance; per
// list entry the pixels' terms are summed by a fixed tree in workgroup memory (no float
// atomics, so the same bits every run) into that (tile, Gaussian) pair's record:
// d mean2d (2), d conic (3), d opacity, d colour (3), then d features (channels).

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

const PIXELS: u32 = 256u;
const FIXED: u32 = 9u;

var<workgroup> sums: array<f32, 2304>; // FIXED * PIXELS, value-major
var<workgroup> max_last_atomic: atomic<u32>;
var<workgroup> hits_atomic: atomic<u32>;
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

// Sums sums[v * PIXELS + 0..PIXELS] for v < count into sums[v * PIXELS] by a fixed tree.
// Called in uniform control flow; every invocation passes the same count.
fn tree_sum(lid: u32, count: u32) {
    workgroupBarrier();
    for (var stride = PIXELS / 2u; stride > 0u; stride = stride / 2u) {
        if lid < stride {
            for (var v = 0u; v < count; v++) {
                sums[v * PIXELS + lid] += sums[v * PIXELS + lid + stride];
            }
        }
        workgroupBarrier();
    }
}

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let tile = wg.y * view.tiles_x + wg.x;
    let px = wg.x * TILE_SIZE + li.x;
    let py = wg.y * TILE_SIZE + li.y;
    let inside = px < view.width && py < view.height;
    let pix = py * view.width + px;
    let ch = opts.channels;
    let stride = FIXED + ch;
    let tile_x0 = i32(wg.x * TILE_SIZE);
    let tile_y0 = i32(wg.y * TILE_SIZE);
    let tile_x1 = min(tile_x0 + i32(TILE_SIZE), i32(view.width)) - 1;
    let tile_y1 = min(tile_y0 + i32(TILE_SIZE), i32(view.height)) - 1;

    // Pixels outside the image: transmittance 1, nothing walked, zero gradients.
    var trans = 1.0;
    var t_final = 1.0;
    var my_last = 0u;
    var v_color = vec3<f32>(0.0);
    var v_out_alpha = 0.0;
    if inside {
        trans = final_trans[pix];
        t_final = trans;
        my_last = last[pix];
        v_color = vec3<f32>(d_color[pix * 3u], d_color[pix * 3u + 1u], d_color[pix * 3u + 2u]);
        if opts.has_alpha != 0u {
            v_out_alpha = d_alpha[pix];
        }
    }
    let background = vec3<f32>(view.bg_r, view.bg_g, view.bg_b);
    var behind = vec3<f32>(0.0);

    if lid == 0u {
        atomicStore(&max_last_atomic, 0u);
        atomicStore(&hits_atomic, 0u);
    }
    workgroupBarrier();
    atomicMax(&max_last_atomic, my_last);
    workgroupBarrier();
    if lid == 0u {
        shared_word = atomicLoad(&max_last_atomic);
    }
    let max_last = workgroupUniformLoad(&shared_word);
    let start = tile_offsets[tile];

    for (var k = 0u; k < max_last; k++) {
        let slot = max_last - 1u - k;
        let id = tile_ids[start + slot];
        let s = splats[id];
        // The splat's pixel box clipped to the tile (the same for every invocation).
        let bx0 = max(s.box_x0, tile_x0);
        let bx1 = min(s.box_x1, tile_x1);
        let by0 = max(s.box_y0, tile_y0);
        let by1 = min(s.box_y1, tile_y1);
        if bx0 > bx1 || by0 > by1 {
            continue;
        }
        let in_box = inside && i32(px) >= bx0 && i32(px) <= bx1 && i32(py) >= by0 && i32(py) <= by1;
        let dx = s.mean_x - (f32(px) + 0.5);
        let dy = s.mean_y - (f32(py) + 0.5);
        let power = -(0.5 * (s.conic_a * dx * dx + s.conic_c * dy * dy)) - s.conic_b * dx * dy;
        let raw = s.opacity * exp_fast(max(power, -80.0));
        let alpha = min(raw, ALPHA_CAP);
        let hit = in_box && power <= 0.0 && alpha >= ALPHA_MIN && slot < my_last;

        var rec = array<f32, 9>();
        var w = 0.0;
        if hit {
            let one_minus = 1.0 - alpha;
            let t_before = trans / one_minus;
            w = alpha * t_before;
            let c = vec3<f32>(s.color_r, s.color_g, s.color_b);
            var v_alpha = 0.0;
            for (var i = 0u; i < 3u; i++) {
                rec[6u + i] = w * v_color[i];
                let b = behind[i] + t_final * background[i];
                v_alpha = v_alpha + v_color[i] * (c[i] * t_before - b / one_minus);
                behind[i] = behind[i] + w * c[i];
            }
            if opts.has_alpha != 0u {
                v_alpha = v_alpha + v_out_alpha * t_final / one_minus;
            }
            for (var f = 0u; f < ch; f++) {
                let q = pix * ch + f;
                let v = d_features[q];
                let feat = features[id * ch + f];
                v_alpha = v_alpha + v * (feat * t_before - feature_behind[q] / one_minus);
                feature_behind[q] = feature_behind[q] + w * feat;
            }
            trans = t_before;
            if raw < ALPHA_CAP {
                rec[5] = v_alpha * (raw / s.opacity);
                let v_power = v_alpha * alpha;
                rec[0] = -(v_power * (s.conic_a * dx + s.conic_b * dy));
                rec[1] = -(v_power * (s.conic_b * dx + s.conic_c * dy));
                rec[2] = -(v_power * 0.5 * dx * dx);
                rec[3] = -(v_power * dx * dy);
                rec[4] = -(v_power * 0.5 * dy * dy);
            }
            atomicAdd(&hits_atomic, 1u);
        }
        workgroupBarrier();
        if lid == 0u {
            shared_word = atomicLoad(&hits_atomic);
            atomicStore(&hits_atomic, 0u);
        }
        // No pixel touched this entry: its record stays zero and the tree is skipped.
        if workgroupUniformLoad(&shared_word) == 0u {
            continue;
        }
        let out = (start + slot) * stride;
        for (var v = 0u; v < FIXED; v++) {
            sums[v * PIXELS + lid] = rec[v];
        }
        tree_sum(lid, FIXED);
        if lid < FIXED {
            pair_grads[out + lid] = sums[lid * PIXELS];
        }
        // Feature records, FIXED channels per tree.
        for (var f0 = 0u; f0 < ch; f0 += FIXED) {
            let n = min(FIXED, ch - f0);
            workgroupBarrier();
            for (var v = 0u; v < n; v++) {
                var term = 0.0;
                if hit {
                    term = w * d_features[pix * ch + f0 + v];
                }
                sums[v * PIXELS + lid] = term;
            }
            tree_sum(lid, n);
            if lid < n {
                pair_grads[out + FIXED + f0 + lid] = sums[lid * PIXELS];
            }
        }
    }
}
