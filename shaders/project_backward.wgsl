// Per-Gaussian backward of the projection and SH colour (raster::project::backward): chains
// the 2D gradient record (d mean2d, d conic, d opacity, d colour) to the raw parameters in
// the host layout of splat::Gaussians. Culled Gaussians (radius 0) get zeros.

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<storage, read> splats: array<Splat>;
@group(0) @binding(2) var<storage, read> grad2d: array<f32>;
@group(0) @binding(3) var<storage, read> means: array<f32>;
@group(0) @binding(4) var<storage, read> log_scales: array<f32>;
@group(0) @binding(5) var<storage, read> rotations: array<f32>;
@group(0) @binding(6) var<storage, read> opacity_logits: array<f32>;
@group(0) @binding(7) var<storage, read> sh: array<f32>;
@group(0) @binding(8) var<storage, read_write> d_means: array<f32>;
@group(0) @binding(9) var<storage, read_write> d_log_scales: array<f32>;
@group(0) @binding(10) var<storage, read_write> d_rotations: array<f32>;
@group(0) @binding(11) var<storage, read_write> d_opacity_logits: array<f32>;
@group(0) @binding(12) var<storage, read_write> d_sh: array<f32>;

const WG: u32 = 64u;
const SH_C0: f32 = 0.28209479177387814;
const SH_C1: f32 = 0.4886025119029199;

// raster::sh::basis.
fn sh_basis(degree: u32, n: vec3<f32>) -> array<f32, 16> {
    var b = array<f32, 16>();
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
    b[4] = 1.0925484305920792 * x * y;
    b[5] = -1.0925484305920792 * y * z;
    b[6] = 0.31539156525252005 * (2.0 * zz - xx - yy);
    b[7] = -1.0925484305920792 * x * z;
    b[8] = 0.5462742152960396 * (xx - yy);
    if degree == 2u {
        return b;
    }
    b[9] = -0.5900435899266435 * y * (3.0 * xx - yy);
    b[10] = 2.890611442640554 * x * y * z;
    b[11] = -0.4570457994644658 * y * (4.0 * zz - xx - yy);
    b[12] = 0.3731763325901154 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
    b[13] = -0.4570457994644658 * x * (4.0 * zz - xx - yy);
    b[14] = 1.445305721320277 * z * (xx - yy);
    b[15] = -0.5900435899266435 * x * (xx - 3.0 * yy);
    return b;
}

// raster::sh::basis_grad: d b_k / d n.
fn sh_basis_grad(degree: u32, n: vec3<f32>) -> array<vec3<f32>, 16> {
    var g = array<vec3<f32>, 16>();
    let x = n.x;
    let y = n.y;
    let z = n.z;
    if degree == 0u {
        return g;
    }
    g[1] = vec3<f32>(0.0, -SH_C1, 0.0);
    g[2] = vec3<f32>(0.0, 0.0, SH_C1);
    g[3] = vec3<f32>(-SH_C1, 0.0, 0.0);
    if degree == 1u {
        return g;
    }
    let xx = x * x;
    let yy = y * y;
    let zz = z * z;
    let c20 = 1.0925484305920792;
    let c21 = -1.0925484305920792;
    let c22 = 0.31539156525252005;
    let c23 = -1.0925484305920792;
    let c24 = 0.5462742152960396;
    g[4] = vec3<f32>(c20 * y, c20 * x, 0.0);
    g[5] = vec3<f32>(0.0, c21 * z, c21 * y);
    g[6] = vec3<f32>(-2.0 * c22 * x, -2.0 * c22 * y, 4.0 * c22 * z);
    g[7] = vec3<f32>(c23 * z, 0.0, c23 * x);
    g[8] = vec3<f32>(2.0 * c24 * x, -2.0 * c24 * y, 0.0);
    if degree == 2u {
        return g;
    }
    let c30 = -0.5900435899266435;
    let c31 = 2.890611442640554;
    let c32 = -0.4570457994644658;
    let c33 = 0.3731763325901154;
    let c34 = -0.4570457994644658;
    let c35 = 1.445305721320277;
    let c36 = -0.5900435899266435;
    g[9] = vec3<f32>(c30 * 6.0 * x * y, c30 * (3.0 * xx - 3.0 * yy), 0.0);
    g[10] = vec3<f32>(c31 * y * z, c31 * x * z, c31 * x * y);
    g[11] = vec3<f32>(-2.0 * c32 * x * y, c32 * (4.0 * zz - xx - 3.0 * yy), 8.0 * c32 * y * z);
    g[12] = vec3<f32>(-6.0 * c33 * x * z, -6.0 * c33 * y * z, c33 * (6.0 * zz - 3.0 * xx - 3.0 * yy));
    g[13] = vec3<f32>(c34 * (4.0 * zz - 3.0 * xx - yy), -2.0 * c34 * x * y, 8.0 * c34 * x * z);
    g[14] = vec3<f32>(2.0 * c35 * x * z, -2.0 * c35 * y * z, c35 * (xx - yy));
    g[15] = vec3<f32>(c36 * (3.0 * xx - 3.0 * yy), -6.0 * c36 * x * y, 0.0);
    return g;
}

// Rotation matrix of a unit quaternion (w, x, y, z), as project.rs quat_to_rot.
fn quat_to_rot(q: vec4<f32>) -> mat3x3<f32> {
    let w = q.x;
    let x = q.y;
    let y = q.z;
    let z = q.w;
    let r0 = vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y));
    let r1 = vec3<f32>(2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x));
    let r2 = vec3<f32>(2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y));
    return transpose(mat3x3<f32>(r0, r1, r2));
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if i >= view.count || splats[i].radius == 0u {
        return; // outputs start zeroed
    }
    let g0 = i * 9u;
    let v_mean2d = vec2<f32>(grad2d[g0], grad2d[g0 + 1u]);
    let v_conic = vec3<f32>(grad2d[g0 + 2u], grad2d[g0 + 3u], grad2d[g0 + 4u]);
    let v_opacity = grad2d[g0 + 5u];
    let v_color = vec3<f32>(grad2d[g0 + 6u], grad2d[g0 + 7u], grad2d[g0 + 8u]);

    // World-to-camera rotation (rows r0, r1, r2 in the view).
    let wr = transpose(mat3x3<f32>(
        vec3<f32>(view.r00, view.r01, view.r02),
        vec3<f32>(view.r10, view.r11, view.r12),
        vec3<f32>(view.r20, view.r21, view.r22)));
    let p = vec3<f32>(means[i * 3u], means[i * 3u + 1u], means[i * 3u + 2u]);
    let t = wr * p + vec3<f32>(view.t0, view.t1, view.t2);
    let x = t.x;
    let y = t.y;
    let z = t.z;

    let q = vec4<f32>(rotations[i * 4u], rotations[i * 4u + 1u], rotations[i * 4u + 2u], rotations[i * 4u + 3u]);
    let q_norm = sqrt(dot(q, q));
    let qn = q / q_norm;
    let rq = quat_to_rot(qn);
    let scale = exp(vec3<f32>(log_scales[i * 3u], log_scales[i * 3u + 1u], log_scales[i * 3u + 2u]));
    let m = mat3x3<f32>(rq[0] * scale.x, rq[1] * scale.y, rq[2] * scale.z);
    let sigma_cam = wr * (m * transpose(m)) * transpose(wr);

    var u = x / z;
    var v = y / z;
    var clamped_u = false;
    var clamped_v = false;
    if u < -view.lim_x_neg {
        u = -view.lim_x_neg;
        clamped_u = true;
    } else if u > view.lim_x_pos {
        u = view.lim_x_pos;
        clamped_u = true;
    }
    if v < -view.lim_y_neg {
        v = -view.lim_y_neg;
        clamped_v = true;
    } else if v > view.lim_y_pos {
        v = view.lim_y_pos;
        clamped_v = true;
    }
    let fx = view.fx;
    let fy = view.fy;
    // J (2x3) as WGSL mat3x2: three columns of two rows.
    let j = mat3x2<f32>(vec2<f32>(fx / z, 0.0), vec2<f32>(0.0, fy / z), vec2<f32>(-fx * u / z, -fy * v / z));
    let j0 = vec3<f32>(j[0].x, j[1].x, j[2].x);
    let j1 = vec3<f32>(j[0].y, j[1].y, j[2].y);
    let ca = dot(sigma_cam * j0, j0) + DILATION;
    let cb = dot(sigma_cam * j0, j1);
    let cc = dot(sigma_cam * j1, j1) + DILATION;

    // Colour through SH and the view direction.
    let center = vec3<f32>(view.c0, view.c1, view.c2);
    let d = p - center;
    let len = sqrt(dot(d, d));
    var n = vec3<f32>(0.0);
    if len > 0.0 {
        n = d / len;
    }
    let degree = view.degree;
    let count = (degree + 1u) * (degree + 1u);
    let k_all = view.coeffs;
    let base = i * k_all * 3u;
    let bas = sh_basis(degree, n);
    var raw = vec3<f32>(0.5);
    for (var k = 0u; k < count; k++) {
        raw += bas[k] * vec3<f32>(sh[base + k * 3u], sh[base + k * 3u + 1u], sh[base + k * 3u + 2u]);
    }
    let v_raw = select(vec3<f32>(0.0), v_color, raw > vec3<f32>(0.0));
    for (var k = 0u; k < count; k++) {
        d_sh[base + k * 3u] = bas[k] * v_raw.x;
        d_sh[base + k * 3u + 1u] = bas[k] * v_raw.y;
        d_sh[base + k * 3u + 2u] = bas[k] * v_raw.z;
    }
    var v_mean = vec3<f32>(0.0);
    if degree > 0u && len > 0.0 {
        let dbas = sh_basis_grad(degree, n);
        var v_n = vec3<f32>(0.0);
        for (var k = 1u; k < count; k++) {
            let s = dot(v_raw, vec3<f32>(sh[base + k * 3u], sh[base + k * 3u + 1u], sh[base + k * 3u + 2u]));
            v_n += s * dbas[k];
        }
        v_mean = (v_n - n * dot(n, v_n)) / len;
    }

    // Opacity through the sigmoid.
    let o = 1.0 / (1.0 + exp(-opacity_logits[i]));
    d_opacity_logits[i] = v_opacity * o * (1.0 - o);

    // Mean2d.
    var v_t = vec3<f32>(v_mean2d.x * fx / z, v_mean2d.y * fy / z, 0.0);
    v_t.z -= (v_mean2d.x * fx * x + v_mean2d.y * fy * y) / (z * z);

    // Conic -> cov2d: V_cov = -Q V_Q Q.
    let det = ca * cc - cb * cb;
    let qm = mat2x2<f32>(vec2<f32>(cc / det, -cb / det), vec2<f32>(-cb / det, ca / det));
    let vq = mat2x2<f32>(vec2<f32>(v_conic.x, 0.5 * v_conic.y), vec2<f32>(0.5 * v_conic.y, v_conic.z));
    let v_cov = (qm * vq * qm) * -1.0;

    // cov2d = J Sc J^T: V_Sc = J^T V J, V_J = 2 V J Sc.
    let v_sc = transpose(j) * v_cov * j;
    let v_j = 2.0 * (v_cov * j * sigma_cam); // mat3x2: v_j[col][row]
    let z2 = z * z;
    v_t.z -= v_j[0].x * fx / z2 + v_j[1].y * fy / z2;
    v_t.z += v_j[2].x * fx * u / z2 + v_j[2].y * fy * v / z2;
    if !clamped_u {
        v_t.x -= v_j[2].x * fx / z2;
        v_t.z += v_j[2].x * fx * x / (z2 * z);
    }
    if !clamped_v {
        v_t.y -= v_j[2].y * fy / z2;
        v_t.z += v_j[2].y * fy * y / (z2 * z);
    }
    v_mean += transpose(wr) * v_t;
    d_means[i * 3u] = v_mean.x;
    d_means[i * 3u + 1u] = v_mean.y;
    d_means[i * 3u + 2u] = v_mean.z;

    // Sc = W Sigma W^T; Sigma = M M^T; M = R diag(s).
    let v_sigma = transpose(wr) * v_sc * wr;
    let v_m = (v_sigma + transpose(v_sigma)) * m;
    d_log_scales[i * 3u] = dot(v_m[0], rq[0]) * scale.x;
    d_log_scales[i * 3u + 1u] = dot(v_m[1], rq[1]) * scale.y;
    d_log_scales[i * 3u + 2u] = dot(v_m[2], rq[2]) * scale.z;
    let vr = mat3x3<f32>(v_m[0] * scale.x, v_m[1] * scale.y, v_m[2] * scale.z);
    // r(a, b) = V_R[row a][col b].
    let r00 = vr[0].x;
    let r01 = vr[1].x;
    let r02 = vr[2].x;
    let r10 = vr[0].y;
    let r11 = vr[1].y;
    let r12 = vr[2].y;
    let r20 = vr[0].z;
    let r21 = vr[1].z;
    let r22 = vr[2].z;
    let qw = qn.x;
    let qx = qn.y;
    let qy = qn.z;
    let qz = qn.w;
    let v_qn = vec4<f32>(
        2.0 * (-qz * r01 + qy * r02 + qz * r10 - qx * r12 - qy * r20 + qx * r21),
        2.0 * (qy * r01 + qz * r02 + qy * r10 - 2.0 * qx * r11 - qw * r12 + qz * r20 + qw * r21 - 2.0 * qx * r22),
        2.0 * (-2.0 * qy * r00 + qx * r01 + qw * r02 + qx * r10 + qz * r12 - qw * r20 + qz * r21 - 2.0 * qy * r22),
        2.0 * (-2.0 * qz * r00 - qw * r01 + qx * r02 + qw * r10 - 2.0 * qz * r11 + qy * r12 + qx * r20 + qy * r21));
    let v_q = (v_qn - qn * dot(qn, v_qn)) / q_norm;
    d_rotations[i * 4u] = v_q.x;
    d_rotations[i * 4u + 1u] = v_q.y;
    d_rotations[i * 4u + 2u] = v_q.z;
    d_rotations[i * 4u + 3u] = v_q.w;
}
