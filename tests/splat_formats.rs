//! Splat file formats on synthetic scenes: round trips, PLY variants written
//! here by hand, and malformed files (which must be errors, never panics).

// Bit fields are spelled out in full, zeros included.
#![allow(clippy::identity_op, clippy::needless_range_loop)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use iceg_nodes::splat::{self, Gaussians, SplatFormat, sh_coeffs};

/// Small deterministic generator (xorshift64*), so no dependency is needed.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (self.next() >> 40) as f32 / (1u64 << 24) as f32 * (hi - lo)
    }
}

fn random_gaussians(n: usize, sh_degree: u32, seed: u64) -> Gaussians {
    let mut r = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let k = sh_coeffs(sh_degree);
    Gaussians {
        sh_degree,
        means: (0..n).map(|_| [r.uniform(-5.0, 5.0), r.uniform(-5.0, 5.0), r.uniform(-5.0, 5.0)]).collect(),
        log_scales: (0..n).map(|_| [r.uniform(-6.0, -1.0), r.uniform(-6.0, -1.0), r.uniform(-6.0, -1.0)]).collect(),
        rotations: (0..n)
            .map(|_| [r.uniform(-1.0, 1.0), r.uniform(-1.0, 1.0), r.uniform(-1.0, 1.0), r.uniform(0.1, 1.0)])
            .collect(),
        opacity_logits: (0..n).map(|_| r.uniform(-4.0, 4.0)).collect(),
        sh: (0..n * k * 3).map(|j| if j % (k * 3) < 3 { r.uniform(-1.5, 1.5) } else { r.uniform(-0.3, 0.3) }).collect(),
    }
}

fn read_bytes(bytes: &[u8], name: &str) -> anyhow::Result<(Gaussians, SplatFormat)> {
    splat::io::read_bytes(bytes, Path::new(name))
}

fn encode(g: &Gaussians, format: SplatFormat) -> Vec<u8> {
    let mut out = Vec::new();
    splat::io::encode(g, format, &mut out).unwrap();
    out
}

/// One Gaussian's properties by INRIA name.
fn inria_values(g: &Gaussians, i: usize) -> Vec<(String, f32)> {
    let k = g.coeffs_per_channel();
    let names = splat::inria::property_names(g.sh_degree);
    let mut vals: Vec<f32> = g.means[i].to_vec();
    vals.extend([0.0; 3]);
    vals.extend_from_slice(&g.sh[i * k * 3..i * k * 3 + 3]);
    for c in 0..3 {
        vals.extend((1..k).map(|kk| g.sh[(i * k + kk) * 3 + c]));
    }
    vals.push(g.opacity_logits[i]);
    vals.extend_from_slice(&g.log_scales[i]);
    vals.extend_from_slice(&g.rotations[i]);
    names.into_iter().zip(vals).collect()
}

#[derive(Clone, Copy, PartialEq)]
enum Enc {
    Ascii,
    Big,
    Little,
}

/// A PLY written by hand: properties in a shuffled order, some as double,
/// extra properties, a `camera` element before and a `face` list element after
/// the vertices.
fn handmade_ply(g: &Gaussians, enc: Enc, seed: u64) -> Vec<u8> {
    let mut r = Rng(seed | 1);
    let mut props: Vec<(String, bool)> =
        splat::inria::property_names(g.sh_degree).into_iter().map(|n| (n, false)).collect();
    props.push(("transform".into(), false));
    props.push(("red".into(), false));
    for i in (1..props.len()).rev() {
        props.swap(i, r.next() as usize % (i + 1));
    }
    // Doubles for about a quarter of the properties; `red` is a uchar.
    for p in props.iter_mut() {
        p.1 = r.next().is_multiple_of(4);
    }
    let format = match enc {
        Enc::Ascii => "ascii",
        Enc::Big => "binary_big_endian",
        Enc::Little => "binary_little_endian",
    };
    let mut h = format!(
        "ply\nformat {format} 1.0\ncomment made by a test\nelement camera 1\nproperty float fov\nproperty list uchar int ids\n"
    );
    writeln!(h, "element vertex {}", g.len()).unwrap();
    for (name, double) in &props {
        let ty = if name == "red" {
            "uchar"
        } else if *double {
            "double"
        } else {
            "float"
        };
        writeln!(h, "property {ty} {name}").unwrap();
    }
    h.push_str("element face 1\nproperty list uchar int vertex_indices\nend_header\n");
    let mut out = h.into_bytes();
    let push_f = |out: &mut Vec<u8>, v: f64, double: bool| match (enc, double) {
        (Enc::Ascii, true) => write!(text_sink(out), "{v:?} ").unwrap(),
        (Enc::Ascii, false) => write!(text_sink(out), "{:?} ", v as f32).unwrap(),
        (Enc::Big, true) => out.extend_from_slice(&v.to_be_bytes()),
        (Enc::Big, false) => out.extend_from_slice(&(v as f32).to_be_bytes()),
        (Enc::Little, true) => out.extend_from_slice(&v.to_le_bytes()),
        (Enc::Little, false) => out.extend_from_slice(&(v as f32).to_le_bytes()),
    };
    let push_list = |out: &mut Vec<u8>, items: &[i32]| {
        if enc == Enc::Ascii {
            let s: Vec<String> = items.iter().map(|i| i.to_string()).collect();
            writeln!(text_sink(out), "{} {}", items.len(), s.join(" ")).unwrap();
        } else {
            out.push(items.len() as u8);
            for &i in items {
                out.extend_from_slice(&if enc == Enc::Big { i.to_be_bytes() } else { i.to_le_bytes() });
            }
        }
    };
    push_f(&mut out, 0.7, false);
    push_list(&mut out, &[1, 2, 3]);
    for i in 0..g.len() {
        let vals = inria_values(g, i);
        for (name, double) in &props {
            match name.as_str() {
                "red" if enc == Enc::Ascii => write!(text_sink(&mut out), "200 ").unwrap(),
                "red" => out.push(200),
                "transform" => push_f(&mut out, 3.5, *double),
                _ => push_f(&mut out, vals.iter().find(|(n, _)| n == name).unwrap().1 as f64, *double),
            }
        }
        if enc == Enc::Ascii {
            out.push(b'\n');
        }
    }
    push_list(&mut out, &[0, 1, 2]);
    out
}

/// Appends formatted text to a byte buffer.
fn text_sink(out: &mut Vec<u8>) -> StringSink<'_> {
    StringSink(out)
}
struct StringSink<'a>(&'a mut Vec<u8>);
impl std::fmt::Write for StringSink<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        self.0.extend_from_slice(s.as_bytes());
        Ok(())
    }
}

#[test]
fn ply_round_trip_is_bit_exact_for_every_sh_degree() {
    for degree in 0..=3 {
        let g = random_gaussians(37, degree, degree as u64 + 10);
        let bytes = encode(&g, SplatFormat::Ply);
        let (back, f) = read_bytes(&bytes, "a.ply").unwrap();
        assert_eq!(f, SplatFormat::Ply);
        assert_eq!(back.sh_degree, degree);
        let bits = |g: &Gaussians| splat_bits(g);
        assert_eq!(bits(&back), bits(&g), "degree {degree}");
        // The writer's header is exactly INRIA's.
        let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap();
        let header = std::str::from_utf8(&bytes[..header_end]).unwrap();
        let props: Vec<&str> = header.lines().filter_map(|l| l.strip_prefix("property float ")).collect();
        assert_eq!(props[..9], ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]);
        assert_eq!(props.len(), 17 + 3 * (sh_coeffs(degree) - 1));
        assert_eq!(
            props[props.len() - 8..],
            ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
        );
        assert!(header.contains("format binary_little_endian 1.0"));
    }
}

fn splat_bits(g: &Gaussians) -> Vec<u32> {
    let mut v: Vec<u32> = Vec::new();
    v.extend(g.means.iter().flatten().map(|x| x.to_bits()));
    v.extend(g.log_scales.iter().flatten().map(|x| x.to_bits()));
    v.extend(g.rotations.iter().flatten().map(|x| x.to_bits()));
    v.extend(g.opacity_logits.iter().map(|x| x.to_bits()));
    v.extend(g.sh.iter().map(|x| x.to_bits()));
    v
}

#[test]
fn f_rest_is_channel_major_in_the_file() {
    let mut g = random_gaussians(1, 1, 3);
    g.sh = vec![0.0; 12];
    g.sh[3 + 1] = 7.0; // coefficient 1, green
    let bytes = encode(&g, SplatFormat::Ply);
    let data = &bytes[bytes.len() - (17 + 9) * 4..];
    let f = |j: usize| f32::from_le_bytes(data[j * 4..j * 4 + 4].try_into().unwrap());
    // x y z nx ny nz dc0 dc1 dc2 | f_rest_0..2 red, 3..5 green: green's first is f_rest_3.
    assert_eq!(f(9 + 3), 7.0);
    assert_eq!((0..9).filter(|&j| f(9 + j) != 0.0).count(), 1);
}

#[test]
fn handmade_plys_read_in_any_encoding_order_and_type() {
    for (seed, enc) in [(1, Enc::Little), (2, Enc::Big), (3, Enc::Ascii)] {
        for degree in [0, 3] {
            let g = random_gaussians(9, degree, seed * 7 + degree as u64);
            let bytes = handmade_ply(&g, enc, seed);
            let (back, f) = read_bytes(&bytes, "hand.ply").unwrap_or_else(|e| panic!("{:?}: {e:#}", seed));
            assert_eq!(f, SplatFormat::Ply);
            // Doubles and ASCII carry the f32 values exactly.
            assert_eq!(splat_bits(&back), splat_bits(&g), "encoding {seed} degree {degree}");
        }
    }
}

#[test]
fn header_count_is_honoured_when_more_records_follow() {
    for (seed, enc) in [(4, Enc::Little), (5, Enc::Big), (6, Enc::Ascii)] {
        let g = random_gaussians(3, 1, seed);
        let mut bytes = handmade_ply(&g, enc, seed);
        // Records past the face element: never looked at.
        bytes.extend_from_slice(&encode(&random_gaussians(5, 1, 99), SplatFormat::Ply));
        let (back, _) = read_bytes(&bytes, "short.ply").unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(splat_bits(&back), splat_bits(&g));
    }
    // The pc_short.ply shape: vertex element last, more vertex bytes than the count.
    let g = random_gaussians(5, 0, 8);
    let full = encode(&g, SplatFormat::Ply);
    let text = String::from_utf8_lossy(&full[..200]).into_owned();
    let patched = text.replacen("element vertex 5", "element vertex 2", 1);
    let mut bytes = patched.into_bytes();
    bytes.extend_from_slice(&full[200..]);
    let (back, _) = read_bytes(&bytes, "short.ply").unwrap();
    assert_eq!(back.means, g.means[..2]);
}

#[test]
fn splat_written_by_iceg_round_trips_through_ply_byte_identically() {
    let g = random_gaussians(50, 2, 21);
    let first = encode(&g, SplatFormat::Splat);
    assert_eq!(first.len(), 50 * 32);
    let (from_splat, f) = read_bytes(&first, "a.splat").unwrap();
    assert_eq!((f, from_splat.sh_degree), (SplatFormat::Splat, 0));
    let ply = encode(&from_splat, SplatFormat::Ply);
    let (from_ply, _) = read_bytes(&ply, "a.ply").unwrap();
    assert_eq!(encode(&from_ply, SplatFormat::Splat), first);
    // And it keeps what .splat can hold: positions exactly, the rest to 8 bits.
    for i in 0..50 {
        assert_eq!(from_splat.means[i], g.means[i]);
        for a in 0..3 {
            assert!((from_splat.log_scales[i][a] - g.log_scales[i][a]).abs() < 1e-5);
            let c = |dc: f32| 0.5 + 0.282_094_8 * dc;
            assert!(
                (c(from_splat.sh[i * 3 + a]).clamp(0.0, 1.0) - c(g.sh[i * 27 + a]).clamp(0.0, 1.0)).abs()
                    <= 0.5 / 255.0 + 1e-6
            );
        }
        let alpha = |l: f32| 1.0 / (1.0 + (-l).exp());
        assert!((alpha(from_splat.opacity_logits[i]) - alpha(g.opacity_logits[i])).abs() <= 0.5 / 255.0 + 1e-6);
        let dot = quat_dot(from_splat.rotations[i], g.rotations[i]);
        assert!(dot > 0.999, "rotation {i}: {dot}");
    }
}

fn quat_dot(a: [f32; 4], b: [f32; 4]) -> f32 {
    let n = |q: [f32; 4]| q.iter().map(|v| v * v).sum::<f32>().sqrt();
    (a.iter().zip(&b).map(|(x, y)| x * y).sum::<f32>() / (n(a) * n(b))).abs()
}

fn assert_close_after_quantisation(g: &Gaussians, back: &Gaussians, what: &str) {
    assert_eq!(back.len(), g.len());
    assert_eq!(back.sh_degree, g.sh_degree);
    let k = g.coeffs_per_channel();
    for i in 0..g.len() {
        for a in 0..3 {
            assert!((back.means[i][a] - g.means[i][a]).abs() <= 0.5 / 4096.0 + 1e-6, "{what}: mean {i}");
            assert!((back.log_scales[i][a] - g.log_scales[i][a]).abs() <= 1.0 / 32.0 + 1e-6, "{what}: scale {i}");
            let d = (back.sh[i * k * 3 + a] - g.sh[i * k * 3 + a]).abs();
            assert!(d <= 0.5 / (0.15 * 255.0) + 1e-5, "{what}: dc {i}: {d}");
        }
        let alpha = |l: f32| 1.0 / (1.0 + (-l).exp());
        assert!(
            (alpha(back.opacity_logits[i]) - alpha(g.opacity_logits[i])).abs() <= 0.5 / 255.0 + 1e-6,
            "{what}: alpha {i}"
        );
        assert!(quat_dot(back.rotations[i], g.rotations[i]) > 0.9995, "{what}: rotation {i}");
        for kk in 1..k {
            for c in 0..3 {
                let (x, y) = (back.sh[(i * k + kk) * 3 + c], g.sh[(i * k + kk) * 3 + c]);
                let bucket = if kk < 4 { 8.0 } else { 16.0 };
                assert!((x - y).abs() <= (bucket / 2.0 + 0.5) / 128.0 + 1e-6, "{what}: sh {i} {kk} {c}: {x} vs {y}");
            }
        }
    }
}

#[test]
fn spz_v3_and_v4_round_trip_within_quantisation() {
    for degree in 0..=3 {
        let g = random_gaussians(40, degree, 30 + degree as u64);
        let v3 = encode(&g, SplatFormat::Spz);
        assert_eq!(v3[..2], [0x1f, 0x8b], "v3 is gzip");
        let (back, f) = read_bytes(&v3, "a.spz").unwrap();
        assert_eq!(f, SplatFormat::Spz);
        assert_close_after_quantisation(&g, &back, &format!("v3 degree {degree}"));

        let mut v4 = Vec::new();
        splat::spz::write(&mut v4, &g, splat::spz::SpzVersion::V4).unwrap();
        assert_eq!(&v4[..4], b"NGSP");
        let (back4, _) = read_bytes(&v4, "a.spz").unwrap();
        assert_eq!(splat_bits(&back4), splat_bits(&back), "v3 and v4 hold the same quantised values");
    }
}

#[test]
fn spz_stores_rub_axes() {
    let mut g = random_gaussians(1, 1, 5);
    g.means = vec![[1.0, 2.0, 3.0]];
    let v3 = encode(&g, SplatFormat::Spz);
    let mut raw = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&v3[..]), &mut raw).unwrap();
    assert_eq!(&raw[..4], b"NGSP");
    let fb = raw[13] as i32;
    let fixed = |j: usize| {
        let o = 16 + j * 3;
        ((i32::from_le_bytes([raw[o], raw[o + 1], raw[o + 2], 0]) << 8) >> 8) as f32 / 2f32.powi(fb)
    };
    // INRIA's RDF (1, 2, 3) is RUB (1, -2, -3).
    assert_eq!([fixed(0), fixed(1), fixed(2)], [1.0, -2.0, -3.0]);
    let (back, _) = read_bytes(&v3, "a.spz").unwrap();
    assert_eq!(back.means, g.means);
}

/// A PlayCanvas compressed PLY built by packing known values.
fn compressed_ply(n: usize, with_sh: bool) -> (Vec<u8>, Vec<[f32; 3]>) {
    let chunks = n.div_ceil(256);
    let mut h = format!("ply\nformat binary_little_endian 1.0\nelement chunk {chunks}\n");
    for p in [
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
    ] {
        writeln!(h, "property float {p}").unwrap();
    }
    writeln!(h, "element vertex {n}").unwrap();
    for p in ["packed_position", "packed_rotation", "packed_scale", "packed_color"] {
        writeln!(h, "property uint {p}").unwrap();
    }
    if with_sh {
        writeln!(h, "element sh {n}").unwrap();
        for j in 0..9 {
            writeln!(h, "property uchar f_rest_{j}").unwrap();
        }
    }
    h.push_str("end_header\n");
    let mut out = h.into_bytes();
    for _ in 0..chunks {
        for v in [-1.0f32, -2.0, -4.0, 1.0, 2.0, 4.0, -5.0, -5.0, -5.0, -1.0, -1.0, -1.0] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    let mut expected = Vec::new();
    for i in 0..n {
        let (px, py, pz) = ((i * 37) % 2048, (i * 11) % 1024, 2047 - (i % 2048));
        let pos = ((px as u32) << 21) | ((py as u32) << 11) | pz as u32;
        let t = |v: usize, max: usize| v as f32 / max as f32;
        expected.push([-1.0 + 2.0 * t(px, 2047), -2.0 + 4.0 * t(py, 1023), -4.0 + 8.0 * t(pz, 2047)]);
        // Largest component w (index 0), the others 0: identity.
        let rot = (0u32 << 30) | (511 << 20) | (511 << 10) | 511;
        let scale = u32::MAX; // max of every range: log-scale -1
        let color = (255u32 << 24) | (0 << 16) | (128 << 8) | 255;
        for v in [pos, rot, scale, color] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    if with_sh {
        for _ in 0..n {
            out.extend_from_slice(&[0, 255, 128, 0, 0, 0, 0, 0, 0]);
        }
    }
    (out, expected)
}

#[test]
fn compressed_ply_unpacks_chunk_ranges() {
    let (bytes, expected) = compressed_ply(300, true);
    let (g, f) = read_bytes(&bytes, "a.compressed.ply").unwrap();
    assert_eq!(f, SplatFormat::CompressedPly);
    assert_eq!((g.len(), g.sh_degree), (300, 1));
    for i in 0..300 {
        for a in 0..3 {
            assert!((g.means[i][a] - expected[i][a]).abs() < 1e-5, "{i}: {:?} vs {:?}", g.means[i], expected[i]);
            assert!((g.log_scales[i][a] + 1.0).abs() < 1e-6);
        }
        assert!(quat_dot(g.rotations[i], [1.0, 0.0, 0.0, 0.0]) > 0.99999);
        let color: Vec<f32> = (0..3).map(|c| 0.5 + 0.282_094_8 * g.sh[i * 12 + c]).collect();
        assert!((color[0] - 1.0).abs() < 1e-5 && color[1].abs() < 1e-5 && (color[2] - 128.0 / 255.0).abs() < 1e-5);
        assert!(g.opacity_logits[i] > 10.0);
        // f_rest_0 = red coefficient 1 (byte 0 -> -4), f_rest_1 = red coefficient 2 (255 -> 4).
        assert_eq!(g.sh[i * 12 + 3], -4.0);
        assert_eq!(g.sh[i * 12 + 6], 4.0);
        assert!((g.sh[i * 12 + 9]).abs() < 0.02);
    }
    // Wrong chunk count for the vertex count.
    let (bytes, _) = compressed_ply(300, false);
    let text = String::from_utf8_lossy(&bytes[..100]).replacen("element chunk 2", "element chunk 1", 1);
    let mut bad = text.into_bytes();
    bad.extend_from_slice(&bytes[100..]);
    let err = format!("{:#}", read_bytes(&bad, "c.ply").unwrap_err());
    assert!(err.contains("chunks") && err.contains("c.ply"), "{err}");
}

/// Every prefix of a file that is not itself a valid file must be an error, and none may panic.
fn assert_truncations_fail(bytes: &[u8], name: &str, valid_prefix: impl Fn(usize) -> bool) {
    let step = (bytes.len() / 400).max(1);
    for cut in (0..bytes.len()).step_by(step).chain([bytes.len() - 1]) {
        let result = std::panic::catch_unwind(|| read_bytes(&bytes[..cut], name).map(|_| ()));
        let result = result.unwrap_or_else(|_| panic!("{name} cut at {cut} of {}: panicked", bytes.len()));
        if !valid_prefix(cut) {
            let err = result.err().unwrap_or_else(|| panic!("{name} cut at {cut} of {}: no error", bytes.len()));
            assert!(format!("{err:#}").contains(name), "{name}: error does not name the file: {err:#}");
        }
    }
}

#[test]
fn truncated_files_are_errors_at_every_offset() {
    let g = random_gaussians(20, 3, 40);
    assert_truncations_fail(&encode(&g, SplatFormat::Ply), "t.ply", |_| false);
    let be = handmade_ply(&g, Enc::Big, 41);
    assert_truncations_fail(&be, "t.ply", |_| false);
    // ASCII cut inside the last number can still parse; stop one line before it.
    let ascii = handmade_ply(&g, Enc::Ascii, 42);
    let last_line = ascii[..ascii.len() - 1].iter().rposition(|&b| b == b'\n').unwrap();
    let last_vertex_line = ascii[..last_line].iter().rposition(|&b| b == b'\n').unwrap();
    assert_truncations_fail(&ascii, "t.ply", |cut| cut > last_vertex_line);
    // Every multiple of 32 bytes is a valid, shorter .splat.
    assert_truncations_fail(&encode(&g, SplatFormat::Splat), "t.splat", |cut| cut % 32 == 0 && cut > 0);
    assert_truncations_fail(&encode(&g, SplatFormat::Spz), "t.spz", |_| false);
    let mut v4 = Vec::new();
    splat::spz::write(&mut v4, &g, splat::spz::SpzVersion::V4).unwrap();
    assert_truncations_fail(&v4, "t.spz", |_| false);
    let (cp, _) = compressed_ply(40, true);
    assert_truncations_fail(&cp, "t.compressed.ply", |_| false);
}

#[test]
fn huge_counts_in_tiny_files_fail_fast() {
    let start = std::time::Instant::now();
    let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nend_header\n\0\0\0\0";
    let err = format!("{:#}", read_bytes(ply, "huge.ply").unwrap_err());
    assert!(err.contains("huge.ply") && err.contains("4000000000"), "{err}");
    let ascii = b"ply\nformat ascii 1.0\nelement vertex 4000000000\nproperty float x\nend_header\n1\n";
    assert!(read_bytes(ascii, "huge.ply").is_err());
    let mut spz = b"NGSP\x03\0\0\0\xff\xff\xff\xff\x03\x0c\0\0".to_vec();
    spz.extend_from_slice(&[0; 64]);
    assert!(format!("{:#}", read_bytes(&spz, "huge.spz").unwrap_err()).contains("more than"));
    let mut v4 = b"NGSP\x04\0\0\0\xff\xff\xff\x7f\0\x0c\0\x05\x20\0\0\0".to_vec();
    v4.extend_from_slice(&[0; 12 + 80]);
    assert!(read_bytes(&v4, "huge.spz").is_err());
    let mut gz = Vec::new();
    {
        use std::io::Write;
        let mut e = flate2::write::GzEncoder::new(&mut gz, flate2::Compression::default());
        e.write_all(b"NGSP\x03\0\0\0\x00\x00\x00\x10\x03\x0c\0\0").unwrap();
        e.finish().unwrap();
    }
    assert!(read_bytes(&gz, "huge.spz").is_err());
    // Nothing above may have tried to allocate or fill gigabytes.
    assert!(start.elapsed().as_secs() < 5);
}

#[test]
fn bad_values_and_layouts_are_clear_errors() {
    let mut g = random_gaussians(3, 0, 50);
    g.means[1][2] = f32::NAN;
    let err = format!("{:#}", read_bytes(&encode(&g, SplatFormat::Ply), "nan.ply").unwrap_err());
    assert!(err.contains("nan.ply") && err.contains("Gaussian 1") && err.contains("not finite"), "{err}");

    let mut g = random_gaussians(3, 0, 51);
    g.log_scales[2][0] = 50.0;
    let err = format!("{:#}", read_bytes(&encode(&g, SplatFormat::Ply), "big.ply").unwrap_err());
    assert!(err.contains("absurd"), "{err}");
    assert!(splat::write(&std::env::temp_dir().join("never.ply"), &g, SplatFormat::Ply).is_err());

    let mut g = random_gaussians(2, 0, 52);
    g.rotations[0] = [0.0; 4];
    assert!(format!("{:#}", read_bytes(&encode(&g, SplatFormat::Ply), "q.ply").unwrap_err()).contains("all zeros"));

    // Ten f_rest properties: no SH degree has that many.
    let g = random_gaussians(2, 1, 53);
    let ply = encode(&g, SplatFormat::Ply);
    let end = ply.windows(11).position(|w| w == b"end_header\n").unwrap();
    let header = String::from_utf8_lossy(&ply[..end]).into_owned();
    let mut bad = header
        .replacen("property float f_rest_8\n", "property float f_rest_8\nproperty float f_rest_9\n", 1)
        .into_bytes();
    bad.extend_from_slice(&ply[end..]);
    bad.extend_from_slice(&[0; 8]);
    let err = format!("{:#}", read_bytes(&bad, "rest.ply").unwrap_err());
    assert!(err.contains("10 f_rest_*"), "{err}");

    // A point cloud, not a splat.
    let cloud = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n0 0 0 1 2 3\n";
    let err = format!("{:#}", read_bytes(cloud, "cloud.ply").unwrap_err());
    assert!(err.contains("point cloud") && err.contains("f_dc_0"), "{err}");

    // Garbage.
    let mut r = Rng(77);
    let garbage: Vec<u8> = (0..1000).map(|_| r.next() as u8).collect();
    for name in ["g.ply", "g.spz", "g.bin"] {
        let err = format!("{:#}", read_bytes(&garbage, name).unwrap_err());
        assert!(err.contains(name) && err.contains("unknown splat format"), "{err}");
    }
    assert!(format!("{:#}", read_bytes(&garbage[..999], "g.splat").unwrap_err()).contains("multiple of 32"));
    let mut fake_ply = b"ply\n".to_vec();
    fake_ply.extend_from_slice(&garbage);
    assert!(read_bytes(&fake_ply, "g.ply").is_err());
    let mut fake_spz = b"NGSP\x03\0\0\0\x04\0\0\0\0\x0c\0\0".to_vec();
    fake_spz.extend_from_slice(&garbage[..40]);
    assert!(read_bytes(&[&[0x1f, 0x8b][..], &garbage[..100]].concat(), "g.spz").is_err());
    let _ = read_bytes(&fake_spz, "g.spz"); // Any result, no panic: raw legacy data has no checksum.
}

#[test]
fn write_is_atomic_and_never_touches_other_files() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.ply");
    let g = random_gaussians(10, 1, 60);
    splat::write(&input, &g, SplatFormat::Ply).unwrap();
    let before = std::fs::read(&input).unwrap();
    let out = dir.path().join("nested/out.spz");
    let (loaded, _) = splat::read(&input).unwrap();
    splat::write(&out, &loaded, SplatFormat::Spz).unwrap();
    assert_eq!(std::fs::read(&input).unwrap(), before);
    // Replacing an existing file goes through a rename; no temporary is left behind.
    splat::write(&out, &loaded, SplatFormat::Splat).unwrap();
    assert_eq!(std::fs::metadata(&out).unwrap().len(), 320);
    let names: Vec<String> = std::fs::read_dir(dir.path().join("nested"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["out.spz"]);
    // A failed write leaves the old file as it was.
    let mut bad = loaded.clone();
    bad.opacity_logits[0] = f32::INFINITY;
    assert!(splat::write(&out, &bad, SplatFormat::Ply).is_err());
    assert_eq!(std::fs::metadata(&out).unwrap().len(), 320);
    assert!(splat::write(&dir.path().join("x.compressed.ply"), &loaded, SplatFormat::CompressedPly).is_err());
    assert!(splat::io::format_for_path(Path::new("x.txt")).is_err());
}

fn iceg(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_iceg")).args(args).output().unwrap()
}

#[test]
fn iceg_info_prints_facts_and_fails_with_exit_codes() {
    let dir = tempfile::tempdir().unwrap();
    let path: PathBuf = dir.path().join("s.ply");
    let mut g = random_gaussians(6, 2, 70);
    g.means[3] = [-9.0, 8.0, 7.5];
    splat::write(&path, &g, SplatFormat::Ply).unwrap();
    let out = iceg(&["info".as_ref(), path.as_os_str(), "--json".as_ref()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["count"], 6);
    assert_eq!(v["sh_degree"], 2);
    assert_eq!(v["format"], "ply");
    assert_eq!(v["bounds"]["min"][0], -9.0);
    assert_eq!(v["bounds"]["max"][1], 8.0);
    let text = iceg(&["info".as_ref(), path.as_os_str()]);
    let text = String::from_utf8(text.stdout).unwrap();
    assert!(text.contains("gaussians   6") && text.contains("sh degree   2"), "{text}");

    let bad = dir.path().join("bad.spz");
    std::fs::write(&bad, b"NGSP\x07").unwrap();
    let out = iceg(&["info".as_ref(), bad.as_os_str()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.spz"));
    assert_eq!(iceg(&["info".as_ref()]).status.code(), Some(2));
}

#[test]
fn corrupted_bytes_never_panic() {
    let g = random_gaussians(12, 2, 80);
    let mut v4 = Vec::new();
    splat::spz::write(&mut v4, &g, splat::spz::SpzVersion::V4).unwrap();
    let files: Vec<(&str, Vec<u8>)> = vec![
        ("c.ply", encode(&g, SplatFormat::Ply)),
        ("c.ply", handmade_ply(&g, Enc::Ascii, 81)),
        ("c.ply", handmade_ply(&g, Enc::Big, 82)),
        ("c.splat", encode(&g, SplatFormat::Splat)),
        ("c.spz", encode(&g, SplatFormat::Spz)),
        ("c.spz", v4),
        ("c.ply", compressed_ply(20, true).0),
    ];
    let mut r = Rng(83);
    for (name, bytes) in &files {
        for _ in 0..300 {
            let mut b = bytes.clone();
            for _ in 0..1 + r.next() % 4 {
                // Bias towards the header, where counts and offsets live.
                let limit = if r.next().is_multiple_of(2) { b.len().min(64) } else { b.len() };
                let at = r.next() as usize % limit;
                b[at] = match r.next() % 3 {
                    0 => 0xff,
                    1 => 0,
                    _ => r.next() as u8,
                };
            }
            let outcome = std::panic::catch_unwind(|| read_bytes(&b, name).map(|_| ()));
            assert!(outcome.is_ok(), "{name}: a corrupted file made the reader panic");
        }
    }
}

#[test]
fn graph_converts_between_formats_with_load_and_save_splat() {
    let dir = tempfile::tempdir().unwrap();
    let g = random_gaussians(8, 1, 90);
    splat::write(&dir.path().join("in.ply"), &g, SplatFormat::Ply).unwrap();
    let graph = dir.path().join("convert.ron");
    std::fs::write(
        &graph,
        r#"(
  nodes: {
    "load": (kind: "load_splat", params: (path: "in.ply")),
    "as_spz": (kind: "save_splat", inputs: { "splat": "load.splat" }, params: (path: "out/scene.spz")),
    "as_splat": (kind: "save_splat", inputs: { "splat": "load.splat" }, params: (path: "out/scene.bin", format: "splat")),
  },
)"#,
    )
    .unwrap();
    let out = iceg(&["run".as_ref(), graph.as_os_str()]);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let (spz, f) = splat::read(&dir.path().join("out/scene.spz")).unwrap();
    assert_eq!(f, SplatFormat::Spz);
    assert_close_after_quantisation(&g, &spz, "graph spz");
    assert_eq!(std::fs::metadata(dir.path().join("out/scene.bin")).unwrap().len(), 8 * 32);

    // An unwritable format is refused before anything runs.
    std::fs::write(
        &graph,
        r#"(nodes: {
    "load": (kind: "load_splat", params: (path: "in.ply")),
    "bad": (kind: "save_splat", inputs: { "splat": "load.splat" }, params: (path: "x.compressed.ply")),
})"#,
    )
    .unwrap();
    let out = iceg(&["run".as_ref(), graph.as_os_str()]);
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not supported"));
}

#[test]
fn empty_scene_is_refused_as_splat_and_leaves_no_file() {
    // An empty .splat is read back as an error, so writing one would produce a
    // file iceg itself rejects; .ply and .spz hold zero Gaussians fine.
    let g = random_gaussians(0, 0, 1);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.splat");
    let err = format!("{:#}", splat::write(&path, &g, SplatFormat::Splat).unwrap_err());
    assert!(err.contains("zero Gaussians") && err.contains("empty.splat"), "{err}");
    assert!(!path.exists(), "a refused write left {}", path.display());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "temp file left behind");
    for (name, format) in [("empty.ply", SplatFormat::Ply), ("empty.spz", SplatFormat::Spz)] {
        splat::write(&dir.path().join(name), &g, format).unwrap();
        let (back, f) = splat::read(&dir.path().join(name)).unwrap();
        assert_eq!((f, back.len()), (format, 0), "{name}");
    }
}

#[cfg(unix)]
#[test]
fn devices_and_pipes_are_refused_before_reading() {
    // /dev/zero would be read until memory runs out; /dev/null stands in for
    // any non-regular file (reading it is harmless, so the test cannot hang).
    let err = format!("{:#}", splat::read(Path::new("/dev/null")).unwrap_err());
    assert!(err.contains("/dev/null") && err.contains("not a regular file"), "{err}");
    let out = iceg(&["info".as_ref(), "/dev/null".as_ref()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a regular file"));
}
