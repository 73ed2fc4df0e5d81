"""Compare `iceg render` against the independent numpy reference renderer.

Random scenes (SH degrees 0 to 3) are written as INRIA .ply files with a
transforms.json of orbit cameras; iceg renders them to .npy and each view must
match the reference at PSNR above the threshold. Usage:
    python3 tests/reference/check_render.py path/to/iceg [--min-psnr 45]
Exits non-zero on any mismatch.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from ref_render import render  # noqa: E402


def random_scene(rng, n, degree):
    k = (degree + 1) ** 2
    sh = np.zeros((n, k, 3))
    sh[:, 0] = rng.normal(0, 1.0, (n, 3))
    if k > 1:
        sh[:, 1:] = rng.normal(0, 0.25, (n, k - 1, 3))
    return {
        "means": rng.uniform(-1, 1, (n, 3)),
        "log_scales": np.log(rng.uniform(0.02, 0.25, (n, 3))),
        "quats": rng.normal(0, 1, (n, 4)),
        "opacity_logits": rng.uniform(-2, 4, n),
        "sh": sh,
        "degree": degree,
    }


def write_ply(path, scene):
    n, k = scene["sh"].shape[:2]
    props = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    props += [f"f_rest_{i}" for i in range(3 * (k - 1))]
    props += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    rest = scene["sh"][:, 1:].transpose(0, 2, 1).reshape(n, -1)  # channel-major
    cols = [scene["means"], np.zeros((n, 3)), scene["sh"][:, 0], rest,
            scene["opacity_logits"][:, None], scene["log_scales"], scene["quats"]]
    data = np.concatenate(cols, axis=1).astype("<f4")
    header = "ply\nformat binary_little_endian 1.0\nelement vertex %d\n" % n
    header += "".join(f"property float {p}\n" for p in props) + "end_header\n"
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(data.tobytes())
    # The reference renders what the file holds (float32), not the float64 originals.
    stored = data.astype(np.float64)
    out = dict(scene)
    out["means"], out["sh"] = stored[:, 0:3], scene["sh"].copy()
    out["sh"][:, 0] = stored[:, 6:9]
    out["sh"][:, 1:] = stored[:, 9:9 + 3 * (k - 1)].reshape(n, 3, k - 1).transpose(0, 2, 1)
    o = 9 + 3 * (k - 1)
    out["opacity_logits"], out["log_scales"], out["quats"] = stored[:, o], stored[:, o + 1:o + 4], stored[:, o + 4:o + 8]
    return out


def look_at_gl(position):
    z = position / np.linalg.norm(position)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = x, y, z, position
    return c2w


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("iceg")
    ap.add_argument("--min-psnr", type=float, default=45.0)
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args()
    W, H, f = 100, 76, 90.0
    worst = np.inf
    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            degree = seed % 4
            scene = write_ply(os.path.join(tmp, f"s{seed}.ply"), random_scene(rng, 300, degree))
            frames = []
            for i, angle in enumerate(np.linspace(0, 2 * np.pi, 3, endpoint=False) + 0.3 * seed):
                pos = np.array([3.5 * np.sin(angle), 1.2 * np.cos(1.7 * angle), 3.5 * np.cos(angle)])
                frames.append({"file_path": f"./v{i}", "transform_matrix": look_at_gl(pos).tolist()})
            meta = {"fl_x": f, "fl_y": f * 1.05, "cx": W / 2, "cy": H / 2, "w": W, "h": H, "frames": frames}
            tj = os.path.join(tmp, f"s{seed}.json")
            with open(tj, "w") as fh:
                json.dump(meta, fh)
            bg = rng.uniform(0, 1, 3)
            out = os.path.join(tmp, f"out{seed}")
            cmd = [args.iceg, "render", os.path.join(tmp, f"s{seed}.ply"), "--cameras", tj, "--out", out,
                   "--npy", "--background", ",".join(f"{v:.6f}" for v in bg)]
            subprocess.run(cmd, check=True)
            bg = np.array([float(f"{v:.6f}") for v in bg])
            for i, fr in enumerate(frames):
                c2w = fr["transform_matrix"] @ np.diag([1.0, -1.0, -1.0, 1.0])
                w2c = np.linalg.inv(c2w)
                cam = {"R": w2c[:3, :3], "t": w2c[:3, 3], "fx": f, "fy": f * 1.05, "cx": W / 2, "cy": H / 2,
                       "width": W, "height": H}
                ref = render(scene, cam, bg)
                got = np.load(os.path.join(out, f"v{i}.npy")).astype(np.float64)
                assert got.shape == ref.shape, (got.shape, ref.shape)
                covered = np.mean(np.abs(ref - bg).max(axis=2) > 0.05)
                assert covered > 0.2, f"scene {seed} view {i} covers only {covered:.0%} of the image"
                mse = np.mean((got - ref) ** 2)
                psnr = np.inf if mse == 0 else 10 * np.log10(1.0 / mse)
                worst = min(worst, psnr)
                status = "ok" if psnr >= args.min_psnr else "FAIL"
                failures += status == "FAIL"
                print(f"seed {seed} (SH {degree}) view {i}: PSNR {psnr:.1f} dB {status}")
    print(f"worst PSNR {worst:.1f} dB (threshold {args.min_psnr})")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
