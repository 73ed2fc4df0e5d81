// Per-Gaussian sum of its (tile, Gaussian) pair records, in ascending tile order (the CPU
// reduction's order), one invocation per Gaussian: no float atomics, so the same bits every
// run. A Gaussian's tiles are its tile rect (raster::bin::tile_rect, computed exactly), and
// its slot in each tile's list is found by binary search on (depth key, scene index), the
// order the lists are sorted in; no second sort. Writes the 2D gradient record (9 values)
// and the feature gradients per Gaussian, plus dL/d(mean2d) and its norm.

struct Opts {
    has_alpha: u32,
    channels: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<uniform> opts: Opts;
@group(0) @binding(2) var<storage, read> splats: array<Splat>;
@group(0) @binding(3) var<storage, read> tile_offsets: array<u32>;
@group(0) @binding(4) var<storage, read> tile_ids: array<u32>;
@group(0) @binding(5) var<storage, read> pair_grads: array<f32>;
// N * 9: d mean2d (2), d conic (3), d opacity, d colour (3).
@group(0) @binding(6) var<storage, read_write> grad2d: array<f32>;
// N * channels.
@group(0) @binding(7) var<storage, read_write> feature_grads: array<f32>;
// N * 2 and N: dL/d(mean2d) and its norm (densification statistics).
@group(0) @binding(8) var<storage, read_write> mean2d: array<f32>;
@group(0) @binding(9) var<storage, read_write> mean2d_norm: array<f32>;

const FIXED: u32 = 9u;
const WG: u32 = 64u;

// raster::bin::depth_key for an f32 depth: an unsigned integer in float order (-0 == +0).
fn depth_key(d: f32) -> u32 {
    let bits = bitcast<u32>(d + 0.0);
    if (bits >> 31u) == 1u {
        return ~bits;
    }
    return bits | 0x80000000u;
}

// (key, id) < (key_b, id_b) in list order.
fn before(key: u32, id: u32, key_b: u32, id_b: u32) -> bool {
    return key < key_b || (key == key_b && id < id_b);
}

// floor(v / 16) and ceil(v / 16) of v = m - r and m + r exactly (bin.rs does them in f64),
// clamped to [0, tiles]: m = whole + frac with whole an integer, so integer arithmetic
// decides. Means and radii beyond 2^30 pixels are clamped (no real view has them).
fn tile_range(m: f32, r: u32, tiles: u32) -> vec2<u32> {
    let limit = 1073741824.0;
    let mc = clamp(m, -limit, limit);
    let whole_f = floor(mc);
    let frac = mc - whole_f;
    let whole = i32(whole_f);
    let ri = i32(min(r, 1073741824u));
    let lo_num = whole - ri; // floor((lo_num + frac) / 16) = floor(lo_num / 16)
    let hi_num = whole + ri;
    var lo = lo_num >> 4u; // arithmetic shift: floor division by 16
    var hi = hi_num >> 4u;
    if frac > 0.0 || (hi_num & 15) != 0 {
        hi = hi + 1;
    }
    let t = i32(tiles);
    // Also cover the range plain f32 arithmetic gives (a forward binning that way differs
    // only at exact boundaries); tiles without the Gaussian are skipped by the search.
    let lo_f32 = i32(clamp(floor((m - f32(r)) / 16.0), -1.0, f32(tiles)));
    let hi_f32 = i32(clamp(ceil((m + f32(r)) / 16.0), 0.0, f32(tiles) + 1.0));
    return vec2<u32>(u32(clamp(min(lo, lo_f32), 0, t)), u32(clamp(max(hi, hi_f32), 0, t)));
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= view.count {
        return;
    }
    let ch = opts.channels;
    let stride = FIXED + ch;
    let s = splats[i];
    var acc = array<f32, 9>();
    if s.radius != 0u && s.box_x0 <= s.box_x1 && s.box_y0 <= s.box_y1 {
        // The radius tiles (or the f32 superset) that the pixel box reaches, as binned.
        let xr = tile_range(s.mean_x, s.radius, view.tiles_x);
        let yr = tile_range(s.mean_y, s.radius, view.tiles_y);
        let bx = box_span(s.box_x0, s.box_x1, view.tiles_x);
        let by = box_span(s.box_y0, s.box_y1, view.tiles_y);
        let key = depth_key(s.depth);
        for (var ty = max(yr.x, by.x); ty < min(yr.y, by.y); ty++) {
            for (var tx = max(xr.x, bx.x); tx < min(xr.y, bx.y); tx++) {
                let t = ty * view.tiles_x + tx;
                // Lower bound of (key, i) in the tile's list.
                var lo = tile_offsets[t];
                var hi = tile_offsets[t + 1u];
                while lo < hi {
                    let mid = (lo + hi) / 2u;
                    let other = tile_ids[mid];
                    if before(depth_key(splats[other].depth), other, key, i) {
                        lo = mid + 1u;
                    } else {
                        hi = mid;
                    }
                }
                if lo >= tile_offsets[t + 1u] || tile_ids[lo] != i {
                    continue; // binned by another rule; nothing to add
                }
                let at = lo * stride;
                for (var v = 0u; v < FIXED; v++) {
                    acc[v] += pair_grads[at + v];
                }
                for (var f = 0u; f < ch; f++) {
                    feature_grads[i * ch + f] += pair_grads[at + FIXED + f];
                }
            }
        }
    }
    for (var v = 0u; v < FIXED; v++) {
        grad2d[i * FIXED + v] = acc[v];
    }
    mean2d[i * 2u] = acc[0];
    mean2d[i * 2u + 1u] = acc[1];
    mean2d_norm[i] = sqrt(acc[0] * acc[0] + acc[1] * acc[1]);
}
