// Shared records of the GPU rasteriser. Prepended to every rasteriser kernel's source;
// the Rust mirrors are in nodes/src/raster/gpu/layout.rs (keep both in step).
// Only 4-byte scalars, so WGSL and #[repr(C)] agree on every offset.

// One view's camera and render settings (uniform).
struct View {
    width: u32,
    height: u32,
    tiles_x: u32,
    tiles_y: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    // World-to-camera rotation, row-major: r0 r1 r2 are its rows.
    r00: f32, r01: f32, r02: f32,
    r10: f32, r11: f32, r12: f32,
    r20: f32, r21: f32, r22: f32,
    t0: f32, t1: f32, t2: f32,
    // Camera centre in world space (SH view directions).
    c0: f32, c1: f32, c2: f32,
    // J clamp limits on x/z and y/z: [-lim_x_neg, lim_x_pos], [-lim_y_neg, lim_y_pos].
    lim_x_neg: f32, lim_x_pos: f32,
    lim_y_neg: f32, lim_y_pos: f32,
    bg_r: f32, bg_g: f32, bg_b: f32,
    // Active SH degree (0..3) and the coefficients per channel stored per Gaussian.
    degree: u32,
    coeffs: u32,
    // Number of Gaussians and of per-Gaussian feature channels (0 = none).
    count: u32,
    feature_channels: u32,
    // Pads the struct to 144 bytes (a multiple of 16 for uniform buffers).
    _pad0: u32,
    _pad1: u32,
}

// One projected Gaussian (raster::project::Splat2d), indexed by scene index.
// radius == 0 marks a culled Gaussian (no tile pairs).
struct Splat {
    mean_x: f32,
    mean_y: f32,
    // Inverse 2D covariance: power = -0.5 (a dx^2 + c dy^2) - b dx dy.
    conic_a: f32,
    conic_b: f32,
    conic_c: f32,
    depth: f32,
    opacity: f32,
    color_r: f32,
    color_g: f32,
    color_b: f32,
    radius: u32,
    // Inclusive pixel box outside which alpha < ALPHA_MIN.
    box_x0: i32,
    box_x1: i32,
    box_y0: i32,
    box_y1: i32,
    _pad: u32,
}

const TILE_SIZE: u32 = 16u;
const DILATION: f32 = 0.3;
const FOV_CLAMP: f32 = 1.3;
const ALPHA_CAP: f32 = 0.99;
const ALPHA_MIN: f32 = 0.003921568627450980; // 1/255
const TRANSMITTANCE_MIN: f32 = 1e-4;
const NEAR_PLANE: f32 = 0.01;
// f32's machine epsilon, 2^-23 (the pixel box's margin).
const F32_EPSILON: f32 = 1.1920929e-7;

// Tiles holding pixels lo..=hi of a pixel box (bin.rs's tile_rect): [lo div 16, hi div 16 + 1),
// floor division by arithmetic shifts, clamped to the grid.
fn box_span(lo: i32, hi: i32, tiles: u32) -> vec2<u32> {
    let t = i32(tiles);
    return vec2<u32>(u32(clamp(lo >> 4u, 0, t)), u32(clamp((hi >> 4u) + 1, 0, t)));
}
