//! The INRIA 3DGS PLY layout: one `vertex` element whose properties are the raw
//! Gaussian parameters, found by name in any order and of any numeric type.
//! Written back as binary little-endian float32 in INRIA's own order, which
//! SuperSplat, Brush, gsplat and the INRIA viewer all read.

use std::io::Write;

use anyhow::{Context, Result, bail, ensure};

use super::ply::{Column, ElementData, PlyFile};
use super::{Gaussians, sh_coeffs};

const REQUIRED: [&str; 14] = [
    "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2",
    "rot_3",
];

/// SH degree for a number of `f_rest_*` properties: 3((d+1)^2 - 1) of them.
pub fn degree_for_rest_count(n: usize) -> Result<u32> {
    match n {
        0 => Ok(0),
        9 => Ok(1),
        24 => Ok(2),
        45 => Ok(3),
        _ => bail!("{n} f_rest_* properties; a splat has 0, 9, 24 or 45 (SH degree 0 to 3)"),
    }
}

pub fn read(ply: &PlyFile) -> Result<Gaussians> {
    let v = ply.element("vertex")?.context("PLY file has no 'vertex' element")?;
    let missing: Vec<&str> = REQUIRED.iter().copied().filter(|n| !v.has(n)).collect();
    if !missing.is_empty() {
        let hint = if v.has("red") && !v.has("f_dc_0") {
            " (this looks like a point cloud with colours, not a Gaussian splat)"
        } else {
            ""
        };
        bail!("PLY vertex element lacks Gaussian properties: {}{hint}", missing.join(", "));
    }
    let rest_count = v.decl.properties.iter().filter(|p| p.name.starts_with("f_rest_")).count();
    let sh_degree = degree_for_rest_count(rest_count)?;
    for j in 0..rest_count {
        ensure!(v.has(&format!("f_rest_{j}")), "PLY has {rest_count} f_rest_* properties but no f_rest_{j}");
    }
    read_vertex(v, sh_degree)
}

fn read_vertex(v: &ElementData, sh_degree: u32) -> Result<Gaussians> {
    let n = v.len();
    let col = |name: &str| v.column(name).with_context(|| format!("missing property '{name}'"));
    let cols = |names: &[&str]| names.iter().map(|name| col(name)).collect::<Result<Vec<_>>>();
    let (pos, scale, rot, opacity) = (
        cols(&["x", "y", "z"])?,
        cols(&["scale_0", "scale_1", "scale_2"])?,
        cols(&["rot_0", "rot_1", "rot_2", "rot_3"])?,
        col("opacity")?,
    );
    // Source column of each SH value in our order (coefficient-major, channel
    // innermost); f_rest is channel-major: red's higher coefficients, then green's, then blue's.
    let k = sh_coeffs(sh_degree);
    let mut sh_cols = Vec::with_capacity(k * 3);
    for kk in 0..k {
        for c in 0..3 {
            sh_cols.push(if kk == 0 {
                col(&format!("f_dc_{c}"))?
            } else {
                col(&format!("f_rest_{}", c * (k - 1) + kk - 1))?
            });
        }
    }
    let mut g = Gaussians::with_capacity(sh_degree, n);
    // Record by record: the file is row-major, so this reads it once, in order.
    for i in 0..n {
        let get = |c: &Column| v.get_f32(*c, i);
        g.means.push([get(&pos[0]), get(&pos[1]), get(&pos[2])]);
        g.log_scales.push([get(&scale[0]), get(&scale[1]), get(&scale[2])]);
        g.rotations.push([get(&rot[0]), get(&rot[1]), get(&rot[2]), get(&rot[3])]);
        g.opacity_logits.push(get(&opacity));
        g.sh.extend(sh_cols.iter().map(get));
    }
    Ok(g)
}

/// INRIA property names in file order for a degree.
pub fn property_names(sh_degree: u32) -> Vec<String> {
    let mut names: Vec<String> =
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].map(String::from).into();
    names.extend((0..3 * (sh_coeffs(sh_degree) - 1)).map(|j| format!("f_rest_{j}")));
    names.extend(["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"].map(String::from));
    names
}

pub fn write(w: &mut dyn Write, g: &Gaussians) -> Result<()> {
    g.check_shapes()?;
    let names = property_names(g.sh_degree);
    let mut header = format!("ply\nformat binary_little_endian 1.0\nelement vertex {}\n", g.len());
    for name in &names {
        header.push_str(&format!("property float {name}\n"));
    }
    header.push_str("end_header\n");
    w.write_all(header.as_bytes())?;

    let k = g.coeffs_per_channel();
    let mut record: Vec<f32> = Vec::with_capacity(names.len());
    let mut bytes: Vec<u8> = Vec::with_capacity(names.len() * 4 * 1024);
    for i in 0..g.len() {
        record.clear();
        record.extend_from_slice(&g.means[i]);
        record.extend_from_slice(&[0.0; 3]);
        let sh = &g.sh[i * k * 3..(i + 1) * k * 3];
        record.extend_from_slice(&sh[..3]);
        for c in 0..3 {
            record.extend((1..k).map(|kk| sh[kk * 3 + c]));
        }
        record.push(g.opacity_logits[i]);
        record.extend_from_slice(&g.log_scales[i]);
        record.extend_from_slice(&g.rotations[i]);
        for x in &record {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        if bytes.len() >= names.len() * 4 * 1024 {
            w.write_all(&bytes)?;
            bytes.clear();
        }
    }
    w.write_all(&bytes)?;
    Ok(())
}
