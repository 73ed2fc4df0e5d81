//! Reading and writing splat files of any supported format: detection,
//! validation of what was decoded, and atomic writes.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

use super::detect::{SplatFormat, detect};
use super::spz::SpzVersion;
use super::{Gaussians, compressed_ply, inria, ksplat, ply, splat_file, spz};

/// exp(20) is about 5e8 scene units: no real Gaussian is that large, and
/// larger values overflow once squared into a covariance.
pub const MAX_LOG_SCALE: f32 = 20.0;

/// Read a splat file, detecting its format from its contents.
pub fn read(path: &Path) -> Result<(Gaussians, SplatFormat)> {
    let meta = std::fs::metadata(path).with_context(|| format!("cannot read splat file {}", path.display()))?;
    // A device or pipe (/dev/zero, a fifo) has no size to check against and may never end.
    ensure!(meta.is_file(), "cannot read splat file {}: not a regular file", path.display());
    let bytes = std::fs::read(path).with_context(|| format!("cannot read splat file {}", path.display()))?;
    read_bytes(&bytes, path)
}

/// Decode file contents; `path` names the file in errors and tells `.splat` apart.
pub fn read_bytes(bytes: &[u8], path: &Path) -> Result<(Gaussians, SplatFormat)> {
    let name = path.display();
    let format = detect(bytes, path).with_context(|| format!("{name}: cannot read as a splat"))?;
    let g = decode(bytes, format).with_context(|| format!("{name}: malformed {} file", format.description()))?;
    validate(&g).with_context(|| format!("{name}: bad values in {} file", format.description()))?;
    Ok((g, format))
}

fn decode(bytes: &[u8], format: SplatFormat) -> Result<Gaussians> {
    match format {
        SplatFormat::Ply => inria::read(&ply::PlyFile::parse(bytes)?),
        SplatFormat::CompressedPly => compressed_ply::read(&ply::PlyFile::parse(bytes)?),
        SplatFormat::Splat => splat_file::read(bytes),
        SplatFormat::Spz => spz::read(bytes),
        SplatFormat::Ksplat => ksplat::read(bytes),
    }
}

/// Values every consumer can rely on: shapes agree, everything is finite,
/// scales are not absurd, and rotations are not zero.
pub fn validate(g: &Gaussians) -> Result<()> {
    g.check_shapes()?;
    let finite3 = |v: &[f32]| v.iter().all(|x| x.is_finite());
    let k3 = g.coeffs_per_channel() * 3;
    for i in 0..g.len() {
        ensure!(finite3(&g.means[i]), "Gaussian {i}: position {:?} is not finite", g.means[i]);
        let s = g.log_scales[i];
        ensure!(finite3(&s), "Gaussian {i}: log-scale {s:?} is not finite");
        ensure!(
            s.iter().all(|&l| l <= MAX_LOG_SCALE),
            "Gaussian {i}: log-scale {s:?} is absurd (above {MAX_LOG_SCALE}, i.e. a scale over 4.8e8)"
        );
        let q = g.rotations[i];
        ensure!(finite3(&q), "Gaussian {i}: rotation {q:?} is not finite");
        ensure!(q.iter().any(|&x| x != 0.0), "Gaussian {i}: rotation quaternion is all zeros");
        ensure!(g.opacity_logits[i].is_finite(), "Gaussian {i}: opacity {} is not finite", g.opacity_logits[i]);
        ensure!(finite3(&g.sh[i * k3..(i + 1) * k3]), "Gaussian {i}: an SH coefficient is not finite");
    }
    Ok(())
}

/// The format `write` would choose for a path (by its extension).
pub fn format_for_path(path: &Path) -> Result<SplatFormat> {
    SplatFormat::from_extension(path).with_context(|| {
        format!("cannot tell the splat format to write from the name {} (use .ply, .splat or .spz)", path.display())
    })
}

/// Encode to a writer (no validation; `write` validates first).
pub fn encode(g: &Gaussians, format: SplatFormat, w: &mut dyn Write) -> Result<()> {
    match format {
        SplatFormat::Ply => inria::write(w, g),
        SplatFormat::Splat => splat_file::write(w, g),
        SplatFormat::Spz => spz::write(w, g, SpzVersion::V3),
        SplatFormat::CompressedPly | SplatFormat::Ksplat => {
            bail!("writing {} is not supported; write .ply, .splat or .spz", format.description())
        }
    }
}

/// Write `g` to `path` in `format`: to a temporary file beside it, synced,
/// then renamed over the target, so the target is never half-written and an
/// existing file at `path` is replaced whole, never modified in place.
pub fn write(path: &Path, g: &Gaussians, format: SplatFormat) -> Result<()> {
    let name = path.display();
    ensure!(
        format.can_write(),
        "{name}: writing {} is not supported; write .ply, .splat or .spz",
        format.description()
    );
    validate(g).with_context(|| format!("{name}: refusing to write invalid Gaussians"))?;
    ensure!(!path.is_dir(), "{name} is a folder");
    crate::atomic_file::write_atomic(path, |w| encode(g, format, w).with_context(|| format!("cannot encode {name}")))
}
