//! mkkellogg GaussianSplats3D `.ksplat` (read only). Little endian throughout:
//! - a 4096-byte header: version major, minor (u8, 0.1 known), u32 at 4 section
//!   count, u32 at 16 splat count, u16 at 20 compression level (0, 1 or 2), f32 at
//!   36 and 40 the range of 8-bit SH (0 meaning the default -1.5..1.5);
//! - one 1024-byte header per section: u32 at 4 splat count, 8 bucket size, 12
//!   bucket count, f32 at 16 bucket block size, u16 at 20 bytes per bucket, u32 at
//!   24 position range (0: the level's default), 32 full buckets, 36 partially
//!   filled buckets, u16 at 40 SH degree (0 to 2);
//! - then each section's data: the partial buckets' lengths (u32 each), the
//!   buckets' centres (bytes per bucket each, f32x3), then the splats.
//!
//! A splat is centre, linear scale, rotation (w, x, y, z), RGBA u8 (colour =
//! 0.5 + SH_C0 * dc, alpha = sigmoid(opacity)), then SH. Level 0 stores f32
//! (44 bytes before SH); levels 1 and 2 store f16 scales and rotations and u16
//! centres relative to their bucket's centre, (v - range) * half_block / range
//! (24 bytes). SH per splat: 9 values for degree 1 (red's 3, green's, blue's),
//! 15 more for degree 2 (5 per channel), as f32 (level 0), f16 (1) or u8 (2,
//! min + v / 255 * (max - min)). Splats come in bucket order: full buckets of
//! bucket-size splats first, then the partially filled ones.

use anyhow::{Context, Result, ensure};

use super::quant::{alpha_to_logit, color_to_dc, linear_to_log_scale};
use super::{Gaussians, sh_coeffs};

const HEADER: usize = 4096;
const SECTION_HEADER: usize = 1024;
const DEFAULT_SH_HALF_RANGE: f32 = 1.5;

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}
fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// IEEE 754 half to single precision (exact).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = (h >> 10) & 0x1f;
    let frac = (h & 0x3ff) as f32;
    sign * match exp {
        0 => frac * 2f32.powi(-24),
        31 if frac == 0.0 => f32::INFINITY,
        31 => f32::NAN,
        e => (1.0 + frac / 1024.0) * 2f32.powi(e as i32 - 15),
    }
}

/// Per-splat layout of one compression level (the centre comes first).
struct Layout {
    scale: usize,
    rotation: usize,
    color: usize,
    sh: usize,
    sh_value: usize,
}

impl Layout {
    fn of(level: u16) -> Layout {
        if level == 0 {
            Layout { scale: 12, rotation: 24, color: 40, sh: 44, sh_value: 4 }
        } else {
            Layout { scale: 6, rotation: 12, color: 20, sh: 24, sh_value: if level == 1 { 2 } else { 1 } }
        }
    }
    fn bytes_per_splat(&self, sh_degree: u32) -> usize {
        self.sh + sh_values(sh_degree) * self.sh_value
    }
}

/// SH values stored per splat (all three channels, DC excluded).
fn sh_values(degree: u32) -> usize {
    (sh_coeffs(degree) - 1) * 3
}

struct Section<'a> {
    count: usize,
    sh_degree: u32,
    /// Centre of each splat's bucket (levels 1 and 2).
    bucket_centers: Vec<[f32; 3]>,
    position_step: f32,
    position_range: f32,
    splats: &'a [u8],
}

pub fn read(bytes: &[u8]) -> Result<Gaussians> {
    ensure!(bytes.len() >= HEADER, "ksplat header truncated ({} of {HEADER} bytes)", bytes.len());
    let (major, minor) = (bytes[0], bytes[1]);
    ensure!(major == 0 && minor >= 1, "unsupported ksplat version {major}.{minor} (0.1 or later 0.x is read)");
    let section_count = u32_at(bytes, 4) as usize;
    let header_count = u32_at(bytes, 16) as usize;
    let level = u16_at(bytes, 20);
    ensure!(level <= 2, "unknown ksplat compression level {level} (0, 1 or 2)");
    let or_default = |v: f32, d: f32| if v == 0.0 { d } else { v };
    let sh_min = or_default(f32_at(bytes, 36), -DEFAULT_SH_HALF_RANGE);
    let sh_max = or_default(f32_at(bytes, 40), DEFAULT_SH_HALF_RANGE);
    ensure!(sh_min.is_finite() && sh_max.is_finite(), "ksplat SH range {sh_min}..{sh_max} is not finite");
    ensure!(section_count > 0, "ksplat file has no sections");
    let data_start = section_count
        .checked_mul(SECTION_HEADER)
        .and_then(|s| s.checked_add(HEADER))
        .filter(|&e| e <= bytes.len())
        .with_context(|| format!("ksplat section headers ({section_count} sections) run past the end of the file"))?;
    let layout = Layout::of(level);
    let mut at = data_start;
    let mut sections = Vec::with_capacity(section_count);
    for s in 0..section_count {
        let h = &bytes[HEADER + s * SECTION_HEADER..HEADER + (s + 1) * SECTION_HEADER];
        let (section, end) =
            parse_section(bytes, h, at, level, &layout).with_context(|| format!("ksplat section {s}"))?;
        at = end;
        sections.push(section);
    }
    let total: usize = sections.iter().map(|s| s.count).sum();
    ensure!(
        header_count == 0 || header_count == total,
        "ksplat header counts {header_count} splats but its sections hold {total}"
    );
    let sh_degree = sections.iter().map(|s| s.sh_degree).max().unwrap_or(0);
    let k = sh_coeffs(sh_degree);
    let mut g = Gaussians::with_capacity(sh_degree, total);
    let (h16, f32s) = (|b: &[u8], i: usize| f16_to_f32(u16_at(b, i * 2)), |b: &[u8], i: usize| f32_at(b, i * 4));
    for sec in &sections {
        let bps = layout.bytes_per_splat(sec.sh_degree);
        for (i, r) in sec.splats.chunks_exact(bps).enumerate() {
            let float = |base: usize, j: usize| if level == 0 { f32s(&r[base..], j) } else { h16(&r[base..], j) };
            g.means.push(if level == 0 {
                [0, 1, 2].map(|a| f32s(r, a))
            } else {
                let c = sec.bucket_centers[i];
                [0, 1, 2].map(|a| (u16_at(r, a * 2) as f32 - sec.position_range) * sec.position_step + c[a])
            });
            g.log_scales.push([0, 1, 2].map(|a| linear_to_log_scale(float(layout.scale, a))));
            g.rotations.push([0, 1, 2, 3].map(|j| float(layout.rotation, j)));
            let rgba = &r[layout.color..layout.color + 4];
            g.sh.extend(rgba[..3].iter().map(|&c| color_to_dc(c as f64 / 255.0)));
            g.opacity_logits.push(alpha_to_logit(rgba[3] as f64 / 255.0));
            g.sh.resize(g.sh.len() + (k - 1) * 3, 0.0);
            let base = g.sh.len() - k * 3;
            let sh = &r[layout.sh..];
            let value = |j: usize| match level {
                0 => f32s(sh, j),
                1 => h16(sh, j),
                _ => sh_min + sh[j] as f32 / 255.0 * (sh_max - sh_min),
            };
            // Stored channel-major within each band; iceg keeps colour innermost.
            let mut j = 0;
            for (first, len) in [(1, 3), (4, 5)].into_iter().take(sec.sh_degree as usize) {
                for c in 0..3 {
                    for kk in first..first + len {
                        g.sh[base + kk * 3 + c] = value(j);
                        j += 1;
                    }
                }
            }
        }
    }
    Ok(g)
}

/// The section whose data starts at `start`, and where its data ends.
fn parse_section<'a>(
    bytes: &'a [u8],
    h: &[u8],
    start: usize,
    level: u16,
    layout: &Layout,
) -> Result<(Section<'a>, usize)> {
    let count = u32_at(h, 4) as usize;
    let bucket_size = u32_at(h, 8) as usize;
    let bucket_count = u32_at(h, 12) as usize;
    let block_size = f32_at(h, 16);
    let bucket_bytes = u16_at(h, 20) as usize;
    let stored_range = u32_at(h, 24);
    let full_buckets = u32_at(h, 32) as usize;
    let partial_buckets = u32_at(h, 36) as usize;
    let sh_degree = u16_at(h, 40) as u32;
    ensure!(sh_degree <= 2, "SH degree {sh_degree} (ksplat stores 0 to 2)");
    let past_end = || format!("data runs past the end of the file ({} bytes; truncated?)", bytes.len());
    let bucket_storage = bucket_bytes
        .checked_mul(bucket_count)
        .and_then(|b| b.checked_add(partial_buckets.checked_mul(4)?))
        .context("bucket sizes overflow")?;
    let data = start.checked_add(bucket_storage).filter(|&d| d <= bytes.len()).with_context(past_end)?;
    let end = count
        .checked_mul(layout.bytes_per_splat(sh_degree))
        .and_then(|n| n.checked_add(data))
        .filter(|&e| e <= bytes.len())
        .with_context(past_end)?;
    let mut section = Section {
        count,
        sh_degree,
        bucket_centers: Vec::new(),
        position_step: 0.0,
        position_range: 0.0,
        splats: &bytes[data..end],
    };
    if level == 0 {
        return Ok((section, end));
    }
    ensure!(bucket_bytes >= 12, "{bucket_bytes} bytes per bucket cannot hold a centre");
    ensure!(
        full_buckets.checked_add(partial_buckets) == Some(bucket_count),
        "{full_buckets} full and {partial_buckets} partial buckets, but {bucket_count} in all"
    );
    ensure!(block_size.is_finite() && block_size > 0.0, "bucket block size {block_size} is not positive");
    let range = if stored_range == 0 { 32767 } else { stored_range } as f32;
    section.position_range = range;
    section.position_step = block_size / 2.0 / range;
    let partial_lengths = (0..partial_buckets).map(|b| u32_at(bytes, start + b * 4) as usize);
    let lengths: Vec<usize> = std::iter::repeat_n(bucket_size, full_buckets).chain(partial_lengths).collect();
    let held = lengths.iter().try_fold(0usize, |sum, &l| sum.checked_add(l));
    ensure!(held == Some(count), "buckets hold {held:?} splats but the section has {count}");
    let centers = start + partial_buckets * 4;
    section.bucket_centers.reserve(count);
    for (b, &len) in lengths.iter().enumerate() {
        let c = [0, 1, 2].map(|a| f32_at(bytes, centers + b * bucket_bytes + a * 4));
        section.bucket_centers.extend(std::iter::repeat_n(c, len));
    }
    Ok((section, end))
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::splat::{SH_C0, SplatFormat, io::read_bytes};

    /// f32 to half for values a half holds exactly (what the tests use).
    fn f32_to_f16(v: f32) -> u16 {
        if v == 0.0 {
            return 0;
        }
        let b = v.to_bits();
        let sign = ((b >> 16) & 0x8000) as u16;
        let exp = ((b >> 23) & 0xff) as i32 - 127 + 15;
        assert!((1..31).contains(&exp) && b & 0x1fff == 0, "{v} is not exact in f16");
        sign | ((exp as u16) << 10) | ((b >> 13) & 0x3ff) as u16
    }

    struct Splat {
        center: [f32; 3],
        scale: [f32; 3],
        rot: [f32; 4],
        rgba: [u8; 4],
        sh: Vec<f32>,
    }

    fn splats(sh_degree: u32) -> Vec<Splat> {
        (0..5)
            .map(|i| {
                let f = i as f32;
                Splat {
                    center: [f * 0.5 - 1.0, 0.25 * f, 2.0 - f],
                    scale: [0.125, 0.25 * (f + 1.0), 0.5],
                    rot: [0.5, -0.5, 0.5, 0.5],
                    rgba: [10 * i as u8, 128, 255, 200 + i as u8],
                    sh: (0..sh_values(sh_degree)).map(|j| (j as f32 - 12.0) * 0.0625 + 0.03125 * f).collect(),
                }
            })
            .collect()
    }

    fn header(sections: u32, count: u32, level: u16) -> Vec<u8> {
        let mut b = vec![0u8; HEADER];
        b[1] = 1;
        b[4..8].copy_from_slice(&sections.to_le_bytes());
        b[16..20].copy_from_slice(&count.to_le_bytes());
        b[20..22].copy_from_slice(&level.to_le_bytes());
        b[36..40].copy_from_slice(&(-2.0f32).to_le_bytes());
        b[40..44].copy_from_slice(&2.0f32.to_le_bytes());
        b
    }

    /// One level-0 section.
    fn level0(s: &[Splat], sh_degree: u32) -> Vec<u8> {
        let mut b = header(1, s.len() as u32, 0);
        let mut h = vec![0u8; SECTION_HEADER];
        h[4..8].copy_from_slice(&(s.len() as u32).to_le_bytes());
        h[40..42].copy_from_slice(&(sh_degree as u16).to_le_bytes());
        b.extend(h);
        for p in s {
            for v in p.center.iter().chain(&p.scale).chain(&p.rot) {
                b.extend(v.to_le_bytes());
            }
            b.extend(p.rgba);
            for v in &p.sh {
                b.extend(v.to_le_bytes());
            }
        }
        b
    }

    /// One level-1 or level-2 section: buckets of 2 (two full, one partial of 1)
    /// with block size 8, centres quantised exactly (steps of 4 / 32767 hit them
    /// only if the offset is a multiple; the test compares within a step).
    fn level12(s: &[Splat], sh_degree: u32, level: u16) -> Vec<u8> {
        let mut b = header(1, s.len() as u32, level);
        let mut h = vec![0u8; SECTION_HEADER];
        h[4..8].copy_from_slice(&(s.len() as u32).to_le_bytes());
        h[8..12].copy_from_slice(&2u32.to_le_bytes());
        h[12..16].copy_from_slice(&3u32.to_le_bytes());
        h[16..20].copy_from_slice(&8.0f32.to_le_bytes());
        h[20..22].copy_from_slice(&12u16.to_le_bytes());
        h[32..36].copy_from_slice(&2u32.to_le_bytes());
        h[36..40].copy_from_slice(&1u32.to_le_bytes());
        h[40..42].copy_from_slice(&(sh_degree as u16).to_le_bytes());
        b.extend(h);
        b.extend(1u32.to_le_bytes());
        let centers = [[0.0f32, 0.0, 0.0], [1.0, 1.0, 1.0], [-1.0, 2.0, -2.0]];
        for c in centers {
            for v in c {
                b.extend(v.to_le_bytes());
            }
        }
        for (i, p) in s.iter().enumerate() {
            let c = centers[i / 2];
            for (v, c) in p.center.iter().zip(c) {
                let q = ((v - c) * 32767.0 / 4.0).round() + 32767.0;
                b.extend((q as u16).to_le_bytes());
            }
            for v in p.scale.iter().chain(&p.rot) {
                b.extend(f32_to_f16(*v).to_le_bytes());
            }
            b.extend(p.rgba);
            for v in &p.sh {
                if level == 1 {
                    b.extend(f32_to_f16(*v).to_le_bytes());
                } else {
                    b.push(((v + 2.0) / 4.0 * 255.0).round() as u8);
                }
            }
        }
        b
    }

    fn check(g: &Gaussians, s: &[Splat], sh_degree: u32, pos_tol: f32, sh_tol: f32) {
        assert_eq!(g.len(), s.len());
        assert_eq!(g.sh_degree, sh_degree);
        let k = sh_coeffs(sh_degree);
        for (i, p) in s.iter().enumerate() {
            for a in 0..3 {
                assert!((g.means[i][a] - p.center[a]).abs() <= pos_tol, "{i}: {:?} vs {:?}", g.means[i], p.center);
                assert!((g.log_scales[i][a].exp() - p.scale[a]).abs() < 1e-6, "{i}: scale");
            }
            assert_eq!(g.rotations[i], p.rot);
            for c in 0..3 {
                let color = SH_C0 * g.sh[i * k * 3 + c] as f64 + 0.5;
                assert!((color - p.rgba[c] as f64 / 255.0).abs() < 1e-6, "{i}: colour {c}");
            }
            let alpha = 1.0 / (1.0 + (-g.opacity_logits[i] as f64).exp());
            assert!((alpha - p.rgba[3] as f64 / 255.0).abs() < 1e-6);
            // File order: band 1 red's 3, green's 3, blue's 3, then band 2 by channel.
            let mut j = 0;
            for (first, len) in [(1, 3), (4, 5)].into_iter().take(sh_degree as usize) {
                for c in 0..3 {
                    for kk in first..first + len {
                        let got = g.sh[(i * k + kk) * 3 + c];
                        assert!((got - p.sh[j]).abs() <= sh_tol, "{i}: SH {kk}/{c}: {got} vs {}", p.sh[j]);
                        j += 1;
                    }
                }
            }
        }
    }

    #[test]
    fn reads_level_0_with_sh() {
        for degree in [0, 1, 2] {
            let s = splats(degree);
            let (g, f) = read_bytes(&level0(&s, degree), Path::new("synthetic.ksplat")).unwrap();
            assert_eq!(f, SplatFormat::Ksplat);
            check(&g, &s, degree, 0.0, 0.0);
        }
    }

    #[test]
    fn reads_levels_1_and_2_through_buckets() {
        let step = 4.0 / 32767.0;
        let s = splats(2);
        let g = read(&level12(&s, 2, 1)).unwrap();
        check(&g, &s, 2, step, 0.0);
        let g = read(&level12(&s, 2, 2)).unwrap();
        check(&g, &s, 2, step, 4.0 / 255.0 / 2.0 + 1e-6);
    }

    #[test]
    fn malformed_files_are_errors_naming_the_file() {
        let path = Path::new("broken.ksplat");
        let good = level0(&splats(1), 1);
        let err = |bytes: &[u8]| format!("{:#}", read_bytes(bytes, path).unwrap_err());
        for (bytes, want) in [
            (good[..100].to_vec(), "header truncated"),
            (good[..HEADER + 10].to_vec(), "run past the end"),
            (good[..good.len() - 1].to_vec(), "truncated?"),
            (level12(&splats(1), 1, 1)[..HEADER + SECTION_HEADER + 2].to_vec(), "truncated?"),
        ] {
            let e = err(&bytes);
            assert!(e.contains("broken.ksplat") && e.contains(want), "{e}");
        }
        let mut bad = good.clone();
        bad[0] = 3;
        assert!(err(&bad).contains("unsupported ksplat version 3.1"));
        let mut bad = good.clone();
        bad[20] = 7;
        assert!(err(&bad).contains("compression level 7"));
        let mut bad = good.clone();
        bad[16] = 9;
        assert!(err(&bad).contains("counts 9 splats"));
        let mut bad = good.clone();
        bad[HEADER + 40] = 3;
        assert!(err(&bad).contains("SH degree 3"));
        let mut bad = level12(&splats(0), 0, 1);
        bad[HEADER + 32] = 1; // one full bucket fewer: the counts disagree
        assert!(err(&bad).contains("buckets"));
    }

    #[test]
    fn half_floats_decode_exactly() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert!(f16_to_f32(0x7c00).is_infinite() && f16_to_f32(0x7e00).is_nan());
        for v in [0.125f32, -0.75, 3.5, 1024.0] {
            assert_eq!(f16_to_f32(f32_to_f16(v)), v);
        }
    }
}
