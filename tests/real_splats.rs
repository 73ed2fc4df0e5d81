//! Real splat files from ../shared/data (see its SOURCES.md): every one loads
//! with the right count and plausible values, the minimal.* fixtures agree,
//! and `iceg info --json` reports them.

#![allow(clippy::needless_range_loop)]

use std::path::Path;
use std::process::Command;

use iceg_nodes::splat::{self, Gaussians, SplatFormat};
mod support;
use support::data_dir;

fn load(rel: &str) -> (Gaussians, SplatFormat) {
    let path = data_dir().join(rel);
    assert!(path.is_file(), "fixture {} is missing", path.display());
    splat::read(&path).unwrap_or_else(|e| panic!("{rel}: {e:#}"))
}

const EXPECTED: [(&str, usize, SplatFormat, u32); 15] = [
    ("splats/lod2_tile_0.ply", 6831, SplatFormat::Ply, 3),
    ("splats/lod3_tile_0.ply", 1971, SplatFormat::Ply, 3),
    ("splats/lod4_tile_0.ply", 489, SplatFormat::Ply, 3),
    ("splats/lod5_tile_0.ply", 111, SplatFormat::Ply, 3),
    ("splats/pc_short.ply", 100, SplatFormat::Ply, 3),
    ("splats/minimal.splat", 4, SplatFormat::Splat, 0),
    ("splats/minimal.ksplat", 4, SplatFormat::Ksplat, 0),
    ("splats/minimal-raw.spz", 4, SplatFormat::Spz, 0),
    ("splats/minimal-v2.spz", 4, SplatFormat::Spz, 0),
    ("splats/minimal-v3.spz", 4, SplatFormat::Spz, 0),
    ("splats/minimal-v4.spz", 4, SplatFormat::Spz, 0),
    ("splats/biker.spz", 152_746, SplatFormat::Spz, 0),
    ("splats/guitar.compressed.ply", 90_854, SplatFormat::CompressedPly, 0),
    ("splats/test.compressed.ply", 64, SplatFormat::CompressedPly, 3),
    ("fruit_drops/fruit_drops_minimal.ply", 4721, SplatFormat::Ply, 3),
];

fn assert_plausible(rel: &str, g: &Gaussians) {
    splat::validate(g).unwrap_or_else(|e| panic!("{rel}: {e:#}"));
    let b = g.bounds().unwrap();
    for a in 0..3 {
        assert!(b.max[a] - b.min[a] < 1e4, "{rel}: bounds {b:?} implausibly large");
    }
    let s = g.stats().unwrap();
    assert!(s.max_scale.max < 1e3 && s.max_scale.min > 0.0, "{rel}: scales {:?}", s.max_scale);
    assert!((0.0..=1.0).contains(&s.opacity.min) && s.opacity.max <= 1.0, "{rel}: opacity {:?}", s.opacity);
    for q in &g.rotations {
        let n: f32 = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!(n > 1e-3, "{rel}: degenerate rotation {q:?}");
    }
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn every_real_splat_loads_with_its_count() {
    for (rel, count, format, degree) in EXPECTED {
        let (g, f) = load(rel);
        assert_eq!(g.len(), count, "{rel}: count");
        assert_eq!(f, format, "{rel}: format");
        assert_eq!(g.sh_degree, degree, "{rel}: SH degree");
        assert_plausible(rel, &g);
    }
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn lod_tiles_have_zero_higher_bands_and_fruit_drops_ignores_its_transform() {
    let (g, _) = load("splats/lod5_tile_0.ply");
    let k = g.coeffs_per_channel();
    let nonzero =
        (0..g.len()).flat_map(|i| (3..k * 3).map(move |j| (i, j))).filter(|&(i, j)| g.sh[i * k * 3 + j] != 0.0).count();
    assert_eq!(nonzero, 0, "SOURCES.md says the higher SH bands of the LoD tiles are zero");
    let (g, _) = load("fruit_drops/fruit_drops_minimal.ply");
    assert!(g.sh.iter().any(|&v| v != 0.0));
}

/// The six minimal fixtures hold one 2x2 grid: positions (-1|0, 0, -1|0),
/// scale 0.1, alpha 230/255, colours (r, g, 0.5) with r, g in {1/3, 2/3}.
#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn minimal_fixtures_decode_to_the_same_four_splats() {
    let (reference, _) = load("splats/minimal.splat");
    let expected_pos = [[-1.0, 0.0, -1.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
    assert_eq!(reference.means, expected_pos);
    // minimal-raw and minimal-v2 were made by hand without spz's RDF -> RUB
    // conversion (see splat/spz.rs), so they decode mirrored in y and z, and
    // their colour bytes hold the colour itself where spz stores
    // 0.5 + 0.15 * dc, so their dc is (colour - 0.5) / 0.15, not / SH_C0.
    for (rel, mirrored) in [
        ("splats/minimal-raw.spz", true),
        ("splats/minimal-v2.spz", true),
        ("splats/minimal-v3.spz", false),
        ("splats/minimal-v4.spz", false),
    ] {
        let (g, _) = load(rel);
        for i in 0..4 {
            let mut p = g.means[i];
            if mirrored {
                p = [p[0], -p[1], -p[2]];
            }
            for a in 0..3 {
                assert!((p[a] - expected_pos[i][a]).abs() < 1e-3, "{rel}: position {i} {p:?}");
            }
            for a in 0..3 {
                let s = g.log_scales[i][a].exp();
                assert!((s - 0.1).abs() < 0.004, "{rel}: scale {s}");
            }
            let alpha = 1.0 / (1.0 + (-g.opacity_logits[i]).exp());
            assert!((alpha - 230.0 / 255.0).abs() < 3e-3, "{rel}: alpha {alpha}");
            let color_scale = if mirrored { 0.15 } else { 0.282_094_8 };
            for c in 0..3 {
                let got = 0.5 + color_scale * g.sh[i * 3 + c];
                let want = 0.5 + 0.282_094_8 * reference.sh[i * 3 + c];
                assert!((got - want).abs() < 0.02, "{rel}: colour {i}/{c}: {got} vs {want}");
            }
            // All are spheres; just check the rotation is a unit quaternion.
            let n: f32 = g.rotations[i].iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 0.02, "{rel}: rotation {:?}", g.rotations[i]);
        }
    }
}

/// minimal.ksplat (compression level 0) holds minimal.splat's four splats: the
/// same f32 positions and scales, the same colour and alpha bytes, and rotations
/// that agree within the .splat's 8-bit quantisation.
#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn ksplat_matches_the_splat_fixture() {
    let (k, format) = load("splats/minimal.ksplat");
    assert_eq!(format, SplatFormat::Ksplat);
    let (s, _) = load("splats/minimal.splat");
    assert_eq!((k.len(), k.sh_degree), (4, 0));
    assert_eq!(k.means, s.means);
    for i in 0..4 {
        for a in 0..3 {
            let (ks, ss) = (k.log_scales[i][a].exp(), s.log_scales[i][a].exp());
            assert!((ks - ss).abs() <= 1e-6 * ss, "splat {i}: scale {ks} vs {ss}");
            assert!((k.sh[i * 3 + a] - s.sh[i * 3 + a]).abs() < 1e-5, "splat {i}: colour {a}");
        }
        assert!((k.opacity_logits[i] - s.opacity_logits[i]).abs() < 1e-5, "splat {i}: opacity");
        let norm = |q: [f32; 4]| {
            let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            q.map(|v| v / n)
        };
        let (kq, sq) = (norm(k.rotations[i]), norm(s.rotations[i]));
        let dot: f32 = kq.iter().zip(&sq).map(|(a, b)| a * b).sum();
        assert!(dot.abs() > 1.0 - 1e-3, "splat {i}: rotation {kq:?} vs {sq:?}");
    }
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn real_files_survive_a_ply_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    for rel in ["splats/lod4_tile_0.ply", "splats/test.compressed.ply", "splats/minimal-v4.spz"] {
        let (g, _) = load(rel);
        let out = dir.path().join("out.ply");
        splat::write(&out, &g, SplatFormat::Ply).unwrap();
        let (back, f) = splat::read(&out).unwrap();
        assert_eq!(f, SplatFormat::Ply);
        assert_eq!(back, g, "{rel}");
    }
    // .splat -> .ply -> .splat keeps every byte of the fixture but the scales'
    // (0.1 has no f32 log-scale whose exp is 0.1 again; see splat/splat_file.rs),
    // and those come back within 2 ulps. A .splat iceg wrote comes back whole.
    let src = data_dir().join("splats/minimal.splat");
    let (g, _) = splat::read(&src).unwrap();
    splat::write(&dir.path().join("m.ply"), &g, SplatFormat::Ply).unwrap();
    let (g2, _) = splat::read(&dir.path().join("m.ply")).unwrap();
    splat::write(&dir.path().join("m.splat"), &g2, SplatFormat::Splat).unwrap();
    let (orig, once) = (std::fs::read(&src).unwrap(), std::fs::read(dir.path().join("m.splat")).unwrap());
    assert_eq!(orig.len(), once.len());
    for (r, (a, b)) in orig.chunks(32).zip(once.chunks(32)).enumerate() {
        assert_eq!(a[..12], b[..12], "record {r}: position");
        assert_eq!(a[24..], b[24..], "record {r}: colour, alpha, rotation");
        for j in 3..6 {
            let f = |x: &[u8]| i64::from(u32::from_le_bytes(x[j * 4..j * 4 + 4].try_into().unwrap()));
            assert!((f(a) - f(b)).abs() <= 2, "record {r}: scale {j}");
        }
    }
    let (g3, _) = splat::read(&dir.path().join("m.splat")).unwrap();
    splat::write(&dir.path().join("m2.ply"), &g3, SplatFormat::Ply).unwrap();
    let (g4, _) = splat::read(&dir.path().join("m2.ply")).unwrap();
    splat::write(&dir.path().join("m2.splat"), &g4, SplatFormat::Splat).unwrap();
    assert_eq!(std::fs::read(dir.path().join("m2.splat")).unwrap(), once);
}

fn info_json(path: &Path) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_iceg")).arg("info").arg(path).arg("--json").output().unwrap();
    assert!(out.status.success(), "iceg info {}: {}", path.display(), String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn iceg_info_json_reports_every_real_splat() {
    for (rel, count, format, degree) in EXPECTED {
        let v = info_json(&data_dir().join(rel));
        assert_eq!(v["count"], count as u64, "{rel}: {v}");
        assert_eq!(v["sh_degree"], degree, "{rel}: {v}");
        assert_eq!(v["format"], format.name(), "{rel}: {v}");
        let min = v["bounds"]["min"].as_array().unwrap();
        let max = v["bounds"]["max"].as_array().unwrap();
        assert!(min.iter().zip(max).all(|(a, b)| a.as_f64().unwrap() <= b.as_f64().unwrap()), "{rel}: {v}");
    }
}

/// biker.spz stands on a ground plane at y = 0 with y up (spz's RUB); read
/// into INRIA's RDF frame it must hang below y = 0, as the PlayCanvas guitar
/// (a PLY, RDF) does.
#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn biker_spz_comes_out_y_down_like_the_ply_scenes() {
    let (biker, _) = load("splats/biker.spz");
    let b = biker.bounds().unwrap();
    assert!(b.max[1] <= 1e-3 && b.min[1] < -3.0, "biker bounds {b:?}");
    let (guitar, _) = load("splats/guitar.compressed.ply");
    let b = guitar.bounds().unwrap();
    assert!(b.max[1] < 0.1 && b.min[1] < -4.0, "guitar bounds {b:?}");
}

/// Written as v4 at Niantic's zstd level, biker.spz comes out about the size
/// Niantic's writer made it (2,242,956 bytes); a fast level gave 2.65 MB.
#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn biker_spz_rewritten_as_v4_is_within_5_percent_of_the_original() {
    const ORIGINAL: f64 = 2_242_956.0;
    let src = data_dir().join("splats/biker.spz");
    assert_eq!(std::fs::metadata(&src).unwrap().len() as f64, ORIGINAL, "the fixture changed");
    let (g, _) = load("splats/biker.spz");
    let mut bytes = Vec::new();
    splat::spz::write(&mut bytes, &g, splat::spz::SpzVersion::V4).unwrap();
    let ratio = bytes.len() as f64 / ORIGINAL;
    eprintln!("biker.spz re-encoded as v4: {} bytes, {ratio:.4} x the original", bytes.len());
    assert!((ratio - 1.0).abs() <= 0.05, "v4 re-encode is {} bytes, {ratio:.3} x the original", bytes.len());
    let back = splat::spz::read(&bytes).unwrap();
    assert_eq!(back.len(), g.len());
    assert_eq!(back.means, g.means, "positions are already on the 12-bit grid, so they come back exactly");
}
