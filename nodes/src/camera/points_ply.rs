//! Point clouds stored as PLY (nerfstudio's `ply_file_path`, exported COLMAP points):
//! a `vertex` element with x, y, z and optional red, green, blue.

use std::path::Path;

use anyhow::{Context, Result, ensure};

use super::dataset::Points3D;
use crate::splat::ply::{ElementData, PlyFile, ScalarType};

/// Points of a PLY file. Integer colours are scaled by their type's maximum (255 for uchar),
/// float colours are taken as 0..1 and clamped; without colours points are mid grey.
pub fn read_points_ply(path: &Path) -> Result<Points3D> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read point cloud {}", path.display()))?;
    parse(&bytes).with_context(|| format!("malformed point cloud {}", path.display()))
}

fn parse(bytes: &[u8]) -> Result<Points3D> {
    let ply = PlyFile::parse(bytes)?;
    let vertex = ply.element("vertex")?.context("no 'vertex' element")?;
    let axis = |name: &str| vertex.column(name).with_context(|| format!("vertex has no '{name}' property"));
    let (x, y, z) = (axis("x")?, axis("y")?, axis("z")?);
    let xyz: Vec<[f32; 3]> =
        (0..vertex.len()).map(|i| [vertex.get_f32(x, i), vertex.get_f32(y, i), vertex.get_f32(z, i)]).collect();
    if let Some(i) = xyz.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        anyhow::bail!("vertex {i} has a non-finite position {:?}", xyz[i]);
    }
    let rgb = match (channel(vertex, "red"), channel(vertex, "green"), channel(vertex, "blue")) {
        (Some(r), Some(g), Some(b)) => (0..vertex.len()).map(|i| [r(i), g(i), b(i)]).collect(),
        _ => vec![[0.5; 3]; xyz.len()],
    };
    ensure!(!xyz.is_empty(), "the point cloud is empty");
    Ok(Points3D { xyz, rgb })
}

/// A colour column as a 0..1 reader.
fn channel<'e>(v: &'e ElementData<'_>, name: &str) -> Option<impl Fn(usize) -> f32 + 'e> {
    let col = v.column(name)?;
    let scale = match col.ty {
        ScalarType::U8 | ScalarType::I8 => 1.0 / 255.0,
        ScalarType::U16 | ScalarType::I16 => 1.0 / 65535.0,
        ScalarType::U32 | ScalarType::I32 => 1.0 / u32::MAX as f64,
        ScalarType::F32 | ScalarType::F64 => 1.0,
    };
    Some(move |i| (v.get_f64(col, i) * scale).clamp(0.0, 1.0) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_positions_and_uchar_colours_and_rejects_nan() {
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
            .to_vec();
        for (p, c) in [([1.0f32, 2.0, 3.0], [255u8, 0, 51]), ([-1.0, 0.5, 0.0], [0, 255, 0])] {
            p.iter().for_each(|v| bytes.extend(v.to_le_bytes()));
            bytes.extend(c);
        }
        let pts = parse(&bytes).unwrap();
        assert_eq!(pts.xyz, vec![[1.0, 2.0, 3.0], [-1.0, 0.5, 0.0]]);
        assert_eq!(pts.rgb, vec![[1.0, 0.0, 0.2], [0.0, 1.0, 0.0]]);
        let header_len = bytes.len() - 30;
        bytes[header_len..header_len + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(format!("{:#}", parse(&bytes).unwrap_err()).contains("non-finite"));
        assert!(parse(&bytes[..bytes.len() - 1]).is_err());
    }
}
