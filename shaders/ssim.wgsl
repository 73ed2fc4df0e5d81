// The SSIM half of the 3DGS loss and its backward, pass for pass as train::ssim: an 11-tap
// Gaussian blur along rows then columns with zero padding, taps added in the same order as
// the CPU blur (so sums round alike), the SSIM map and its derivatives per pixel, then the
// same blur on the derivative planes (the blur is its own adjoint). Prepended with
// image_loss.wgsl. One invocation per (x, y, channel), dispatched as an image (no integer
// division per invocation); channel-major element i = c * pixels + p.

fn plane(q: u32, c: u32) -> u32 {
    return (q * 3u + c) * params.pixels;
}


// Row blur of x, y, x^2, y^2, xy into `moments`.
@compute @workgroup_size(64, 1, 1)
fn moments_rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    bind_all();
    if gid.x >= params.width {
        return;
    }
    let c = gid.z;
    let p = gid.y * params.width + gid.x;
    let w = i32(params.width);
    let x = i32(gid.x);
    let row = p - gid.x;
    var mx = 0.0;
    var my = 0.0;
    var exx = 0.0;
    var eyy = 0.0;
    var exy = 0.0;
    for (var k = 0u; k < 11u; k = k + 1u) {
        let sx = x + i32(k) - RADIUS;
        if sx < 0 || sx >= w {
            continue;
        }
        let j = (row + u32(sx)) * 3u + c;
        let a = pred[j];
        let b = target_rgb[j];
        let g = tap(k);
        mx = mx + g * a;
        my = my + g * b;
        exx = exx + g * (a * a);
        eyy = eyy + g * (b * b);
        exy = exy + g * (a * b);
    }
    moments[plane(0u, c) + p] = mx;
    moments[plane(1u, c) + p] = my;
    moments[plane(2u, c) + p] = exx;
    moments[plane(3u, c) + p] = eyy;
    moments[plane(4u, c) + p] = exy;
}

// Column blur of the moments, the SSIM map (terms = weight * SSIM) and its weighted
// derivatives d/d(mu_x), d/d(E[x^2]), d/d(E[xy]) into `dplanes`.
@compute @workgroup_size(64, 1, 1)
fn ssim_map(@builtin(global_invocation_id) gid: vec3<u32>) {
    bind_all();
    if gid.x >= params.width {
        return;
    }
    let c = gid.z;
    let p = gid.y * params.width + gid.x;
    let i = c * params.pixels + p;
    let wp = weights[p];
    var dm = 0.0;
    var de = 0.0;
    var dc = 0.0;
    var t = 0.0;
    if wp != 0.0 {
        let h = i32(params.height);
        let x = gid.x;
        let y = i32(gid.y);
        // Scalar sums (not an indexed array), so they stay in registers.
        var mx = 0.0;
        var my = 0.0;
        var exx = 0.0;
        var eyy = 0.0;
        var exy = 0.0;
        for (var k = 0u; k < 11u; k = k + 1u) {
            let sy = y + i32(k) - RADIUS;
            if sy < 0 || sy >= h {
                continue;
            }
            let j = u32(sy) * params.width + x;
            let g = tap(k);
            mx = mx + g * moments[plane(0u, c) + j];
            my = my + g * moments[plane(1u, c) + j];
            exx = exx + g * moments[plane(2u, c) + j];
            eyy = eyy + g * moments[plane(3u, c) + j];
            exy = exy + g * moments[plane(4u, c) + j];
        }
        let a1 = 2.0 * mx * my + params.c1;
        let a2 = 2.0 * (exy - mx * my) + params.c2;
        let b1 = mx * mx + my * my + params.c1;
        let b2 = (exx - mx * mx) + (eyy - my * my) + params.c2;
        let b = b1 * b2;
        let s = a1 * a2 / b;
        t = wp * s;
        let a = wp * norm();
        dm = a * (2.0 * my * (a2 - a1) - s * 2.0 * mx * (b2 - b1)) / b;
        de = -a * s / b2;
        dc = a * 2.0 * a1 / b;
    }
    terms[i] = t;
    dplanes[plane(0u, c) + p] = dm;
    dplanes[plane(1u, c) + p] = de;
    dplanes[plane(2u, c) + p] = dc;
}

// Row blur of the derivative planes into the first three `moments` planes.
@compute @workgroup_size(64, 1, 1)
fn grad_rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    bind_all();
    if gid.x >= params.width {
        return;
    }
    let c = gid.z;
    let p = gid.y * params.width + gid.x;
    let w = i32(params.width);
    let x = i32(gid.x);
    let row = p - gid.x;
    var gm = 0.0;
    var ge = 0.0;
    var gc = 0.0;
    for (var k = 0u; k < 11u; k = k + 1u) {
        let sx = x + i32(k) - RADIUS;
        if sx < 0 || sx >= w {
            continue;
        }
        let g = tap(k);
        let j = row + u32(sx);
        gm = gm + g * dplanes[plane(0u, c) + j];
        ge = ge + g * dplanes[plane(1u, c) + j];
        gc = gc + g * dplanes[plane(2u, c) + j];
    }
    moments[plane(0u, c) + p] = gm;
    moments[plane(1u, c) + p] = ge;
    moments[plane(2u, c) + p] = gc;
}

// Column blur, then dSSIM/dx = G*dm + 2x G*de + y G*dc, added to grad scaled by -lambda.
@compute @workgroup_size(64, 1, 1)
fn grad_cols(@builtin(global_invocation_id) gid: vec3<u32>) {
    bind_all();
    if gid.x >= params.width {
        return;
    }
    let c = gid.z;
    let p = gid.y * params.width + gid.x;
    let h = i32(params.height);
    let x = gid.x;
    let y = i32(gid.y);
    var gm = 0.0;
    var ge = 0.0;
    var gc = 0.0;
    for (var k = 0u; k < 11u; k = k + 1u) {
        let sy = y + i32(k) - RADIUS;
        if sy < 0 || sy >= h {
            continue;
        }
        let j = u32(sy) * params.width + x;
        let g = tap(k);
        gm = gm + g * moments[plane(0u, c) + j];
        ge = ge + g * moments[plane(1u, c) + j];
        gc = gc + g * moments[plane(2u, c) + j];
    }
    let e = p * 3u + c;
    let v = gm + 2.0 * pred[e] * ge + target_rgb[e] * gc;
    grad[e] = grad[e] + params.neg_lambda * v;
}
