//! COLMAP binary model files (little endian). Every count is checked against the bytes
//! left in the file before anything is allocated for it.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

use super::colmap::{CameraModel, ColmapCamera, ColmapImage, ColmapPoint, check_camera, check_image};

/// Longest image name accepted (bytes).
const MAX_NAME: usize = 4096;

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        ensure!(self.buf.len() - self.pos >= n, "truncated at byte {} (needed {n} more bytes)", self.pos);
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N]> {
        Ok(self.take(N)?.try_into().expect("take returns N bytes"))
    }
    fn i32(&mut self) -> Result<i32> {
        Ok(i32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    fn f64s<const N: usize>(&mut self) -> Result<[f64; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Ok(out)
    }
    fn left(&self) -> usize {
        self.buf.len() - self.pos
    }
    /// A count of records of at least `min_bytes` each, checked against the bytes left.
    fn count(&mut self, min_bytes: usize, what: &str) -> Result<usize> {
        let n = self.u64()?;
        ensure!(
            n.checked_mul(min_bytes as u64).is_some_and(|b| b <= self.left() as u64),
            "truncated or corrupt: {what} count {n} does not fit the {} bytes left in the file",
            self.left()
        );
        Ok(n as usize)
    }
    fn name(&mut self) -> Result<String> {
        let rest = &self.buf[self.pos..];
        let len = rest
            .iter()
            .take(MAX_NAME + 1)
            .position(|&b| b == 0)
            .with_context(|| format!("unterminated image name at byte {}", self.pos))?;
        let s = std::str::from_utf8(&rest[..len])
            .with_context(|| format!("image name at byte {} is not UTF-8", self.pos))?;
        self.pos += len + 1;
        Ok(s.to_string())
    }
    fn finish(&self) -> Result<()> {
        ensure!(self.left() == 0, "{} trailing bytes after the last record", self.left());
        Ok(())
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

/// `cameras.bin`: u64 count, then per camera i32 id, i32 model, u64 width, u64 height, f64 params.
pub fn read_cameras(path: &Path) -> Result<Vec<ColmapCamera>> {
    let bytes = read_file(path)?;
    parse_cameras(&bytes).with_context(|| format!("malformed COLMAP file {}", path.display()))
}

fn parse_cameras(bytes: &[u8]) -> Result<Vec<ColmapCamera>> {
    let mut c = Cursor { buf: bytes, pos: 0 };
    let n = c.count(24, "camera")?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let id = c.i32()? as i64;
        let model_id = c.i32()?;
        let model = CameraModel::from_id(model_id).with_context(|| format!("camera {id}"))?;
        let width = c.u64()?;
        let height = c.u64()?;
        let params = (0..model.param_count()).map(|_| c.f64()).collect::<Result<Vec<_>>>()?;
        let cam = ColmapCamera { id, model, width, height, params };
        check_camera(&cam)?;
        out.push(cam);
    }
    c.finish()?;
    Ok(out)
}

/// `images.bin`: u64 count, then per image i32 id, `f64 qvec[4]`, `f64 tvec[3]`, i32 camera id,
/// NUL-terminated name, u64 number of 2D points, (f64 x, f64 y, i64 point id) each.
pub fn read_images(path: &Path) -> Result<Vec<ColmapImage>> {
    let bytes = read_file(path)?;
    parse_images(&bytes).with_context(|| format!("malformed COLMAP file {}", path.display()))
}

fn parse_images(bytes: &[u8]) -> Result<Vec<ColmapImage>> {
    let mut c = Cursor { buf: bytes, pos: 0 };
    let n = c.count(4 + 56 + 4 + 1 + 8, "image")?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let id = c.i32()? as i64;
        let qvec = c.f64s::<4>()?;
        let tvec = c.f64s::<3>()?;
        let camera_id = c.i32()? as i64;
        let name = c.name()?;
        let points = c.count(24, "2D point")?;
        c.take(points * 24)?;
        let im = ColmapImage { id, qvec, tvec, camera_id, name };
        check_image(&im)?;
        out.push(im);
    }
    c.finish()?;
    Ok(out)
}

/// `points3D.bin`: u64 count, then per point u64 id, `f64 xyz[3]`, `u8 rgb[3]`, f64 error,
/// u64 track length, (i32 image id, i32 point2D index) each.
pub fn read_points(path: &Path) -> Result<Vec<ColmapPoint>> {
    let bytes = read_file(path)?;
    parse_points(&bytes).with_context(|| format!("malformed COLMAP file {}", path.display()))
}

fn parse_points(bytes: &[u8]) -> Result<Vec<ColmapPoint>> {
    let mut c = Cursor { buf: bytes, pos: 0 };
    let n = c.count(8 + 24 + 3 + 8 + 8, "point")?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let id = c.u64()?;
        let xyz = c.f64s::<3>()?;
        let rgb = c.array::<3>()?;
        let _error = c.f64()?;
        let track = c.count(8, "track")?;
        c.take(track * 8)?;
        if !xyz.iter().all(|v| v.is_finite()) {
            bail!("point {id} has a non-finite position {xyz:?}");
        }
        out.push(ColmapPoint { id, xyz: xyz.map(|v| v as f32), rgb });
    }
    c.finish()?;
    Ok(out)
}
