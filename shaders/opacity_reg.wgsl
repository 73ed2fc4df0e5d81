// Adds the gradient of weight * mean(sigmoid(opacity logit)) to the opacity gradients
// (nodes/src/raster/gpu/opacity_reg.rs), as trainer::add_opacity_penalty:
// g += (k s) (1 - s) with s = sigmoid(logit), k = weight / N.

struct Penalty {
    count: u32,
    k: f32,
    _pad0: u32,
    _pad1: u32,
}

const WORKGROUP: u32 = 256u;

@group(0) @binding(0) var<uniform> cfg: Penalty;
@group(0) @binding(1) var<storage, read_write> grad: array<f32>;
@group(0) @binding(2) var<storage, read> logits: array<f32>;

@compute @workgroup_size(256)
fn add_penalty(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WORKGROUP;
    if i >= cfg.count {
        return;
    }
    let s = 1.0 / (1.0 + exp(-logits[i]));
    grad[i] = grad[i] + cfg.k * s * (1.0 - s);
}
