// Per-Gaussian density-control statistics of one view (nodes/src/raster/gpu/stats.rs), as
// train::densify::DensifyStats::add: visible Gaussians (radius > 0 in the forward's Splat
// records) add their NDC positional-gradient norm, one count and their screen radius.
// Prepended with common.wgsl (Splat). One invocation per Gaussian, so no atomics.

struct StatsCfg {
    count: u32,
    // 1: mean2d holds dL/d(mean2d) as x, y pairs; 0: |dL/d(mean2d)| per Gaussian.
    vector: u32,
    has_mask: u32,
    _pad0: u32,
    // Pixel to NDC scales: W / 2, H / 2, and their mean for a norm without its vector.
    sx: f32,
    sy: f32,
    s_mean: f32,
    _pad1: f32,
}

const WORKGROUP: u32 = 256u;

@group(0) @binding(0) var<uniform> cfg: StatsCfg;
@group(0) @binding(1) var<storage, read> splats: array<Splat>;
@group(0) @binding(2) var<storage, read> mean2d: array<f32>;
// Per Gaussian: 0 = frozen (its gradient counts as 0, as trainer::keep_trainable).
@group(0) @binding(3) var<storage, read> trainable: array<u32>;
@group(0) @binding(4) var<storage, read_write> grad_sum: array<f32>;
@group(0) @binding(5) var<storage, read_write> seen: array<u32>;
@group(0) @binding(6) var<storage, read_write> max_radius: array<f32>;

@compute @workgroup_size(256)
fn accumulate(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WORKGROUP;
    if i >= cfg.count {
        return;
    }
    let radius = splats[i].radius;
    if radius == 0u {
        return;
    }
    var g = 0.0;
    if cfg.has_mask == 0u || trainable[i] != 0u {
        if cfg.vector != 0u {
            let gx = mean2d[2u * i] * cfg.sx;
            let gy = mean2d[2u * i + 1u] * cfg.sy;
            g = sqrt(gx * gx + gy * gy);
        } else {
            g = mean2d[i] * cfg.s_mean;
        }
    }
    grad_sum[i] = grad_sum[i] + g;
    seen[i] = seen[i] + 1u;
    max_radius[i] = max(max_radius[i], f32(radius));
}
