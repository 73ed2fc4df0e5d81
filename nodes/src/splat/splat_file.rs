//! antimatter15 `.splat`: no header, 32 bytes per Gaussian, little endian:
//! position f32x3, linear scale f32x3, RGBA u8 (colour = 0.5 + SH_C0 * dc,
//! alpha = sigmoid(opacity)), rotation u8x4 (wxyz, q * 128 + 128).
//!
//! Lossy: only SH degree 0 is kept (higher bands are dropped on write), colour,
//! alpha and rotation are 8-bit, and rotations are normalised. Reading keeps the
//! bytes' values exactly (rotation (b - 128) / 128, un-normalised) and writing
//! maps them back to the same bytes, so a `.splat` read and written again
//! (through any lossless format, e.g. `.ply`) is byte-identical, except for
//! scales with no f32 log-scale whose exp rounds to them: for typical scales
//! (0.001 to 0.3) about two in three, since f32 log-scales are coarser than
//! f32 scales there (those come back within an ulp or two, e.g. 0.1). A
//! `.splat` iceg wrote (scales from log-scales) comes back byte-identical.
//! A `.splat` of zero Gaussians is refused: the empty file it would be reads
//! as broken (as a truncated download would).
//! Writers such as antimatter15's convert.py sort by size and opacity; iceg
//! keeps the Gaussians' order.

use std::io::Write;

use anyhow::{Result, ensure};

use super::quant::{
    alpha_to_logit, color_to_dc, dc_to_color, linear_to_log_scale, log_to_linear_scale, sigmoid, unorm8,
};
use super::{Gaussians, sh_coeffs};

pub const BYTES_PER_SPLAT: usize = 32;

pub fn read(bytes: &[u8]) -> Result<Gaussians> {
    ensure!(!bytes.is_empty(), ".splat file is empty");
    ensure!(
        bytes.len().is_multiple_of(BYTES_PER_SPLAT),
        ".splat file is {} bytes, not a multiple of {BYTES_PER_SPLAT} (truncated or not a .splat file)",
        bytes.len()
    );
    let n = bytes.len() / BYTES_PER_SPLAT;
    let mut g = Gaussians::with_capacity(0, n);
    let f = |r: &[u8], i: usize| f32::from_le_bytes(r[i * 4..i * 4 + 4].try_into().unwrap());
    for r in bytes.chunks_exact(BYTES_PER_SPLAT) {
        g.means.push([f(r, 0), f(r, 1), f(r, 2)]);
        g.log_scales.push([3, 4, 5].map(|j| linear_to_log_scale(f(r, j))));
        g.sh.extend(r[24..27].iter().map(|&c| color_to_dc(c as f64 / 255.0)));
        g.opacity_logits.push(alpha_to_logit(r[27] as f64 / 255.0));
        g.rotations.push([r[28], r[29], r[30], r[31]].map(|b| (b as f32 - 128.0) / 128.0));
    }
    Ok(g)
}

/// Rotation bytes: q * 128 + 128. A quaternion that is already unit length to
/// within 8-bit quantisation (as every one read from a .splat is) is encoded
/// as it is, so reading and writing again gives back the same bytes; any other
/// is normalised first.
pub fn encode_rotation(q: [f32; 4]) -> [u8; 4] {
    let q = q.map(|v| v as f64);
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let representable = q.iter().all(|v| (v * 128.0 + 128.0).round() >= 0.0 && (v * 128.0 + 128.0).round() <= 255.0);
    let s = if representable && (norm - 1.0).abs() <= 2.0 / 128.0 {
        1.0
    } else if norm > 0.0 {
        1.0 / norm
    } else {
        return [255, 128, 128, 128];
    };
    q.map(|v| (v * s * 128.0 + 128.0).round().clamp(0.0, 255.0) as u8)
}

pub fn write(w: &mut dyn Write, g: &Gaussians) -> Result<()> {
    g.check_shapes()?;
    ensure!(!g.is_empty(), "a .splat cannot hold zero Gaussians (the empty file would read as broken); write .ply");
    let k = sh_coeffs(g.sh_degree);
    let mut out = Vec::with_capacity(g.len() * BYTES_PER_SPLAT);
    for i in 0..g.len() {
        for v in g.means[i] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for l in g.log_scales[i] {
            out.extend_from_slice(&log_to_linear_scale(l).to_le_bytes());
        }
        for c in 0..3 {
            out.push(unorm8(dc_to_color(g.sh[i * k * 3 + c])));
        }
        out.push(unorm8(sigmoid(g.opacity_logits[i] as f64)));
        out.extend_from_slice(&encode_rotation(g.rotations[i]));
    }
    w.write_all(&out)?;
    Ok(())
}
