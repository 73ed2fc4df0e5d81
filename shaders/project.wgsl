// Projection and SH colour of every Gaussian (raster/project.rs and raster/sh.rs in f32, the
// same operations in the same order), one invocation per Gaussian, writing in scene order:
// its Splat (radius 0 when culled), its depth sort key and scene index (the depth sort's
// input) and its tile rectangle (bin.rs's tile_rect; empty when culled or when no pixel
// reaches alpha 1/255).
// Needs common.wgsl and the SH constants (SH_C0.., generated from raster/sh.rs) before it.

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<storage, read> means: array<f32>;
@group(0) @binding(2) var<storage, read> log_scales: array<f32>;
@group(0) @binding(3) var<storage, read> rotations: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> opacity_logits: array<f32>;
@group(0) @binding(5) var<storage, read> sh: array<f32>;
@group(0) @binding(6) var<storage, read_write> splats: array<Splat>;
@group(0) @binding(7) var<storage, read_write> depth_keys: array<u32>;
@group(0) @binding(8) var<storage, read_write> scene_ids: array<u32>;
@group(0) @binding(9) var<storage, read_write> rects: array<vec4<u32>>;

const WG: u32 = 256u;
// Below 2^23 every integer and half-integer sum here is exact in f32.
const EXACT: f32 = 8388608.0;

// Rows of a 3x3 matrix.
struct M3 {
    r0: vec3<f32>,
    r1: vec3<f32>,
    r2: vec3<f32>,
}

// a b with the CPU's summation order: out[i][j] = a[i][0] b[0][j] + a[i][1] b[1][j] + a[i][2] b[2][j].
fn matmul(a: M3, b: M3) -> M3 {
    return M3(row_times(a.r0, b), row_times(a.r1, b), row_times(a.r2, b));
}

fn row_times(r: vec3<f32>, b: M3) -> vec3<f32> {
    return vec3<f32>(
        r.x * b.r0.x + r.y * b.r1.x + r.z * b.r2.x,
        r.x * b.r0.y + r.y * b.r1.y + r.z * b.r2.y,
        r.x * b.r0.z + r.y * b.r1.z + r.z * b.r2.z,
    );
}

fn transpose3(a: M3) -> M3 {
    return M3(vec3<f32>(a.r0.x, a.r1.x, a.r2.x), vec3<f32>(a.r0.y, a.r1.y, a.r2.y), vec3<f32>(a.r0.z, a.r1.z, a.r2.z));
}

// Left-to-right sums, as the CPU writes them (no dot(), whose order is unspecified).
fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

fn culled(i: u32) {
    var s: Splat;
    s.radius = 0u;
    s.box_x0 = 0;
    s.box_x1 = -1;
    s.box_y0 = 0;
    s.box_y1 = -1;
    splats[i] = s;
    depth_keys[i] = 0xffffffffu;
    rects[i] = vec4<u32>(0u);
}

// bin.rs's tile_rect: [floor((m - r) / 16), ceil((m + r) / 16)) per axis, clamped to the grid.
// The CPU computes it exactly in f64; with r an integer, floor((m - r) / 16) =
// floor(floor(m) - r) / 16 in integers, which is exact too. Beyond 2^23 (absurd radii) f32.
fn tile_span(m: f32, r: f32, tiles: u32) -> vec2<u32> {
    var lo: i32;
    var hi: i32;
    if abs(m) < EXACT && r < EXACT {
        lo = (i32(floor(m)) - i32(r)) >> 4u;
        hi = (i32(ceil(m)) + i32(r) + 15) >> 4u;
    } else {
        lo = i32(floor((m - r) / 16.0));
        hi = i32(ceil((m + r) / 16.0));
    }
    return vec2<u32>(u32(clamp(lo, 0, i32(tiles))), u32(clamp(hi, 0, i32(tiles))));
}

// raster/sh.rs basis, degree 0..3, into b (entries past the degree are left 0).
fn sh_basis(degree: u32, n: vec3<f32>) -> array<f32, 16> {
    var b: array<f32, 16>;
    let x = n.x;
    let y = n.y;
    let z = n.z;
    b[0] = SH_C0;
    if degree == 0u {
        return b;
    }
    b[1] = -SH_C1 * y;
    b[2] = SH_C1 * z;
    b[3] = -SH_C1 * x;
    if degree == 1u {
        return b;
    }
    let xx = x * x;
    let yy = y * y;
    let zz = z * z;
    b[4] = SH_C2_0 * x * y;
    b[5] = SH_C2_1 * y * z;
    b[6] = SH_C2_2 * (2.0 * zz - xx - yy);
    b[7] = SH_C2_3 * x * z;
    b[8] = SH_C2_4 * (xx - yy);
    if degree == 2u {
        return b;
    }
    b[9] = SH_C3_0 * y * (3.0 * xx - yy);
    b[10] = SH_C3_1 * x * y * z;
    b[11] = SH_C3_2 * y * (4.0 * zz - xx - yy);
    b[12] = SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
    b[13] = SH_C3_4 * x * (4.0 * zz - xx - yy);
    b[14] = SH_C3_5 * z * (xx - yy);
    b[15] = SH_C3_6 * x * (xx - 3.0 * yy);
    return b;
}

@compute @workgroup_size(256)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= view.count {
        return;
    }
    scene_ids[i] = i;
    let p = vec3<f32>(means[3u * i], means[3u * i + 1u], means[3u * i + 2u]);
    let rot = M3(vec3<f32>(view.r00, view.r01, view.r02), vec3<f32>(view.r10, view.r11, view.r12), vec3<f32>(view.r20, view.r21, view.r22));
    let t = vec3<f32>(dot3(rot.r0, p) + view.t0, dot3(rot.r1, p) + view.t1, dot3(rot.r2, p) + view.t2);
    let z = t.z;
    // `!(z >= near)` also rejects NaN.
    if !(z >= NEAR_PLANE) {
        culled(i);
        return;
    }
    let q_raw = rotations[i];
    let q_norm = sqrt(q_raw.x * q_raw.x + q_raw.y * q_raw.y + q_raw.z * q_raw.z + q_raw.w * q_raw.w);
    let q = q_raw / q_norm;
    // Host order (w, x, y, z) = vec4 components (x, y, z, w).
    let qw = q.x;
    let qx = q.y;
    let qy = q.z;
    let qz = q.w;
    let rq = M3(
        vec3<f32>(1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy)),
        vec3<f32>(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx)),
        vec3<f32>(2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)),
    );
    let scale = exp(vec3<f32>(log_scales[3u * i], log_scales[3u * i + 1u], log_scales[3u * i + 2u]));
    let m = M3(rq.r0 * scale, rq.r1 * scale, rq.r2 * scale);
    let sigma = matmul(m, transpose3(m));
    let sc = matmul(matmul(rot, sigma), transpose3(rot));
    // J with x/z, y/z clamped (gsplat's limits).
    var u = t.x / z;
    if u < -view.lim_x_neg {
        u = -view.lim_x_neg;
    } else if u > view.lim_x_pos {
        u = view.lim_x_pos;
    }
    var v = t.y / z;
    if v < -view.lim_y_neg {
        v = -view.lim_y_neg;
    } else if v > view.lim_y_pos {
        v = view.lim_y_pos;
    }
    let j0 = vec3<f32>(view.fx / z, 0.0, -view.fx * u / z);
    let j1 = vec3<f32>(0.0, view.fy / z, -view.fy * v / z);
    let scm = M3(sc.r0, sc.r1, sc.r2);
    let js0 = row_times(j0, scm);
    let js1 = row_times(j1, scm);
    let a = dot3(js0, j0) + DILATION;
    let b = dot3(js0, j1);
    let c = dot3(js1, j1) + DILATION;
    let det = a * c - b * b;
    if !(det > 0.0) {
        culled(i);
        return;
    }
    let mx = view.fx * t.x / z + view.cx;
    let my = view.fy * t.y / z + view.cy;
    let mid = 0.5 * (a + c);
    let lambda_max = mid + sqrt(max(mid * mid - det, 0.1));
    let r = ceil(3.0 * sqrt(lambda_max));
    // The CPU's f64 test mx + r > 0 && mx - r < w (and y): with r an integer these are the
    // exact comparisons below (w + r exact in f32 below 2^24).
    let w = f32(view.width);
    let h = f32(view.height);
    if !(mx > -r && mx < w + r && my > -r && my < h + r) {
        culled(i);
        return;
    }
    let opacity = 1.0 / (1.0 + exp(-opacity_logits[i]));
    // View direction and SH colour.
    let d = p - vec3<f32>(view.c0, view.c1, view.c2);
    let len = sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    var n = vec3<f32>(0.0);
    if len > 0.0 {
        n = d / len;
    }
    let basis = sh_basis(view.degree, n);
    let base = i * view.coeffs * 3u;
    var color = vec3<f32>(0.5);
    let count = (view.degree + 1u) * (view.degree + 1u);
    for (var k = 0u; k < count; k++) {
        color.x = color.x + basis[k] * sh[base + k * 3u];
        color.y = color.y + basis[k] * sh[base + k * 3u + 1u];
        color.z = color.z + basis[k] * sh[base + k * 3u + 2u];
    }
    color = max(color, vec3<f32>(0.0));

    var s: Splat;
    s.mean_x = mx;
    s.mean_y = my;
    s.conic_a = c / det;
    s.conic_b = -b / det;
    s.conic_c = a / det;
    s.depth = z;
    s.opacity = opacity;
    s.color_r = color.x;
    s.color_g = color.y;
    s.color_b = color.z;
    s.radius = u32(r);
    // raster/project.rs's pixel_box (there in f64, so a bound on a rounding edge may differ by
    // one): the pixel centres in the ellipse where opacity exp(power) >= ALPHA_MIN = 1/255,
    // with its margins, inside the earlier rule's box (a pixel wider, rounded outwards).
    let reach = log(opacity * 255.0);
    if reach <= 0.0 {
        s.box_x0 = 0;
        s.box_x1 = -1;
        s.box_y0 = 0;
        s.box_y1 = -1;
    } else {
        let sx = sqrt(2.0 * reach * a);
        let sy = sqrt(2.0 * reach * c);
        let wx = sx + 1.0;
        let wy = sy + 1.0;
        var x0 = max(floor(mx - wx - 0.5), -1.0);
        var x1 = min(ceil(mx + wx - 0.5), w);
        var y0 = max(floor(my - wy - 0.5), -1.0);
        var y1 = min(ceil(my + wy - 0.5), h);
        let u = 128.0 * F32_EPSILON * a * s.conic_a + 1e-3;
        // Not NaN and not infinite, nor an opacity within 1% of ALPHA_MIN (the CPU then keeps
        // the earlier box too).
        if u > 0.0 && u < 1e30 && reach >= 0.01 {
            let grow = (1.0 + 0.5 * u) * (1.0 + 1e-4);
            let ex = sx * grow + 0.02;
            let ey = sy * grow + 0.02;
            x0 = max(ceil(mx - ex - 0.5), x0);
            x1 = min(floor(mx + ex - 0.5), x1);
            y0 = max(ceil(my - ey - 0.5), y0);
            y1 = min(floor(my + ey - 0.5), y1);
        }
        s.box_x0 = i32(x0);
        s.box_x1 = i32(x1);
        s.box_y0 = i32(y0);
        s.box_y1 = i32(y1);
    }
    splats[i] = s;
    // Depths of visible splats are >= NEAR_PLANE > 0, whose bits order like the floats.
    depth_keys[i] = bitcast<u32>(z);
    // bin.rs's tile_rect: the radius box's tiles less those the pixel box misses.
    if s.box_x0 > s.box_x1 || s.box_y0 > s.box_y1 {
        rects[i] = vec4<u32>(0u);
        return;
    }
    let xs = tile_span(mx, r, view.tiles_x);
    let ys = tile_span(my, r, view.tiles_y);
    let bx = box_span(s.box_x0, s.box_x1, view.tiles_x);
    let by = box_span(s.box_y0, s.box_y1, view.tiles_y);
    let x0 = max(xs.x, bx.x);
    let y0 = max(ys.x, by.x);
    rects[i] = vec4<u32>(x0, max(min(xs.y, bx.y), x0), y0, max(min(ys.y, by.y), y0));
}
