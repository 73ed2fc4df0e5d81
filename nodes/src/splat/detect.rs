//! Which splat format a file is: by its magic bytes and header first, by its
//! extension only where the format has no magic (.splat, .ksplat).

use std::path::Path;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::ply;

/// A splat file format iceg reads (and, except `CompressedPly` and `Ksplat`, writes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SplatFormat {
    /// INRIA 3DGS layout PLY (float properties x, f_dc_*, f_rest_*, opacity, scale_*, rot_*).
    Ply,
    /// antimatter15 `.splat`: 32 bytes per Gaussian, SH degree 0, 8-bit colour and rotation.
    Splat,
    /// Niantic `.spz` (v2/v3 gzip, v4 zstd streams).
    Spz,
    /// PlayCanvas / SuperSplat `compressed.ply` (256-Gaussian chunks, packed u32 fields).
    CompressedPly,
    /// mkkellogg GaussianSplats3D `.ksplat` (read only; compression levels 0 to 2, SH up to degree 2).
    Ksplat,
}

impl SplatFormat {
    pub const ALL: [SplatFormat; 5] =
        [SplatFormat::Ply, SplatFormat::Splat, SplatFormat::Spz, SplatFormat::CompressedPly, SplatFormat::Ksplat];

    /// Name as used in params and `iceg info --json`.
    pub fn name(self) -> &'static str {
        match self {
            SplatFormat::Ply => "ply",
            SplatFormat::Splat => "splat",
            SplatFormat::Spz => "spz",
            SplatFormat::CompressedPly => "compressed_ply",
            SplatFormat::Ksplat => "ksplat",
        }
    }

    pub fn description(self) -> &'static str {
        match self {
            SplatFormat::Ply => "INRIA 3DGS PLY",
            SplatFormat::Splat => "antimatter15 .splat",
            SplatFormat::Spz => "Niantic SPZ",
            SplatFormat::CompressedPly => "PlayCanvas compressed PLY",
            SplatFormat::Ksplat => "mkkellogg GaussianSplats3D .ksplat",
        }
    }

    pub fn can_write(self) -> bool {
        !matches!(self, SplatFormat::CompressedPly | SplatFormat::Ksplat)
    }

    /// The format a path's name asks for when writing (`.compressed.ply` before `.ply`).
    pub fn from_extension(path: &Path) -> Option<SplatFormat> {
        let name = path.file_name()?.to_str()?.to_ascii_lowercase();
        if name.ends_with(".compressed.ply") {
            Some(SplatFormat::CompressedPly)
        } else if name.ends_with(".ply") {
            Some(SplatFormat::Ply)
        } else if name.ends_with(".splat") {
            Some(SplatFormat::Splat)
        } else if name.ends_with(".spz") {
            Some(SplatFormat::Spz)
        } else if name.ends_with(".ksplat") {
            Some(SplatFormat::Ksplat)
        } else {
            None
        }
    }
}

impl std::fmt::Display for SplatFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Decide the format of file contents; `path` is consulted only for `.splat`
/// (no magic) and to name formats iceg recognises but cannot read.
pub fn detect(bytes: &[u8], path: &Path) -> Result<SplatFormat> {
    if ply::has_magic(bytes) {
        let header = ply::parse_header(bytes)?;
        let compressed = header.elements.iter().any(|e| e.name == "chunk")
            && header
                .elements
                .iter()
                .any(|e| e.name == "vertex" && e.properties.iter().any(|p| p.name == "packed_position"));
        return Ok(if compressed { SplatFormat::CompressedPly } else { SplatFormat::Ply });
    }
    if bytes.starts_with(b"NGSP") || bytes.starts_with(&[0x1f, 0x8b]) {
        return Ok(SplatFormat::Spz);
    }
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("splat") => Ok(SplatFormat::Splat),
        // No magic: a version 0.x header is all there is.
        Some("ksplat") => Ok(SplatFormat::Ksplat),
        Some("sog") => bail!("unsupported format: .sog (PlayCanvas SOGS) is not read by iceg; convert it to .ply"),
        _ => bail!(
            "unknown splat format: no PLY ('ply') or SPZ (gzip / 'NGSP') magic, and the name ends in neither .splat nor .ksplat"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_by_magic_before_extension() {
        let p = Path::new("x.splat");
        assert_eq!(detect(b"ply\nformat ascii 1.0\nend_header\n", p).unwrap(), SplatFormat::Ply);
        assert_eq!(detect(b"NGSP\x04\0\0\0", Path::new("a.bin")).unwrap(), SplatFormat::Spz);
        assert_eq!(detect(&[0x1f, 0x8b, 8], Path::new("a")).unwrap(), SplatFormat::Spz);
        assert_eq!(detect(&[0u8; 32], p).unwrap(), SplatFormat::Splat);
        assert!(detect(&[0u8; 32], Path::new("a.bin")).unwrap_err().to_string().contains("unknown splat format"));
        assert_eq!(detect(&[0u8; 32], Path::new("a.KSPLAT")).unwrap(), SplatFormat::Ksplat);
        assert!(detect(&[0u8; 32], Path::new("a.sog")).unwrap_err().to_string().contains("unsupported format"));
        assert_eq!(SplatFormat::from_extension(Path::new("A.Compressed.PLY")), Some(SplatFormat::CompressedPly));
        assert_eq!(SplatFormat::from_extension(Path::new("a.spz")), Some(SplatFormat::Spz));
    }
}
