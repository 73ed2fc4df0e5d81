// A target composited over one background moved onto another (nodes/src/raster/gpu/
// background.rs), as trainer::recomposite: out = target + (1 - alpha) (new - old) per channel.

struct Recomposite {
    pixels: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    // new - old per channel, in f32 as the CPU casts it.
    shift: vec4<f32>,
}

const WORKGROUP: u32 = 256u;

@group(0) @binding(0) var<uniform> cfg: Recomposite;
@group(0) @binding(1) var<storage, read> target_rgb: array<f32>;
@group(0) @binding(2) var<storage, read> alpha: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn recomposite(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WORKGROUP;
    if i >= 3u * cfg.pixels {
        return;
    }
    out[i] = target_rgb[i] + (1.0 - alpha[i / 3u]) * cfg.shift[i % 3u];
}
