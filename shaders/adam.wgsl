// One Adam step over one parameter group's buffer (nodes/src/raster/gpu/adam.rs), the
// CPU's StepConsts::apply term for term, in f32:
//   m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g g;  p -= (lr / bc1) m / (sqrt(v) / sqrt(bc2) + eps).
// Each Gaussian owns `stride` consecutive elements; the first `split` use rate a, the rest
// rate b (SH: DC then bands 1..3). Frozen parts and untrainable Gaussians are not written.

struct AdamStep {
    count: u32,
    stride: u32,
    split: u32,
    has_mask: u32,
    // lr / bc1 per part, and whether that part trains.
    step_a: f32,
    step_b: f32,
    train_a: u32,
    train_b: u32,
    b1: f32,
    one_minus_b1: f32,
    b2: f32,
    one_minus_b2: f32,
    inv_bc2_sqrt: f32,
    eps: f32,
    _pad0: u32,
    _pad1: u32,
}

const WORKGROUP: u32 = 256u;

@group(0) @binding(0) var<uniform> cfg: AdamStep;
@group(0) @binding(1) var<storage, read_write> param: array<f32>;
@group(0) @binding(2) var<storage, read> grad: array<f32>;
@group(0) @binding(3) var<storage, read_write> m1: array<f32>;
@group(0) @binding(4) var<storage, read_write> m2: array<f32>;
// Per Gaussian: 0 = frozen, else trainable (read only when has_mask).
@group(0) @binding(5) var<storage, read> trainable: array<u32>;

@compute @workgroup_size(256)
fn step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WORKGROUP;
    if i >= cfg.count {
        return;
    }
    let gaussian = i / cfg.stride;
    if cfg.has_mask != 0u && trainable[gaussian] == 0u {
        return;
    }
    let first = (i % cfg.stride) < cfg.split;
    if (first && cfg.train_a == 0u) || (!first && cfg.train_b == 0u) {
        return;
    }
    let g = grad[i];
    let m = cfg.b1 * m1[i] + cfg.one_minus_b1 * g;
    let v = cfg.b2 * m2[i] + cfg.one_minus_b2 * g * g;
    m1[i] = m;
    m2[i] = v;
    param[i] = param[i] - select(cfg.step_b, cfg.step_a, first) * m / (sqrt(v) * cfg.inv_bc2_sqrt + cfg.eps);
}
