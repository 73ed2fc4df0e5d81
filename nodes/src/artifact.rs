//! The closed set of artifact types that flow along graph links, with one
//! stable on-disk encoding each. The content hash of an artifact is blake3
//! over exactly that encoding, so equal bytes mean equal artifacts.

use std::io::{Read, Write};

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::splat::Gaussians;

/// Type tag of an artifact; what ports declare and links are checked against.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
pub enum ArtifactType {
    /// One raster image, f32 channels interleaved, display values nominally in 0..1.
    Image,
    /// Named images (for example one per camera view), in order.
    ImageSet,
    /// Any JSON document (metrics, reports, small structured results).
    Json,
    /// A Gaussian splat scene.
    Splat,
    /// Cameras with optional images and masks: a dataset or a set of render poses.
    ViewSet,
    /// Part label maps, one per image (named like the views or image they label).
    Labels,
    /// Dense per-pixel descriptors, one grid per image (possibly coarser than the image).
    Features,
    /// One part label per Gaussian of a splat (lifted parts, or a scene's ground truth).
    GaussianLabels,
}

impl ArtifactType {
    pub const ALL: [ArtifactType; 8] = [
        ArtifactType::Image,
        ArtifactType::ImageSet,
        ArtifactType::Json,
        ArtifactType::Splat,
        ArtifactType::ViewSet,
        ArtifactType::Labels,
        ArtifactType::Features,
        ArtifactType::GaussianLabels,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ArtifactType::Image => "Image",
            ArtifactType::ImageSet => "ImageSet",
            ArtifactType::Json => "Json",
            ArtifactType::Splat => "Splat",
            ArtifactType::ViewSet => "ViewSet",
            ArtifactType::Labels => "Labels",
            ArtifactType::Features => "Features",
            ArtifactType::GaussianLabels => "GaussianLabels",
        }
    }

    fn tag(self) -> u16 {
        match self {
            ArtifactType::Image => 1,
            ArtifactType::ImageSet => 2,
            ArtifactType::Json => 3,
            ArtifactType::Splat => 4,
            ArtifactType::ViewSet => 5,
            ArtifactType::Labels => 6,
            ArtifactType::Features => 7,
            ArtifactType::GaussianLabels => 8,
        }
    }

    fn from_tag(tag: u16) -> Option<Self> {
        ArtifactType::ALL.into_iter().find(|t| t.tag() == tag)
    }
}

impl std::fmt::Display for ArtifactType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A raster image: `channels` (1 to 4) f32 values per pixel, row-major,
/// interleaved. Values are display (sRGB-encoded) intensities, nominally 0..1.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    pub data: Vec<f32>,
}

impl Image {
    pub fn new(width: u32, height: u32, channels: u8) -> Self {
        let len = width as usize * height as usize * channels as usize;
        Image { width, height, channels, data: vec![0.0; len] }
    }

    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn pixel(&self, x: u32, y: u32) -> &[f32] {
        let c = self.channels as usize;
        let i = (y as usize * self.width as usize + x as usize) * c;
        &self.data[i..i + c]
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct NamedImage {
    pub name: String,
    pub image: Image,
}

/// One view of a scene: a camera, and optionally the image seen from it and a
/// per-pixel weight mask (1 channel).
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    pub name: String,
    pub camera: Camera,
    pub image: Option<Image>,
    pub mask: Option<Image>,
}

/// Marks "no part" in a [`LabelMap`] or [`GaussianLabels`].
pub const NO_LABEL: u32 = u32::MAX;

/// Part labels of one image: `data[y * width + x]` in `0..count`, or [`NO_LABEL`].
#[derive(Clone, Debug, PartialEq)]
pub struct LabelMap {
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// Number of parts; every label is below it.
    pub count: u32,
    pub data: Vec<u32>,
}

impl LabelMap {
    /// An error naming the map unless it is the size of `image`.
    pub fn ensure_size_of(&self, image: &Image) -> anyhow::Result<()> {
        anyhow::ensure!(
            (self.width, self.height) == (image.width, image.height),
            "part map '{}' is {}x{} but its image is {}x{}",
            self.name,
            self.width,
            self.height,
            image.width,
            image.height
        );
        Ok(())
    }

    pub fn new(name: impl Into<String>, width: u32, height: u32, count: u32) -> Self {
        LabelMap { name: name.into(), width, height, count, data: vec![NO_LABEL; width as usize * height as usize] }
    }
}

/// Dense descriptors of one image: a `width` x `height` grid of `dim`-vectors, row-major,
/// interleaved (`data[(y * width + x) * dim + d]`). The grid spans the whole image, so a
/// coarse grid (a ViT's patches) maps to pixels by scaling coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureMap {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub dim: u32,
    pub data: Vec<f32>,
}

/// One label per Gaussian, in `0..count` or [`NO_LABEL`].
#[derive(Clone, Debug, PartialEq, Default)]
pub struct GaussianLabels {
    pub count: u32,
    pub labels: Vec<u32>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Artifact {
    Image(Image),
    ImageSet(Vec<NamedImage>),
    Json(serde_json::Value),
    Splat(Gaussians),
    ViewSet(Vec<View>),
    Labels(Vec<LabelMap>),
    Features(Vec<FeatureMap>),
    GaussianLabels(GaussianLabels),
}

const MAGIC: &[u8; 8] = b"ICEGART\0";
const ENCODING_VERSION: u16 = 1;
/// Refuse to allocate more than this for one decoded array (guards corrupt files).
const MAX_ELEMENTS: u64 = 1 << 34;

impl Artifact {
    pub fn ty(&self) -> ArtifactType {
        match self {
            Artifact::Image(_) => ArtifactType::Image,
            Artifact::ImageSet(_) => ArtifactType::ImageSet,
            Artifact::Json(_) => ArtifactType::Json,
            Artifact::Splat(_) => ArtifactType::Splat,
            Artifact::ViewSet(_) => ArtifactType::ViewSet,
            Artifact::Labels(_) => ArtifactType::Labels,
            Artifact::Features(_) => ArtifactType::Features,
            Artifact::GaussianLabels(_) => ArtifactType::GaussianLabels,
        }
    }

    /// The stable encoding: magic, type tag, encoding version, then the payload.
    pub fn encode(&self, w: &mut dyn Write) -> Result<()> {
        w.write_all(MAGIC)?;
        w.write_all(&self.ty().tag().to_le_bytes())?;
        w.write_all(&ENCODING_VERSION.to_le_bytes())?;
        match self {
            Artifact::Image(img) => write_image(w, img)?,
            Artifact::ImageSet(set) => {
                write_u64(w, set.len() as u64)?;
                for n in set {
                    write_str(w, &n.name)?;
                    write_image(w, &n.image)?;
                }
            }
            Artifact::Json(v) => {
                // serde_json maps are sorted (no preserve_order), so this is canonical.
                let bytes = serde_json::to_vec(v)?;
                write_u64(w, bytes.len() as u64)?;
                w.write_all(&bytes)?;
            }
            Artifact::Splat(g) => write_gaussians(w, g)?,
            Artifact::ViewSet(views) => {
                write_u64(w, views.len() as u64)?;
                for v in views {
                    write_str(w, &v.name)?;
                    write_camera(w, &v.camera)?;
                    write_opt_image(w, v.image.as_ref())?;
                    write_opt_image(w, v.mask.as_ref())?;
                }
            }
            Artifact::Labels(maps) => {
                write_u64(w, maps.len() as u64)?;
                for m in maps {
                    write_str(w, &m.name)?;
                    w.write_all(&m.width.to_le_bytes())?;
                    w.write_all(&m.height.to_le_bytes())?;
                    w.write_all(&m.count.to_le_bytes())?;
                    write_u32s(w, &m.data)?;
                }
            }
            Artifact::Features(maps) => {
                write_u64(w, maps.len() as u64)?;
                for m in maps {
                    write_str(w, &m.name)?;
                    w.write_all(&m.width.to_le_bytes())?;
                    w.write_all(&m.height.to_le_bytes())?;
                    w.write_all(&m.dim.to_le_bytes())?;
                    write_f32s(w, &m.data)?;
                }
            }
            Artifact::GaussianLabels(g) => {
                w.write_all(&g.count.to_le_bytes())?;
                write_u32s(w, &g.labels)?;
            }
        }
        Ok(())
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.encode(&mut out).expect("writing to a Vec cannot fail");
        out
    }

    /// blake3 over the encoding, hex.
    pub fn content_hash(&self) -> String {
        let mut h = blake3::Hasher::new();
        self.encode(&mut HashWriter(&mut h)).expect("hashing cannot fail");
        h.finalize().to_hex().to_string()
    }

    pub fn decode(bytes: &[u8]) -> Result<Artifact> {
        let mut r = Reader { buf: bytes, pos: 0 };
        ensure!(r.take(8)? == MAGIC, "not an iceg artifact (bad magic)");
        let tag = r.u16()?;
        let ty = ArtifactType::from_tag(tag).with_context(|| format!("unknown artifact type tag {tag}"))?;
        let ver = r.u16()?;
        ensure!(ver == ENCODING_VERSION, "unsupported artifact encoding version {ver}");
        let art = match ty {
            ArtifactType::Image => Artifact::Image(read_image(&mut r)?),
            ArtifactType::ImageSet => {
                let n = r.count(16)?;
                let mut set = Vec::with_capacity(n);
                for _ in 0..n {
                    let name = r.string()?;
                    set.push(NamedImage { name, image: read_image(&mut r)? });
                }
                Artifact::ImageSet(set)
            }
            ArtifactType::Json => {
                let n = r.count(1)?;
                Artifact::Json(serde_json::from_slice(r.take(n)?)?)
            }
            ArtifactType::Splat => Artifact::Splat(read_gaussians(&mut r)?),
            ArtifactType::ViewSet => {
                let n = r.count(16)?;
                let mut views = Vec::with_capacity(n);
                for _ in 0..n {
                    let name = r.string()?;
                    let camera = read_camera(&mut r)?;
                    let image = read_opt_image(&mut r)?;
                    let mask = read_opt_image(&mut r)?;
                    views.push(View { name, camera, image, mask });
                }
                Artifact::ViewSet(views)
            }
            ArtifactType::Labels => {
                let n = r.count(20)?;
                let mut maps = Vec::with_capacity(n);
                for _ in 0..n {
                    let name = r.string()?;
                    let (width, height, count) = (r.u32()?, r.u32()?, r.u32()?);
                    let data = r.u32s()?;
                    ensure!(
                        data.len() == width as usize * height as usize,
                        "label map '{name}': {} labels for {width}x{height}",
                        data.len()
                    );
                    ensure!(
                        data.iter().all(|&l| l < count || l == NO_LABEL),
                        "label map '{name}' has a label outside 0..{count}"
                    );
                    maps.push(LabelMap { name, width, height, count, data });
                }
                Artifact::Labels(maps)
            }
            ArtifactType::Features => {
                let n = r.count(20)?;
                let mut maps = Vec::with_capacity(n);
                for _ in 0..n {
                    let name = r.string()?;
                    let (width, height, dim) = (r.u32()?, r.u32()?, r.u32()?);
                    let data = r.f32s()?;
                    ensure!(
                        data.len() as u64 == width as u64 * height as u64 * dim as u64,
                        "feature map '{name}': {} values for {width}x{height}x{dim}",
                        data.len()
                    );
                    maps.push(FeatureMap { name, width, height, dim, data });
                }
                Artifact::Features(maps)
            }
            ArtifactType::GaussianLabels => {
                let count = r.u32()?;
                let labels = r.u32s()?;
                ensure!(
                    labels.iter().all(|&l| l < count || l == NO_LABEL),
                    "Gaussian labels hold a label outside 0..{count}"
                );
                Artifact::GaussianLabels(GaussianLabels { count, labels })
            }
        };
        ensure!(r.pos == bytes.len(), "{} trailing bytes after artifact", bytes.len() - r.pos);
        Ok(art)
    }

    pub fn read_from(mut rd: impl Read) -> Result<Artifact> {
        let mut buf = Vec::new();
        rd.read_to_end(&mut buf)?;
        Artifact::decode(&buf)
    }
}

/// Typed access to an [`Artifact`] variant.
pub trait ArtifactKind: Sized {
    const TYPE: ArtifactType;
    fn from_artifact(a: &Artifact) -> Option<&Self>;
    fn into_artifact(self) -> Artifact;
}

macro_rules! artifact_kind {
    ($t:ty, $variant:ident) => {
        impl ArtifactKind for $t {
            const TYPE: ArtifactType = ArtifactType::$variant;
            fn from_artifact(a: &Artifact) -> Option<&Self> {
                match a {
                    Artifact::$variant(x) => Some(x),
                    _ => None,
                }
            }
            fn into_artifact(self) -> Artifact {
                Artifact::$variant(self)
            }
        }
    };
}
artifact_kind!(Image, Image);
artifact_kind!(Vec<NamedImage>, ImageSet);
artifact_kind!(serde_json::Value, Json);
artifact_kind!(Gaussians, Splat);
artifact_kind!(Vec<View>, ViewSet);
artifact_kind!(Vec<LabelMap>, Labels);
artifact_kind!(Vec<FeatureMap>, Features);
artifact_kind!(GaussianLabels, GaussianLabels);

struct HashWriter<'a>(&'a mut blake3::Hasher);
impl Write for HashWriter<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.update(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn write_u64(w: &mut dyn Write, v: u64) -> Result<()> {
    Ok(w.write_all(&v.to_le_bytes())?)
}
fn write_str(w: &mut dyn Write, s: &str) -> Result<()> {
    write_u64(w, s.len() as u64)?;
    Ok(w.write_all(s.as_bytes())?)
}
fn write_f32s(w: &mut dyn Write, v: &[f32]) -> Result<()> {
    write_u64(w, v.len() as u64)?;
    // One buffered write per array; per-element write_all calls are slow.
    let mut bytes = Vec::with_capacity(v.len() * 4);
    for x in v {
        bytes.extend_from_slice(&x.to_le_bytes());
    }
    Ok(w.write_all(&bytes)?)
}
fn write_u32s(w: &mut dyn Write, v: &[u32]) -> Result<()> {
    write_u64(w, v.len() as u64)?;
    let mut bytes = Vec::with_capacity(v.len() * 4);
    for x in v {
        bytes.extend_from_slice(&x.to_le_bytes());
    }
    Ok(w.write_all(&bytes)?)
}
fn write_f64s(w: &mut dyn Write, v: &[f64]) -> Result<()> {
    for x in v {
        w.write_all(&x.to_le_bytes())?;
    }
    Ok(())
}
fn write_image(w: &mut dyn Write, img: &Image) -> Result<()> {
    w.write_all(&img.width.to_le_bytes())?;
    w.write_all(&img.height.to_le_bytes())?;
    w.write_all(&[img.channels])?;
    write_f32s(w, &img.data)
}
fn write_opt_image(w: &mut dyn Write, img: Option<&Image>) -> Result<()> {
    match img {
        None => Ok(w.write_all(&[0])?),
        Some(i) => {
            w.write_all(&[1])?;
            write_image(w, i)
        }
    }
}
fn write_camera(w: &mut dyn Write, c: &Camera) -> Result<()> {
    w.write_all(&c.width.to_le_bytes())?;
    w.write_all(&c.height.to_le_bytes())?;
    write_f64s(w, &[c.fx, c.fy, c.cx, c.cy])?;
    for row in &c.rotation {
        write_f64s(w, row)?;
    }
    write_f64s(w, &c.translation)
}
fn write_gaussians(w: &mut dyn Write, g: &Gaussians) -> Result<()> {
    w.write_all(&g.sh_degree.to_le_bytes())?;
    write_f32s(w, g.means.as_flattened())?;
    write_f32s(w, g.log_scales.as_flattened())?;
    write_f32s(w, g.rotations.as_flattened())?;
    write_f32s(w, &g.opacity_logits)?;
    write_f32s(w, &g.sh)
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if self.buf.len() - self.pos < n {
            bail!("artifact truncated at byte {}", self.pos);
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().unwrap()))
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    /// A length prefix, checked against the bytes left (each element at least `min_bytes`).
    fn count(&mut self, min_bytes: u64) -> Result<usize> {
        let n = self.u64()?;
        let left = (self.buf.len() - self.pos) as u64;
        ensure!(n <= MAX_ELEMENTS && n.saturating_mul(min_bytes) <= left, "artifact length {n} does not fit the data");
        Ok(n as usize)
    }
    fn string(&mut self) -> Result<String> {
        let n = self.count(1)?;
        Ok(String::from_utf8(self.take(n)?.to_vec())?)
    }
    fn u32s(&mut self) -> Result<Vec<u32>> {
        let n = self.count(4)?;
        let bytes = self.take(n * 4)?;
        Ok(bytes.chunks_exact(4).map(|b| u32::from_le_bytes(b.try_into().unwrap())).collect())
    }
    fn f32s(&mut self) -> Result<Vec<f32>> {
        let n = self.count(4)?;
        let bytes = self.take(n * 4)?;
        Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect())
    }
}

fn read_image(r: &mut Reader) -> Result<Image> {
    let width = r.u32()?;
    let height = r.u32()?;
    let channels = r.u8()?;
    ensure!((1..=4).contains(&channels), "image has {channels} channels");
    let data = r.f32s()?;
    ensure!(
        data.len() == width as usize * height as usize * channels as usize,
        "image data length {} does not match {width}x{height}x{channels}",
        data.len()
    );
    Ok(Image { width, height, channels, data })
}
fn read_opt_image(r: &mut Reader) -> Result<Option<Image>> {
    match r.u8()? {
        0 => Ok(None),
        1 => Ok(Some(read_image(r)?)),
        t => bail!("bad optional-image flag {t}"),
    }
}
fn read_camera(r: &mut Reader) -> Result<Camera> {
    let width = r.u32()?;
    let height = r.u32()?;
    let (fx, fy, cx, cy) = (r.f64()?, r.f64()?, r.f64()?, r.f64()?);
    let mut rotation = [[0.0; 3]; 3];
    for row in &mut rotation {
        for v in row.iter_mut() {
            *v = r.f64()?;
        }
    }
    let translation = [r.f64()?, r.f64()?, r.f64()?];
    Ok(Camera { width, height, fx, fy, cx, cy, rotation, translation })
}
fn triples<const N: usize>(v: Vec<f32>, what: &str) -> Result<Vec<[f32; N]>> {
    ensure!(v.len().is_multiple_of(N), "{what}: length {} is not a multiple of {N}", v.len());
    Ok(v.chunks_exact(N).map(|c| c.try_into().unwrap()).collect())
}
fn read_gaussians(r: &mut Reader) -> Result<Gaussians> {
    let sh_degree = r.u32()?;
    ensure!(sh_degree <= 3, "splat SH degree {sh_degree} > 3");
    let means = triples::<3>(r.f32s()?, "means")?;
    let log_scales = triples::<3>(r.f32s()?, "scales")?;
    let rotations = triples::<4>(r.f32s()?, "rotations")?;
    let opacity_logits = r.f32s()?;
    let sh = r.f32s()?;
    let g = Gaussians { sh_degree, means, log_scales, rotations, opacity_logits, sh };
    g.check_shapes()?;
    Ok(g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_round_trips_and_hash_tracks_content() {
        let mut img = Image::new(3, 2, 3);
        img.data[4] = 0.5;
        let a = Artifact::Image(img.clone());
        let b = Artifact::decode(&a.to_bytes()).unwrap();
        assert_eq!(a, b);
        img.data[4] = 0.25;
        assert_ne!(a.content_hash(), Artifact::Image(img).content_hash());
    }

    #[test]
    fn part_types_round_trip_and_refuse_bad_labels() {
        let mut lm = LabelMap::new("v0", 2, 1, 3);
        lm.data[1] = 2;
        let f = FeatureMap { name: "v0".into(), width: 1, height: 1, dim: 2, data: vec![0.5, -1.0] };
        let g = GaussianLabels { count: 2, labels: vec![1, NO_LABEL, 0] };
        for a in [Artifact::Labels(vec![lm.clone()]), Artifact::Features(vec![f]), Artifact::GaussianLabels(g)] {
            assert_eq!(Artifact::decode(&a.to_bytes()).unwrap(), a);
        }
        lm.data[0] = 3;
        let err = Artifact::decode(&Artifact::Labels(vec![lm]).to_bytes()).unwrap_err();
        assert!(err.to_string().contains("outside 0..3"), "{err}");
    }

    #[test]
    fn truncated_and_oversized_inputs_are_errors() {
        let a = Artifact::Json(serde_json::json!({"b": 1, "a": [1, 2]}));
        let bytes = a.to_bytes();
        assert!(Artifact::decode(&bytes[..bytes.len() - 1]).is_err());
        let mut huge = bytes[..12].to_vec();
        huge.extend_from_slice(&u64::MAX.to_le_bytes());
        assert!(Artifact::decode(&huge).is_err());
    }
}
