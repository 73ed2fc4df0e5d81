//! COLMAP text model files: `#` comment lines, whitespace-separated fields.

use std::path::Path;
use std::str::FromStr;

use anyhow::{Context, Result, ensure};

use super::colmap::{CameraModel, ColmapCamera, ColmapImage, ColmapPoint, check_camera, check_image};

fn read_lines(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

/// Non-comment lines with their 1-based line numbers (blank lines kept: images.txt uses them).
fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.starts_with('#'))
}

fn field<T: FromStr>(fields: &[&str], i: usize, what: &str) -> Result<T> {
    let s = fields.get(i).with_context(|| format!("missing {what}"))?;
    s.parse().ok().with_context(|| format!("{what} \"{s}\" is not a valid number"))
}

/// `cameras.txt`: CAMERA_ID MODEL WIDTH HEIGHT PARAMS...
pub fn read_cameras(path: &Path) -> Result<Vec<ColmapCamera>> {
    let text = read_lines(path)?;
    let mut out = Vec::new();
    for (n, line) in content_lines(&text).filter(|(_, l)| !l.is_empty()) {
        let at = || format!("{} line {n}", path.display());
        let f: Vec<&str> = line.split_whitespace().collect();
        ensure!(f.len() >= 4, "{}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS..., got \"{line}\"", at());
        let id = field(&f, 0, "camera id").with_context(at)?;
        let model = CameraModel::from_name(f[1]).with_context(at)?;
        let width = field(&f, 2, "width").with_context(at)?;
        let height = field(&f, 3, "height").with_context(at)?;
        let params = (4..f.len()).map(|i| field(&f, i, "parameter")).collect::<Result<Vec<f64>>>().with_context(at)?;
        let cam = ColmapCamera { id, model, width, height, params };
        check_camera(&cam).with_context(at)?;
        out.push(cam);
    }
    Ok(out)
}

/// `images.txt`: per image two lines, IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, then the
/// 2D points (possibly an empty line), which are skipped.
pub fn read_images(path: &Path) -> Result<Vec<ColmapImage>> {
    let text = read_lines(path)?;
    let mut out = Vec::new();
    let mut lines = content_lines(&text);
    while let Some((n, line)) = lines.next() {
        if line.is_empty() {
            continue;
        }
        let at = || format!("{} line {n}", path.display());
        let f: Vec<&str> = line.split_whitespace().collect();
        ensure!(f.len() >= 10, "{}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got \"{line}\"", at());
        let id = field(&f, 0, "image id").with_context(at)?;
        let mut v = [0.0; 7];
        for (i, x) in v.iter_mut().enumerate() {
            *x = field(&f, i + 1, "pose value").with_context(at)?;
        }
        let camera_id = field(&f, 8, "camera id").with_context(at)?;
        // Names may contain spaces: the name is the rest of the line.
        let name = f[9..].join(" ");
        let im = ColmapImage { id, qvec: [v[0], v[1], v[2], v[3]], tvec: [v[4], v[5], v[6]], camera_id, name };
        check_image(&im).with_context(at)?;
        out.push(im);
        // The points line; at the end of the file it may be absent.
        lines.next();
    }
    Ok(out)
}

/// `points3D.txt`: POINT3D_ID X Y Z R G B ERROR TRACK...
pub fn read_points(path: &Path) -> Result<Vec<ColmapPoint>> {
    let text = read_lines(path)?;
    let mut out = Vec::new();
    for (n, line) in content_lines(&text).filter(|(_, l)| !l.is_empty()) {
        let at = || format!("{} line {n}", path.display());
        let f: Vec<&str> = line.split_whitespace().collect();
        ensure!(f.len() >= 8, "{}: expected POINT3D_ID X Y Z R G B ERROR TRACK..., got \"{line}\"", at());
        let id = field(&f, 0, "point id").with_context(at)?;
        let mut xyz = [0.0f64; 3];
        for (i, x) in xyz.iter_mut().enumerate() {
            *x = field(&f, i + 1, "coordinate").with_context(at)?;
        }
        ensure!(xyz.iter().all(|v| v.is_finite()), "{}: non-finite position {xyz:?}", at());
        let mut rgb = [0u8; 3];
        for (i, c) in rgb.iter_mut().enumerate() {
            *c = field(&f, i + 4, "colour (0..255)").with_context(at)?;
        }
        out.push(ColmapPoint { id, xyz: xyz.map(|v| v as f32), rgb });
    }
    Ok(out)
}
