// The L1 half of the 3DGS loss, the loss value and PSNR (train::loss is the specification).
// Prepended with image_loss.wgsl.

@compute @workgroup_size(256)
fn prepare_weights(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    bind_all();
    let p = flat_index(gid, nwg);
    if p >= params.pixels {
        return;
    }
    var w = 1.0;
    if params.has_weight != 0u {
        // Negative weights count as 0, as loss::pixel_weights.
        w = max(weight_in[p], 0.0);
    }
    weights[p] = w;
}

// grad = (1 - lambda) dL1/dx (the SSIM pass adds its share after); terms = w |x - y|.
@compute @workgroup_size(256)
fn l1(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    bind_all();
    let i = flat_index(gid, nwg);
    if i >= 3u * params.pixels {
        return;
    }
    let wp = weights[i / 3u];
    var g = 0.0;
    var t = 0.0;
    if wp != 0.0 {
        let d = pred[i] - target_rgb[i];
        t = wp * abs(d);
        g = norm() * params.one_minus_lambda * wp * sign(d);
    }
    grad[i] = g;
    terms[i] = t;
}

// (1 - lambda) L1 + lambda (1 - SSIM) from the sums, as GsLoss::eval.
@compute @workgroup_size(1)
fn value() {
    bind_all();
    let n = norm();
    var v = params.one_minus_lambda * (scalars[SLOT_L1_SUM] * n);
    if params.lambda > 0.0 {
        v = v + params.lambda * (1.0 - scalars[SLOT_SSIM_SUM] * n);
    }
    scalars[SLOT_VALUE] = v;
}

// Squared error of the rendered colour clamped to 0..1, as loss::psnr.
@compute @workgroup_size(256)
fn squared_error(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    bind_all();
    let i = flat_index(gid, nwg);
    if i >= 3u * params.pixels {
        return;
    }
    let d = clamp(pred[i], 0.0, 1.0) - target_rgb[i];
    terms[i] = d * d;
}

@compute @workgroup_size(1)
fn psnr() {
    bind_all();
    let mse = scalars[SLOT_SQUARED_ERROR] / f32(3u * params.pixels);
    // -10 log10(mse), with log10(x) = log2(x) log10(2).
    scalars[SLOT_PSNR] = select(-10.0 * 0.30102999566398120 * log2(mse), params.inf, mse <= 0.0);
}
