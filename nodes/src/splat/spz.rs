//! Niantic `.spz`. Layouts read:
//! - v2 / v3: one gzip stream holding a 16-byte header ("NGSP", version,
//!   count, SH degree, fractional bits, flags, reserved) and then the attribute
//!   blocks in order positions, alphas, colours, scales, rotations, SH. The same
//!   bytes without gzip ("raw", as some tools wrote them) are read too.
//! - v4: a plain 32-byte header (adds stream count and TOC offset), optional
//!   extension records up to the TOC, a TOC of (compressed, uncompressed) u64
//!   sizes, then one zstd frame per non-empty attribute block, in the same order.
//!
//! Attributes: positions 24-bit signed fixed point with `fractional_bits`;
//! scales u8 as (log + 10) * 16; alpha u8 = sigmoid(opacity) * 255; colour u8 =
//! dc * 0.15 * 255 + 127.5 (spz's own colour scale, not SH_C0); rotations v2 as
//! xyz u8 (w >= 0 derived), v3+ as "smallest three" (2-bit index of the largest
//! xyzw component, three 10-bit sign + magnitude / sqrt(1/2)); SH u8 as
//! 128 + 128 x, coefficient-major with colour innermost.
//!
//! Frame: the spz specification stores RUB axes (x right, y up, z back);
//! INRIA PLY data is RDF (y down, z forward). Reading converts RUB -> RDF and
//! writing RDF -> RUB, as Niantic's own ply <-> spz tools do: y and z are
//! negated, quaternion y and z negated, and the SH coefficients odd in y xor z
//! negated. (The minimal-v3/v4 fixtures, written by Niantic's library from RDF,
//! therefore decode to the same positions as minimal.splat; the hand-made
//! minimal-raw/v2 fixtures skipped that conversion and decode mirrored in z.
//! biker.spz agrees with the spec: its raw y runs from 0 to +3.2, a scene on a
//! ground plane with y up, and converts to the y-down RDF layout the
//! PlayCanvas guitar.compressed.ply also has. Beware that splat-transform 3.x
//! writes spz without the conversion, so its files come in mirrored.)
//!
//! Written as v3 (gzip), which every spz reader accepts; v4 on request. Positions
//! get 12 fractional bits, fewer when a coordinate would not fit 24 bits. The
//! header's antialiasing flag is ignored on read and never set on write.

use std::io::{Read, Write};

use anyhow::{Context, Result, ensure};
use rayon::prelude::*;

use super::quant::{alpha_to_logit, sigmoid, to_u8};
use super::{Gaussians, sh_coeffs};

const MAGIC: &[u8; 4] = b"NGSP";
const LEGACY_HEADER: usize = 16;
const V4_HEADER: usize = 32;
const COLOR_SCALE: f64 = 0.15;
const SQRT1_2: f64 = std::f64::consts::FRAC_1_SQRT_2;
/// Upper bound on how much zstd or gzip can expand data, to reject counts
/// that no file of this size could hold before allocating for them.
const MAX_EXPANSION: u64 = 1100;
/// zstd level for v4 streams: the one Niantic's writer uses (`compressZstd` in
/// load-spz.cc), so iceg's files come out the size of theirs.
const V4_ZSTD_LEVEL: i32 = 12;
/// Fixed-point precision used when writing (~0.25 mm for metre-scale scenes).
const WRITE_FRACTIONAL_BITS: u8 = 12;
/// Quantisation buckets for SH when writing: 5 bits for degree 1, 4 above.
const SH1_BITS: u32 = 5;
const SH_REST_BITS: u32 = 4;

/// Sign of each higher SH basis function (k = 1..15) under the RUB <-> RDF
/// change, y -> -y and z -> -z: -1 where the function is odd in exactly one of them.
const SH_FLIP: [f32; 15] = [-1., -1., 1., -1., 1., 1., -1., 1., -1., 1., -1., -1., 1., -1., 1.];

struct Header {
    version: u32,
    count: usize,
    sh_degree: u32,
    fractional_bits: u8,
}

struct Sizes {
    positions: usize,
    alphas: usize,
    colors: usize,
    scales: usize,
    rotations: usize,
    sh: usize,
}

impl Header {
    fn parse(b: &[u8]) -> Result<Header> {
        ensure!(b.len() >= LEGACY_HEADER, "spz header truncated ({} of {LEGACY_HEADER} bytes)", b.len());
        ensure!(&b[..4] == MAGIC, "not an spz file (no 'NGSP' magic)");
        let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        let version = u32_at(4);
        ensure!((2..=4).contains(&version), "spz version {version} is not supported (iceg reads 2, 3 and 4)");
        let sh_degree = b[12] as u32;
        ensure!(sh_degree <= 3, "spz SH degree {sh_degree} is not supported (iceg handles 0 to 3)");
        let fractional_bits = b[13];
        ensure!(fractional_bits <= 30, "spz fractional bits {fractional_bits} is out of range");
        Ok(Header { version, count: u32_at(8) as usize, sh_degree, fractional_bits })
    }

    fn sizes(&self) -> Sizes {
        let n = self.count;
        Sizes {
            positions: n * 9,
            alphas: n,
            colors: n * 3,
            scales: n * 3,
            rotations: n * if self.version >= 3 { 4 } else { 3 },
            sh: n * (sh_coeffs(self.sh_degree) - 1) * 3,
        }
    }
}

impl Sizes {
    fn list(&self) -> [usize; 6] {
        [self.positions, self.alphas, self.colors, self.scales, self.rotations, self.sh]
    }
    fn total(&self) -> usize {
        self.list().iter().sum()
    }
}

fn check_count(count: usize, file_len: usize) -> Result<()> {
    let limit = (file_len as u64).saturating_mul(MAX_EXPANSION) / 9;
    ensure!((count as u64) <= limit, "spz header claims {count} Gaussians, more than a {file_len}-byte file can hold");
    Ok(())
}

pub fn read(bytes: &[u8]) -> Result<Gaussians> {
    if bytes.starts_with(&[0x1f, 0x8b]) {
        let mut dec = flate2::read::GzDecoder::new(bytes);
        let mut head = [0u8; LEGACY_HEADER];
        dec.read_exact(&mut head).context("spz gzip stream is corrupt or too short for its header")?;
        let h = Header::parse(&head)?;
        ensure!(h.version < 4, "spz version 4 inside gzip is not a valid layout");
        check_count(h.count, bytes.len())?;
        let want = h.sizes().total();
        // Grows only as data really inflates; `take` caps it at what the header needs.
        let mut payload = Vec::new();
        dec.take(want as u64 + 1).read_to_end(&mut payload).context("spz gzip stream is corrupt")?;
        ensure!(payload.len() >= want, "spz data truncated: {} of {want} attribute bytes", payload.len());
        return decode_legacy(&h, &payload);
    }
    let h = Header::parse(bytes)?;
    check_count(h.count, bytes.len())?;
    if h.version >= 4 {
        decode_v4(&h, bytes)
    } else {
        let payload = &bytes[LEGACY_HEADER..];
        let want = h.sizes().total();
        ensure!(payload.len() >= want, "spz data truncated: {} of {want} attribute bytes", payload.len());
        decode_legacy(&h, payload)
    }
}

fn decode_legacy(h: &Header, payload: &[u8]) -> Result<Gaussians> {
    let s = h.sizes();
    let mut blocks = Vec::with_capacity(6);
    let mut at = 0;
    for len in s.list() {
        blocks.push(&payload[at..at + len]);
        at += len;
    }
    decode(h, blocks[0], blocks[1], blocks[2], blocks[3], blocks[4], blocks[5])
}

fn decode_v4(h: &Header, bytes: &[u8]) -> Result<Gaussians> {
    ensure!(bytes.len() >= V4_HEADER, "spz v4 header truncated ({} of {V4_HEADER} bytes)", bytes.len());
    let num_streams = bytes[15] as usize;
    let toc_offset = u32::from_le_bytes(bytes[16..20].try_into().unwrap()) as usize;
    ensure!(toc_offset >= V4_HEADER, "spz v4 TOC offset {toc_offset} points inside the header");
    let s = h.sizes();
    let expected: Vec<usize> = s.list().into_iter().filter(|&n| n > 0).collect();
    ensure!(
        num_streams == expected.len() || h.count == 0,
        "spz v4 file has {num_streams} streams; {} expected for SH degree {}",
        expected.len(),
        h.sh_degree
    );
    let toc_end = toc_offset
        .checked_add(num_streams * 16)
        .filter(|&e| e <= bytes.len())
        .context("spz v4 TOC runs past the end of the file")?;
    let mut at = toc_end;
    let mut streams: Vec<Vec<u8>> = Vec::with_capacity(num_streams);
    for (i, &want) in expected.iter().enumerate().take(num_streams) {
        let e = toc_offset + i * 16;
        let compressed = u64::from_le_bytes(bytes[e..e + 8].try_into().unwrap());
        let uncompressed = u64::from_le_bytes(bytes[e + 8..e + 16].try_into().unwrap());
        ensure!(uncompressed == want as u64, "spz v4 stream {i} holds {uncompressed} bytes; {want} expected");
        let end = (at as u64)
            .checked_add(compressed)
            .filter(|&end| end <= bytes.len() as u64)
            .with_context(|| format!("spz v4 stream {i} runs past the end of the file (truncated?)"))?
            as usize;
        streams.push(unzstd(&bytes[at..end], want).with_context(|| format!("spz v4 stream {i}"))?);
        at = end;
    }
    let mut it = streams.iter().map(Vec::as_slice);
    let mut next = |len: usize| if len == 0 { &[][..] } else { it.next().unwrap_or(&[]) };
    let (p, a, c, sc, r, sh) =
        (next(s.positions), next(s.alphas), next(s.colors), next(s.scales), next(s.rotations), next(s.sh));
    decode(h, p, a, c, sc, r, sh)
}

fn unzstd(frame: &[u8], want: usize) -> Result<Vec<u8>> {
    let dec = zstd::stream::read::Decoder::new(frame).context("bad zstd frame")?;
    let mut out = Vec::new();
    dec.take(want as u64 + 1).read_to_end(&mut out).context("corrupt zstd data")?;
    ensure!(out.len() == want, "zstd stream holds {} bytes; {want} expected", out.len());
    Ok(out)
}

fn decode(
    h: &Header,
    pos: &[u8],
    alpha: &[u8],
    color: &[u8],
    scale: &[u8],
    rot: &[u8],
    sh_bytes: &[u8],
) -> Result<Gaussians> {
    let n = h.count;
    let k = sh_coeffs(h.sh_degree);
    let step = 0.5f64.powi(h.fractional_bits as i32);
    let fixed = |b: &[u8]| ((i32::from_le_bytes([b[0], b[1], b[2], 0]) << 8) >> 8) as f64 * step;
    let mut g = Gaussians::with_capacity(h.sh_degree, n);
    for i in 0..n {
        let p = &pos[i * 9..i * 9 + 9];
        // RUB -> RDF.
        g.means.push([fixed(&p[0..3]) as f32, neg(fixed(&p[3..6]) as f32), neg(fixed(&p[6..9]) as f32)]);
        g.log_scales.push([0, 1, 2].map(|j| (scale[i * 3 + j] as f64 / 16.0 - 10.0) as f32));
        g.opacity_logits.push(alpha_to_logit(alpha[i] as f64 / 255.0));
        let [x, y, z, w] = if h.version >= 3 {
            smallest_three_decode(u32::from_le_bytes(rot[i * 4..i * 4 + 4].try_into().unwrap()))
        } else {
            let v = [0, 1, 2].map(|j| rot[i * 3 + j] as f64 / 127.5 - 1.0);
            [v[0], v[1], v[2], (1.0 - v.iter().map(|c| c * c).sum::<f64>()).max(0.0).sqrt()]
        };
        g.rotations.push([w as f32, x as f32, neg(y as f32), neg(z as f32)]);
        for c in 0..3 {
            g.sh.push(((color[i * 3 + c] as f64 / 255.0 - 0.5) / COLOR_SCALE) as f32);
        }
        for kk in 1..k {
            for c in 0..3 {
                let b = sh_bytes[(i * (k - 1) + kk - 1) * 3 + c];
                let v = (b as f32 - 128.0) / 128.0;
                g.sh.push(if SH_FLIP[kk - 1] < 0.0 { neg(v) } else { v });
            }
        }
    }
    Ok(g)
}

/// Negation that maps 0 to +0, so mirrored zeros print and compare as zeros.
fn neg(v: f32) -> f32 {
    0.0 - v
}

/// xyzw from the packed smallest-three form.
fn smallest_three_decode(mut comp: u32) -> [f64; 4] {
    let largest = (comp >> 30) as usize;
    let mut q = [0f64; 4];
    let mut sum = 0.0;
    for i in (0..4).rev() {
        if i == largest {
            continue;
        }
        let mag = (comp & 511) as f64;
        let neg = (comp >> 9) & 1 == 1;
        comp >>= 10;
        let v = SQRT1_2 * mag / 511.0;
        q[i] = if neg { -v } else { v };
        sum += v * v;
    }
    q[largest] = (1.0 - sum).max(0.0).sqrt();
    q
}

/// Pack a quaternion given as xyzw (normalised here) into smallest-three form.
fn smallest_three_encode(q: [f64; 4]) -> u32 {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let q = if norm > 0.0 { q.map(|v| v / norm) } else { [0.0, 0.0, 0.0, 1.0] };
    let largest = (0..4).fold(0, |best, i| if q[i].abs() > q[best].abs() { i } else { best });
    let flip = q[largest] < 0.0;
    let mut comp = largest as u32;
    for (i, &v) in q.iter().enumerate() {
        if i == largest {
            continue;
        }
        let neg = ((v < 0.0) != flip) as u32;
        let mag = ((v.abs() / SQRT1_2) * 511.0).round().min(511.0) as u32;
        comp = (comp << 10) | (neg << 9) | mag;
    }
    comp
}

fn quantize_sh(x: f32, bits: u32) -> u8 {
    let bucket = 1i32 << (8 - bits);
    let q = ((x as f64 * 128.0).round() + 128.0).clamp(-1e6, 1e6) as i32;
    let q = (q + bucket / 2) / bucket * bucket;
    q.clamp(0, 255) as u8
}

/// Spz's version to write: 3 (gzip, readable everywhere) or 4 (zstd streams).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpzVersion {
    V3,
    V4,
}

/// Largest fractional-bit count (up to 12) that keeps every coordinate within 24 bits.
fn fractional_bits_for(g: &Gaussians) -> Result<u8> {
    let m = g.means.iter().flatten().fold(0f64, |m, &v| m.max((v as f64).abs()));
    let limit = ((1 << 23) - 1) as f64;
    (0..=WRITE_FRACTIONAL_BITS)
        .rev()
        .find(|&fb| (m * (1u32 << fb) as f64).round() <= limit)
        .with_context(|| format!("a coordinate of {m} is too large for spz's 24-bit fixed-point positions"))
}

pub fn write(w: &mut dyn Write, g: &Gaussians, version: SpzVersion) -> Result<()> {
    g.check_shapes()?;
    let n = g.len();
    ensure!(n <= u32::MAX as usize, "{n} Gaussians do not fit an spz count");
    let fb = fractional_bits_for(g)?;
    let k = g.coeffs_per_channel();
    let h = Header {
        version: if version == SpzVersion::V3 { 3 } else { 4 },
        count: n,
        sh_degree: g.sh_degree,
        fractional_bits: fb,
    };
    let s = h.sizes();
    let (mut pos, mut alpha, mut color, mut scale, mut rot, mut sh) = (
        Vec::with_capacity(s.positions),
        Vec::with_capacity(s.alphas),
        Vec::with_capacity(s.colors),
        Vec::with_capacity(s.scales),
        Vec::with_capacity(s.rotations),
        Vec::with_capacity(s.sh),
    );
    let unit = (1u32 << fb) as f64;
    for i in 0..n {
        // RDF -> RUB.
        let [x, y, z] = g.means[i];
        for v in [x as f64, -(y as f64), -(z as f64)] {
            let f = (v * unit).round() as i32;
            pos.extend_from_slice(&f.to_le_bytes()[..3]);
        }
        alpha.push(to_u8(sigmoid(g.opacity_logits[i] as f64) * 255.0));
        for c in 0..3 {
            color.push(to_u8(g.sh[i * k * 3 + c] as f64 * COLOR_SCALE * 255.0 + 127.5));
        }
        for l in g.log_scales[i] {
            scale.push(to_u8((l as f64 + 10.0) * 16.0));
        }
        let [qw, qx, qy, qz] = g.rotations[i].map(|v| v as f64);
        rot.extend_from_slice(&smallest_three_encode([qx, -qy, -qz, qw]).to_le_bytes());
        for kk in 1..k {
            let bits = if kk < 4 { SH1_BITS } else { SH_REST_BITS };
            for c in 0..3 {
                sh.push(quantize_sh(g.sh[(i * k + kk) * 3 + c] * SH_FLIP[kk - 1], bits));
            }
        }
    }
    let blocks = [pos, alpha, color, scale, rot, sh];
    let mut header = Vec::with_capacity(V4_HEADER);
    header.extend_from_slice(MAGIC);
    header.extend_from_slice(&h.version.to_le_bytes());
    header.extend_from_slice(&(n as u32).to_le_bytes());
    header.extend_from_slice(&[h.sh_degree as u8, fb, 0]);
    match version {
        SpzVersion::V3 => {
            header.push(0);
            let mut enc = flate2::write::GzEncoder::new(w, flate2::Compression::fast());
            enc.write_all(&header)?;
            for b in &blocks {
                enc.write_all(b)?;
            }
            enc.finish()?;
        }
        SpzVersion::V4 => {
            // Level 12 is slow (seconds for a large SH block); streams compress independently.
            let frames = blocks
                .par_iter()
                .filter(|b| !b.is_empty())
                .map(|b| zstd::bulk::compress(b, V4_ZSTD_LEVEL).context("zstd compression failed"))
                .collect::<Result<Vec<_>>>()?;
            header.push(frames.len() as u8);
            header.extend_from_slice(&(V4_HEADER as u32).to_le_bytes());
            header.extend_from_slice(&[0u8; 12]);
            for (f, b) in frames.iter().zip(blocks.iter().filter(|b| !b.is_empty())) {
                header.extend_from_slice(&(f.len() as u64).to_le_bytes());
                header.extend_from_slice(&(b.len() as u64).to_le_bytes());
            }
            w.write_all(&header)?;
            for f in &frames {
                w.write_all(f)?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smallest_three_round_trips_within_quantisation() {
        for q in [[0.0, 0.0, 0.0, 1.0], [0.5, -0.5, 0.5, -0.5], [-0.9, 0.1, 0.3, 0.2], [0.0, 1.0, 0.0, 0.0]] {
            let n = q.iter().map(|v: &f64| v * v).sum::<f64>().sqrt();
            let q = q.map(|v| v / n);
            let back = smallest_three_decode(smallest_three_encode(q));
            let dot: f64 = q.iter().zip(&back).map(|(a, b)| a * b).sum();
            assert!(dot.abs() > 1.0 - 1e-5, "{q:?} -> {back:?}");
        }
    }

    #[test]
    fn sh_quantisation_uses_bucket_centres() {
        assert_eq!(quantize_sh(0.0, 5), 128);
        assert_eq!(quantize_sh(0.0, 4), 128);
        assert_eq!(quantize_sh(1.0, 4), 255);
        assert_eq!(quantize_sh(-1.0, 5), 0);
        assert_eq!(quantize_sh(0.1, 4) % 16, 0);
    }

    #[test]
    fn bad_headers_are_errors() {
        assert!(read(b"NGSP").is_err());
        let mut h = b"NGSP\x09\0\0\0\x04\0\0\0\0\x0c\0\0".to_vec();
        assert!(read(&h).unwrap_err().to_string().contains("version 9"));
        h[4] = 3;
        h[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(read(&h).unwrap_err().to_string().contains("more than"));
        h[8..12].copy_from_slice(&1u32.to_le_bytes());
        assert!(read(&h).unwrap_err().to_string().contains("truncated"));
    }
}
