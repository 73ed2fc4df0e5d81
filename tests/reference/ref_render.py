"""An independent reference renderer for 3DGS scenes, in numpy.

Written from the published 3DGS / gsplat conventions (see docs/rasterizer.md),
not from iceg's Rust code, so that `check_render.py` can compare iceg's renders
against it. Per 16x16 tile, vectorised over pixels x Gaussians.
"""
import numpy as np

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396]
C3 = [-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435]
TILE = 16


def sh_color(sh, dirs, degree):
    """sh: [N, K, 3]; dirs: [N, 3] unit vectors from the camera to each Gaussian."""
    x, y, z = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
    out = C0 * sh[:, 0]
    if degree > 0:
        out = out - C1 * y * sh[:, 1] + C1 * z * sh[:, 2] - C1 * x * sh[:, 3]
    if degree > 1:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out = (out + C2[0] * xy * sh[:, 4] + C2[1] * yz * sh[:, 5] + C2[2] * (2 * zz - xx - yy) * sh[:, 6]
               + C2[3] * xz * sh[:, 7] + C2[4] * (xx - yy) * sh[:, 8])
    if degree > 2:
        out = (out + C3[0] * y * (3 * xx - yy) * sh[:, 9] + C3[1] * xy * z * sh[:, 10]
               + C3[2] * y * (4 * zz - xx - yy) * sh[:, 11] + C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[:, 12]
               + C3[4] * x * (4 * zz - xx - yy) * sh[:, 13] + C3[5] * z * (xx - yy) * sh[:, 14]
               + C3[6] * x * (xx - 3 * yy) * sh[:, 15])
    return np.maximum(out + 0.5, 0.0)


def quat_to_rot(q):
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def render(scene, cam, background):
    """scene: dict means [N,3], log_scales [N,3], quats [N,4] wxyz, opacity_logits [N], sh [N,K,3], degree.
    cam: dict R [3,3], t [3] (world to camera, OpenCV), fx, fy, cx, cy, width, height."""
    W, H = cam["width"], cam["height"]
    fx, fy, cx, cy = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
    R, t = cam["R"], cam["t"]
    means = scene["means"]
    pc = means @ R.T + t
    keep = pc[:, 2] >= 0.01
    rot = quat_to_rot(scene["quats"])
    s = np.exp(scene["log_scales"])
    M = rot * s[:, None, :]
    sigma = M @ M.transpose(0, 2, 1)
    sigma_c = R[None] @ sigma @ R.T[None]
    x, y, z = pc[:, 0], pc[:, 1], np.where(keep, pc[:, 2], 1.0)
    tanx, tany = 0.5 * W / fx, 0.5 * H / fy
    u = np.clip(x / z, -(cx / fx + 0.3 * tanx), (W - cx) / fx + 0.3 * tanx)
    v = np.clip(y / z, -(cy / fy + 0.3 * tany), (H - cy) / fy + 0.3 * tany)
    J = np.zeros((len(means), 2, 3))
    J[:, 0, 0] = fx / z
    J[:, 0, 2] = -fx * u / z
    J[:, 1, 1] = fy / z
    J[:, 1, 2] = -fy * v / z
    cov = J @ sigma_c @ J.transpose(0, 2, 1)
    cov[:, 0, 0] += 0.3
    cov[:, 1, 1] += 0.3
    det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
    keep &= det > 0
    det = np.where(keep, det, 1.0)
    ca, cb, cc = cov[:, 1, 1] / det, -cov[:, 0, 1] / det, cov[:, 0, 0] / det
    mx, my = fx * x / z + cx, fy * y / z + cy
    mid = 0.5 * (cov[:, 0, 0] + cov[:, 1, 1])
    lam = mid + np.sqrt(np.maximum(0.1, mid * mid - det))
    radius = np.ceil(3 * np.sqrt(lam))
    gx, gy = (W + TILE - 1) // TILE, (H + TILE - 1) // TILE
    tx0 = np.clip(np.floor((mx - radius) / TILE), 0, gx).astype(int)
    tx1 = np.clip(np.ceil((mx + radius) / TILE), 0, gx).astype(int)
    ty0 = np.clip(np.floor((my - radius) / TILE), 0, gy).astype(int)
    ty1 = np.clip(np.ceil((my + radius) / TILE), 0, gy).astype(int)
    keep &= (tx1 > tx0) & (ty1 > ty0)
    centre = -R.T @ t
    dirs = means - centre
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    color = sh_color(scene["sh"], dirs, scene["degree"])
    opacity = 1 / (1 + np.exp(-scene["opacity_logits"]))
    image = np.zeros((H, W, 3))
    idx_all = np.nonzero(keep)[0]
    for ty in range(gy):
        for tx in range(gx):
            sel = idx_all[(tx0[idx_all] <= tx) & (tx < tx1[idx_all]) & (ty0[idx_all] <= ty) & (ty < ty1[idx_all])]
            sel = sel[np.lexsort((sel, pc[sel, 2]))]
            xs = np.arange(tx * TILE, min(W, (tx + 1) * TILE))
            ys = np.arange(ty * TILE, min(H, (ty + 1) * TILE))
            px, py = np.meshgrid(xs + 0.5, ys + 0.5)
            px, py = px.reshape(-1, 1), py.reshape(-1, 1)
            if len(sel) == 0:
                image[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1] = background
                continue
            dx, dy = mx[sel][None] - px, my[sel][None] - py
            power = -0.5 * (ca[sel] * dx * dx + cc[sel] * dy * dy) - cb[sel] * dx * dy
            alpha = np.minimum(0.99, opacity[sel][None] * np.exp(power))
            alpha = np.where((power > 0) | (alpha < 1 / 255), 0.0, alpha)
            t_incl = np.cumprod(1 - alpha, axis=1)
            alpha = np.where(t_incl < 1e-4, 0.0, alpha)  # T only falls, so this is the stop rule
            t_incl = np.cumprod(1 - alpha, axis=1)
            t_before = np.concatenate([np.ones((len(px), 1)), t_incl[:, :-1]], axis=1)
            w = alpha * t_before
            rgb = w @ color[sel] + t_incl[:, -1:] * np.asarray(background)[None]
            image[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1] = rgb.reshape(len(ys), len(xs), 3)
    return image
