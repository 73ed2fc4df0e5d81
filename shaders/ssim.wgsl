// The SSIM half of the 3DGS loss and its backward, pass for pass as train::ssim: an 11-tap
// Gaussian blur along rows then columns with zero padding, taps added in the same order as
// the CPU blur (so sums round alike), the SSIM map and its derivatives per pixel, then the
// same blur on the derivative planes (the blur is its own adjoint). Prepended with
// image_loss.wgsl. One invocation per (channel, pixel): i = c * pixels + p.

fn plane(q: u32, c: u32) -> u32 {
    return (q * 3u + c) * params.pixels;
}

// Row blur of x, y, x^2, y^2, xy into `moments`.
@compute @workgroup_size(256)
fn moments_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    bind_all();
    let i = flat_index(gid, nwg);
    if i >= 3u * params.pixels {
        return;
    }
    let c = i / params.pixels;
    let p = i % params.pixels;
    let w = i32(params.width);
    let x = i32(p % params.width);
    let row = p - u32(x);
    var acc = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
    for (var k = 0u; k < 11u; k = k + 1u) {
        let sx = x + i32(k) - RADIUS;
        if sx < 0 || sx >= w {
            continue;
        }
        let j = (row + u32(sx)) * 3u + c;
        let a = pred[j];
        let b = target_rgb[j];
        let g = tap(k);
        acc[0] = acc[0] + g * a;
        acc[1] = acc[1] + g * b;
        acc[2] = acc[2] + g * (a * a);
        acc[3] = acc[3] + g * (b * b);
        acc[4] = acc[4] + g * (a * b);
    }
    for (var q = 0u; q < 5u; q = q + 1u) {
        moments[plane(q, c) + p] = acc[q];
    }
}

// Column blur of the moments, the SSIM map (terms = weight * SSIM) and its weighted
// derivatives d/d(mu_x), d/d(E[x^2]), d/d(E[xy]) into `dplanes`.
@compute @workgroup_size(256)
fn ssim_map(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    bind_all();
    let i = flat_index(gid, nwg);
    if i >= 3u * params.pixels {
        return;
    }
    let c = i / params.pixels;
    let p = i % params.pixels;
    let wp = weights[p];
    var dm = 0.0;
    var de = 0.0;
    var dc = 0.0;
    var t = 0.0;
    if wp != 0.0 {
        let h = i32(params.height);
        let x = p % params.width;
        let y = i32(p / params.width);
        var acc = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
        for (var k = 0u; k < 11u; k = k + 1u) {
            let sy = y + i32(k) - RADIUS;
            if sy < 0 || sy >= h {
                continue;
            }
            let j = u32(sy) * params.width + x;
            let g = tap(k);
            for (var q = 0u; q < 5u; q = q + 1u) {
                acc[q] = acc[q] + g * moments[plane(q, c) + j];
            }
        }
        let mx = acc[0];
        let my = acc[1];
        let a1 = 2.0 * mx * my + params.c1;
        let a2 = 2.0 * (acc[4] - mx * my) + params.c2;
        let b1 = mx * mx + my * my + params.c1;
        let b2 = (acc[2] - mx * mx) + (acc[3] - my * my) + params.c2;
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
@compute @workgroup_size(256)
fn grad_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    bind_all();
    let i = flat_index(gid, nwg);
    if i >= 3u * params.pixels {
        return;
    }
    let c = i / params.pixels;
    let p = i % params.pixels;
    let w = i32(params.width);
    let x = i32(p % params.width);
    let row = p - u32(x);
    var acc = array<f32, 3>(0.0, 0.0, 0.0);
    for (var k = 0u; k < 11u; k = k + 1u) {
        let sx = x + i32(k) - RADIUS;
        if sx < 0 || sx >= w {
            continue;
        }
        let g = tap(k);
        for (var q = 0u; q < 3u; q = q + 1u) {
            acc[q] = acc[q] + g * dplanes[plane(q, c) + row + u32(sx)];
        }
    }
    for (var q = 0u; q < 3u; q = q + 1u) {
        moments[plane(q, c) + p] = acc[q];
    }
}

// Column blur, then dSSIM/dx = G*dm + 2x G*de + y G*dc, added to grad scaled by -lambda.
@compute @workgroup_size(256)
fn grad_cols(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    bind_all();
    let i = flat_index(gid, nwg);
    if i >= 3u * params.pixels {
        return;
    }
    let c = i / params.pixels;
    let p = i % params.pixels;
    let h = i32(params.height);
    let x = p % params.width;
    let y = i32(p / params.width);
    var acc = array<f32, 3>(0.0, 0.0, 0.0);
    for (var k = 0u; k < 11u; k = k + 1u) {
        let sy = y + i32(k) - RADIUS;
        if sy < 0 || sy >= h {
            continue;
        }
        let j = u32(sy) * params.width + x;
        let g = tap(k);
        for (var q = 0u; q < 3u; q = q + 1u) {
            acc[q] = acc[q] + g * moments[plane(q, c) + j];
        }
    }
    let e = p * 3u + c;
    let v = acc[0] + 2.0 * pred[e] * acc[1] + target_rgb[e] * acc[2];
    grad[e] = grad[e] + params.neg_lambda * v;
}
