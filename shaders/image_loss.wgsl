// Prelude of loss.wgsl and ssim.wgsl (nodes/src/raster/gpu/loss.rs): the parameters, one
// binding list that every entry point binds whole (each calls bind_all, so the derived
// layouts agree and Rust passes the same list to all), and the shared indexing.
// Images are h*w*3 interleaved (pixel-major, as the host); SSIM planes are channel-major:
// plane q of channel c is [(q * 3 + c) * pixels, +pixels).

struct LossParams {
    width: u32,
    height: u32,
    pixels: u32,
    has_weight: u32,
    lambda: f32,
    // 1 - lambda and -lambda in f32, as the CPU loss scales its two gradients.
    one_minus_lambda: f32,
    c1: f32,
    c2: f32,
    // The 11 taps of ssim::window() in f32, then a zero.
    window: array<vec4<f32>, 3>,
    neg_lambda: f32,
    // +inf (PSNR of identical images); WGSL has no infinite literal.
    inf: f32,
    _pad0: f32,
    _pad1: f32,
}

// Slots of `scalars`.
const SLOT_WEIGHT_SUM: u32 = 0u;
const SLOT_SSIM_SUM: u32 = 1u;
const SLOT_L1_SUM: u32 = 2u;
const SLOT_SQUARED_ERROR: u32 = 3u;
const SLOT_VALUE: u32 = 4u;
const SLOT_PSNR: u32 = 5u;

const WORKGROUP: u32 = 256u;
const RADIUS: i32 = 5;

@group(0) @binding(0) var<uniform> params: LossParams;
@group(0) @binding(1) var<storage, read> pred: array<f32>;
@group(0) @binding(2) var<storage, read> target_rgb: array<f32>;
// The caller's per-pixel weights (or a placeholder without them).
@group(0) @binding(3) var<storage, read> weight_in: array<f32>;
// Weights in use: max(weight, 0), or 1 without weights.
@group(0) @binding(4) var<storage, read_write> weights: array<f32>;
@group(0) @binding(5) var<storage, read_write> scalars: array<f32>;
// Row-blurred x, y, x^2, y^2, xy (5 planes per channel); reused for the backward's row pass.
@group(0) @binding(6) var<storage, read_write> moments: array<f32>;
// Weighted d(mean SSIM)/d(mu_x, E[x^2], E[xy]) per pixel (3 planes per channel).
@group(0) @binding(7) var<storage, read_write> dplanes: array<f32>;
// Per-element terms of the sum being formed (SSIM, L1 or squared error).
@group(0) @binding(8) var<storage, read_write> terms: array<f32>;
@group(0) @binding(9) var<storage, read_write> grad: array<f32>;

fn bind_all() {
    _ = params.pixels;
    _ = arrayLength(&pred);
    _ = arrayLength(&target_rgb);
    _ = arrayLength(&weight_in);
    _ = arrayLength(&weights);
    _ = arrayLength(&scalars);
    _ = arrayLength(&moments);
    _ = arrayLength(&dplanes);
    _ = arrayLength(&terms);
    _ = arrayLength(&grad);
}

fn flat_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WORKGROUP;
}

fn tap(k: u32) -> f32 {
    return params.window[k / 4u][k % 4u];
}

// 1 / (3 * weight sum), or 0 when nothing is weighted (the CPU loss is then 0 with zero gradient).
fn norm() -> f32 {
    let wsum = scalars[SLOT_WEIGHT_SUM];
    if wsum > 0.0 {
        return 1.0 / (3.0 * wsum);
    }
    return 0.0;
}
