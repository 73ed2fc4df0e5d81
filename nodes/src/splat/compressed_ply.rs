//! PlayCanvas / SuperSplat `compressed.ply`, read only. Gaussians come in
//! chunks of 256; element `chunk` holds per-chunk float ranges (position min/max,
//! log-scale min/max, optionally colour min/max), element `vertex` four packed
//! u32 per Gaussian, and an optional element `sh` u8 `f_rest_*` (channel-major,
//! as INRIA). Unpacking:
//! - position, scale: 11/10/11 bits (x high), each a fraction of the chunk range;
//! - colour: 8/8/8/8 bits RGBA (r high); RGB a fraction of the chunk colour
//!   range when present (else 0..1), then dc = (c - 0.5) / SH_C0; alpha -> logit;
//! - rotation: 2 bits index of the largest component (of rot_0..3 = wxyz), then
//!   three 10-bit values of the others in order, each (t - 0.5) * sqrt(2);
//! - SH byte b: t = 0 for 0, 1 for 255, else (b + 0.5) / 256; value (t - 0.5) * 8.

use anyhow::{Context, Result, bail, ensure};

use super::inria::degree_for_rest_count;
use super::ply::PlyFile;
use super::quant::{alpha_to_logit, color_to_dc};
use super::{Gaussians, sh_coeffs};

pub const CHUNK_SIZE: usize = 256;

const CHUNK_RANGES: [&str; 12] = [
    "min_x",
    "min_y",
    "min_z",
    "max_x",
    "max_y",
    "max_z",
    "min_scale_x",
    "min_scale_y",
    "min_scale_z",
    "max_scale_x",
    "max_scale_y",
    "max_scale_z",
];
const CHUNK_COLORS: [&str; 6] = ["min_r", "min_g", "min_b", "max_r", "max_g", "max_b"];
const PACKED: [&str; 4] = ["packed_position", "packed_rotation", "packed_scale", "packed_color"];

fn unorm(v: u32, bits: u32) -> f64 {
    let max = (1u32 << bits) - 1;
    (v & max) as f64 / max as f64
}

fn unpack_11_10_11(v: u32) -> [f64; 3] {
    [unorm(v >> 21, 11), unorm(v >> 11, 10), unorm(v, 11)]
}

fn lerp(a: f32, b: f32, t: f64) -> f32 {
    (a as f64 * (1.0 - t) + b as f64 * t) as f32
}

fn unpack_rotation(v: u32) -> [f32; 4] {
    let scale = std::f64::consts::SQRT_2;
    let abc = [unorm(v >> 20, 10), unorm(v >> 10, 10), unorm(v, 10)].map(|t| (t - 0.5) * scale);
    let m = (1.0 - abc.iter().map(|x| x * x).sum::<f64>()).max(0.0).sqrt();
    let largest = (v >> 30) as usize;
    let mut q = [0f32; 4];
    let mut others = abc.iter();
    for (i, slot) in q.iter_mut().enumerate() {
        *slot = if i == largest { m } else { *others.next().unwrap() } as f32;
    }
    q
}

fn unpack_sh_byte(b: u8) -> f32 {
    let t = match b {
        0 => 0.0,
        255 => 1.0,
        _ => (b as f64 + 0.5) / 256.0,
    };
    ((t - 0.5) * 8.0) as f32
}

pub fn read(ply: &PlyFile) -> Result<Gaussians> {
    let chunk = ply.element("chunk")?.context("compressed PLY has no 'chunk' element")?;
    let vertex = ply.element("vertex")?.context("compressed PLY has no 'vertex' element")?;
    let n = vertex.len();
    ensure!(
        chunk.len() == n.div_ceil(CHUNK_SIZE),
        "compressed PLY has {} chunks for {n} Gaussians; {} expected (one per {CHUNK_SIZE})",
        chunk.len(),
        n.div_ceil(CHUNK_SIZE)
    );
    let ranges = CHUNK_RANGES
        .iter()
        .map(|name| chunk.f32_column(name).with_context(|| format!("compressed PLY chunk lacks '{name}'")))
        .collect::<Result<Vec<_>>>()?;
    let colors = if chunk.has("min_r") {
        Some(
            CHUNK_COLORS
                .iter()
                .map(|name| chunk.f32_column(name).with_context(|| format!("compressed PLY chunk lacks '{name}'")))
                .collect::<Result<Vec<_>>>()?,
        )
    } else {
        None
    };
    let packed = PACKED
        .iter()
        .map(|name| vertex.u32_column(name)?.with_context(|| format!("compressed PLY vertex lacks '{name}'")))
        .collect::<Result<Vec<_>>>()?;

    let (sh_degree, rest) = match ply.element("sh")? {
        None => (0, Vec::new()),
        Some(sh) => {
            ensure!(sh.len() == n, "compressed PLY 'sh' element has {} rows for {n} Gaussians", sh.len());
            let count = sh.decl.properties.len();
            let degree = degree_for_rest_count(count).context("compressed PLY 'sh' element")?;
            let cols = (0..count)
                .map(|j| {
                    let name = format!("f_rest_{j}");
                    let col =
                        sh.column(&name).with_context(|| format!("compressed PLY 'sh' element lacks '{name}'"))?;
                    ensure!(col.ty.is_integer(), "compressed PLY '{name}' must be a byte");
                    Ok((0..n).map(|i| sh.get_f64(col, i) as u8).collect::<Vec<u8>>())
                })
                .collect::<Result<Vec<_>>>()?;
            (degree, cols)
        }
    };
    if ply.header.elements.len() > 3 {
        bail!("compressed PLY has unexpected extra elements");
    }

    let k = sh_coeffs(sh_degree);
    let mut g = Gaussians::with_capacity(sh_degree, n);
    g.sh.resize(n * k * 3, 0.0);
    for i in 0..n {
        let ci = i / CHUNK_SIZE;
        let r = |j: usize| ranges[j][ci];
        let p = unpack_11_10_11(packed[0][i]);
        g.means.push([lerp(r(0), r(3), p[0]), lerp(r(1), r(4), p[1]), lerp(r(2), r(5), p[2])]);
        let s = unpack_11_10_11(packed[2][i]);
        g.log_scales.push([lerp(r(6), r(9), s[0]), lerp(r(7), r(10), s[1]), lerp(r(8), r(11), s[2])]);
        g.rotations.push(unpack_rotation(packed[1][i]));
        let c = packed[3][i];
        let rgba = [unorm(c >> 24, 8), unorm(c >> 16, 8), unorm(c >> 8, 8), unorm(c, 8)];
        for ch in 0..3 {
            let v = match &colors {
                Some(cc) => lerp(cc[ch][ci], cc[ch + 3][ci], rgba[ch]) as f64,
                None => rgba[ch],
            };
            g.sh[i * k * 3 + ch] = color_to_dc(v);
        }
        g.opacity_logits.push(alpha_to_logit(rgba[3]));
        for ch in 0..3 {
            for kk in 1..k {
                g.sh[(i * k + kk) * 3 + ch] = unpack_sh_byte(rest[ch * (k - 1) + kk - 1][i]);
            }
        }
    }
    Ok(g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpacks_fields_at_their_extremes() {
        assert_eq!(unpack_11_10_11(u32::MAX), [1.0, 1.0, 1.0]);
        assert_eq!(unpack_11_10_11(0x7ff << 21), [1.0, 0.0, 0.0]);
        // Largest index 0 (w), the others at their midpoints: identity.
        let mid = 0x200u32; // 512/1023 is just above 0.5
        let q = unpack_rotation((mid << 20) | (mid << 10) | mid);
        assert!((q[0] - 1.0).abs() < 1e-5 && q[1].abs() < 2e-3, "{q:?}");
        assert_eq!(unpack_sh_byte(0), -4.0);
        assert_eq!(unpack_sh_byte(255), 4.0);
    }
}
