//! The PLY container: header, elements and typed properties, independent of
//! what the properties mean. Binary (either endianness) element data is viewed
//! in place; ASCII data is first converted to the equivalent little-endian
//! binary records, so every reader below sees one representation.

use std::borrow::Cow;

use anyhow::{Context, Result, bail, ensure};

/// Headers longer than this are not PLY files we want to read.
const MAX_HEADER_BYTES: usize = 1 << 20;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

impl Encoding {
    pub fn name(self) -> &'static str {
        match self {
            Encoding::Ascii => "ascii",
            Encoding::BinaryLittleEndian => "binary_little_endian",
            Encoding::BinaryBigEndian => "binary_big_endian",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => ScalarType::I8,
            "uchar" | "uint8" => ScalarType::U8,
            "short" | "int16" => ScalarType::I16,
            "ushort" | "uint16" => ScalarType::U16,
            "int" | "int32" => ScalarType::I32,
            "uint" | "uint32" => ScalarType::U32,
            "float" | "float32" => ScalarType::F32,
            "double" | "float64" => ScalarType::F64,
            _ => return None,
        })
    }

    pub fn size(self) -> usize {
        match self {
            ScalarType::I8 | ScalarType::U8 => 1,
            ScalarType::I16 | ScalarType::U16 => 2,
            ScalarType::I32 | ScalarType::U32 | ScalarType::F32 => 4,
            ScalarType::F64 => 8,
        }
    }

    pub fn is_integer(self) -> bool {
        !matches!(self, ScalarType::F32 | ScalarType::F64)
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum PropertyType {
    Scalar(ScalarType),
    /// `property list COUNT_TYPE ITEM_TYPE name`
    List(ScalarType, ScalarType),
}

#[derive(Clone, Debug, PartialEq)]
pub struct Property {
    pub name: String,
    pub ty: PropertyType,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ElementDecl {
    pub name: String,
    pub count: usize,
    pub properties: Vec<Property>,
}

impl ElementDecl {
    /// Bytes per record when every property is a scalar; None with list properties.
    pub fn fixed_stride(&self) -> Option<usize> {
        self.properties
            .iter()
            .map(|p| match p.ty {
                PropertyType::Scalar(t) => Some(t.size()),
                PropertyType::List(..) => None,
            })
            .sum()
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    pub encoding: Encoding,
    pub elements: Vec<ElementDecl>,
    pub comments: Vec<String>,
    /// Byte offset of the first data byte (just after `end_header\n`).
    pub data_offset: usize,
}

/// Does `bytes` start like a PLY file?
pub fn has_magic(bytes: &[u8]) -> bool {
    bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n")
}

pub fn parse_header(bytes: &[u8]) -> Result<Header> {
    ensure!(has_magic(bytes), "not a PLY file (it does not start with the line 'ply')");
    let search = &bytes[..bytes.len().min(MAX_HEADER_BYTES)];
    let end = find(search, b"end_header").context("PLY header has no 'end_header' line (file truncated?)")?;
    let mut data_offset = end + b"end_header".len();
    match bytes.get(data_offset..) {
        Some([b'\r', b'\n', ..]) => data_offset += 2,
        Some([b'\n', ..]) => data_offset += 1,
        _ => bail!("PLY header's 'end_header' is not followed by a newline"),
    }
    let text = std::str::from_utf8(&bytes[..end]).context("PLY header is not UTF-8 text")?;

    let mut encoding = None;
    let mut elements: Vec<ElementDecl> = Vec::new();
    let mut comments = Vec::new();
    for (lineno, raw) in text.lines().enumerate().skip(1) {
        let line = raw.trim();
        let mut words = line.split_ascii_whitespace();
        let at = || format!("PLY header line {}: '{line}'", lineno + 1);
        match words.next() {
            None => continue,
            Some("comment" | "obj_info") => {
                comments.push(line.split_once(' ').map_or("", |(_, rest)| rest).to_string())
            }
            Some("format") => {
                let enc = match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLittleEndian,
                    Some("binary_big_endian") => Encoding::BinaryBigEndian,
                    _ => bail!("{}: unknown format", at()),
                };
                ensure!(encoding.is_none(), "{}: second 'format' line", at());
                encoding = Some(enc);
            }
            Some("element") => {
                let name = words.next().with_context(|| format!("{}: element without a name", at()))?;
                let count: u64 = words
                    .next()
                    .and_then(|c| c.parse().ok())
                    .with_context(|| format!("{}: element count is not a non-negative integer", at()))?;
                let count = usize::try_from(count).with_context(|| format!("{}: element count too large", at()))?;
                elements.push(ElementDecl { name: name.to_string(), count, properties: Vec::new() });
            }
            Some("property") => {
                let el = elements.last_mut().with_context(|| format!("{}: property before any element", at()))?;
                let first = words.next().with_context(|| format!("{}: property without a type", at()))?;
                let ty = if first == "list" {
                    let ct = words.next().and_then(ScalarType::parse);
                    let it = words.next().and_then(ScalarType::parse);
                    match (ct, it) {
                        (Some(ct), Some(it)) if ct.is_integer() => PropertyType::List(ct, it),
                        _ => bail!("{}: bad list property types", at()),
                    }
                } else {
                    PropertyType::Scalar(
                        ScalarType::parse(first)
                            .with_context(|| format!("{}: unknown property type '{first}'", at()))?,
                    )
                };
                let name = words.next().with_context(|| format!("{}: property without a name", at()))?;
                ensure!(
                    !el.properties.iter().any(|p| p.name == name),
                    "{}: property '{name}' declared twice in element '{}'",
                    at(),
                    el.name
                );
                el.properties.push(Property { name: name.to_string(), ty });
            }
            Some(other) => bail!("{}: unknown header keyword '{other}'", at()),
        }
    }
    let encoding = encoding.context("PLY header has no 'format' line")?;
    Ok(Header { encoding, elements, comments, data_offset })
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// One element's records, as fixed-stride binary (scalar properties only).
pub struct ElementData<'a> {
    pub decl: ElementDecl,
    pub stride: usize,
    pub big_endian: bool,
    bytes: Cow<'a, [u8]>,
}

/// Where a property sits inside a record.
#[derive(Clone, Copy, Debug)]
pub struct Column {
    pub offset: usize,
    pub ty: ScalarType,
}

impl<'a> ElementData<'a> {
    pub fn len(&self) -> usize {
        self.decl.count
    }
    pub fn is_empty(&self) -> bool {
        self.decl.count == 0
    }

    pub fn column(&self, name: &str) -> Option<Column> {
        let mut offset = 0;
        for p in &self.decl.properties {
            let PropertyType::Scalar(ty) = p.ty else { unreachable!("ElementData holds scalar properties only") };
            if p.name == name {
                return Some(Column { offset, ty });
            }
            offset += ty.size();
        }
        None
    }

    pub fn has(&self, name: &str) -> bool {
        self.decl.properties.iter().any(|p| p.name == name)
    }

    fn raw<const N: usize>(&self, i: usize, offset: usize) -> [u8; N] {
        let at = i * self.stride + offset;
        let mut b: [u8; N] = self.bytes[at..at + N].try_into().unwrap();
        if self.big_endian {
            b.reverse();
        }
        b
    }

    /// Value `i` of a column converted to f64 (exact for every PLY type).
    pub fn get_f64(&self, col: Column, i: usize) -> f64 {
        let o = col.offset;
        match col.ty {
            ScalarType::I8 => self.bytes[i * self.stride + o] as i8 as f64,
            ScalarType::U8 => self.bytes[i * self.stride + o] as f64,
            ScalarType::I16 => i16::from_le_bytes(self.raw(i, o)) as f64,
            ScalarType::U16 => u16::from_le_bytes(self.raw(i, o)) as f64,
            ScalarType::I32 => i32::from_le_bytes(self.raw(i, o)) as f64,
            ScalarType::U32 => u32::from_le_bytes(self.raw(i, o)) as f64,
            ScalarType::F32 => f32::from_le_bytes(self.raw(i, o)) as f64,
            ScalarType::F64 => f64::from_le_bytes(self.raw(i, o)),
        }
    }

    /// Value `i` as f32; a float32 column is read bit-exactly.
    pub fn get_f32(&self, col: Column, i: usize) -> f32 {
        match col.ty {
            ScalarType::F32 => f32::from_le_bytes(self.raw(i, col.offset)),
            _ => self.get_f64(col, i) as f32,
        }
    }

    /// A whole column as f32; None if the element has no such property.
    pub fn f32_column(&self, name: &str) -> Option<Vec<f32>> {
        let col = self.column(name)?;
        Some((0..self.len()).map(|i| self.get_f32(col, i)).collect())
    }

    /// A whole integer column as u32 (packed fields); errors on float columns.
    pub fn u32_column(&self, name: &str) -> Result<Option<Vec<u32>>> {
        let Some(col) = self.column(name) else { return Ok(None) };
        ensure!(col.ty.is_integer(), "property '{name}' of element '{}' must be an integer type", self.decl.name);
        Ok(Some((0..self.len()).map(|i| self.get_f64(col, i) as u32).collect()))
    }
}

/// A parsed PLY file: header and every element's data.
pub struct PlyFile<'a> {
    pub header: Header,
    elements: Vec<Option<ElementData<'a>>>,
}

impl<'a> PlyFile<'a> {
    /// Parse the header and locate every element's data, checking all counts
    /// against the file size before anything is allocated. Bytes after the last
    /// element are ignored (the header's counts are what count).
    pub fn parse(bytes: &'a [u8]) -> Result<PlyFile<'a>> {
        let header = parse_header(bytes)?;
        let mut pos = header.data_offset;
        let mut elements = Vec::with_capacity(header.elements.len());
        match header.encoding {
            Encoding::Ascii => {
                let mut tokens = AsciiTokens { bytes, pos };
                for decl in &header.elements {
                    elements.push(ascii_element(decl, &mut tokens)?);
                }
            }
            Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => {
                let big_endian = header.encoding == Encoding::BinaryBigEndian;
                for decl in &header.elements {
                    let left = bytes.len() - pos;
                    if let Some(stride) = decl.fixed_stride() {
                        let need = decl.count.checked_mul(stride).filter(|&n| n <= left).with_context(|| {
                            format!(
                                "element '{}' declares {} records of {stride} bytes but only {left} bytes are left (file truncated or count wrong)",
                                decl.name, decl.count
                            )
                        })?;
                        let data = &bytes[pos..pos + need];
                        elements.push(Some(ElementData {
                            decl: decl.clone(),
                            stride,
                            big_endian,
                            bytes: Cow::Borrowed(data),
                        }));
                        pos += need;
                    } else {
                        pos = skip_binary_lists(decl, bytes, pos, big_endian)?;
                        elements.push(None);
                    }
                }
            }
        }
        Ok(PlyFile { header, elements })
    }

    /// An element's data by name. Elements with list properties are skipped
    /// (their bytes walked over) and cannot be read as columns.
    pub fn element(&self, name: &str) -> Result<Option<&ElementData<'a>>> {
        match self.header.elements.iter().position(|e| e.name == name) {
            None => Ok(None),
            Some(i) => match &self.elements[i] {
                Some(e) => Ok(Some(e)),
                None => bail!("element '{name}' has list properties, which splat data never uses"),
            },
        }
    }

    pub fn has_element(&self, name: &str) -> bool {
        self.header.elements.iter().any(|e| e.name == name)
    }
}

fn read_count(bytes: &[u8], pos: usize, ty: ScalarType, big_endian: bool) -> Option<u64> {
    let n = ty.size();
    let b = bytes.get(pos..pos + n)?;
    let mut a = [0u8; 8];
    a[..n].copy_from_slice(b);
    if big_endian {
        a[..n].reverse();
    }
    let v = u64::from_le_bytes(a);
    // Signed count types: a negative count is malformed.
    let negative = matches!(ty, ScalarType::I8 | ScalarType::I16 | ScalarType::I32) && (v >> (n * 8 - 1)) & 1 == 1;
    (!negative).then_some(v)
}

fn skip_binary_lists(decl: &ElementDecl, bytes: &[u8], mut pos: usize, big_endian: bool) -> Result<usize> {
    let truncated = || format!("element '{}' runs past the end of the file", decl.name);
    for _ in 0..decl.count {
        for p in &decl.properties {
            match p.ty {
                PropertyType::Scalar(t) => pos += t.size(),
                PropertyType::List(ct, it) => {
                    let n = read_count(bytes, pos, ct, big_endian).with_context(truncated)?;
                    pos += ct.size();
                    let len = (n as usize).checked_mul(it.size()).with_context(truncated)?;
                    pos = pos.checked_add(len).with_context(truncated)?;
                }
            }
            ensure!(pos <= bytes.len(), "{}", truncated());
        }
    }
    Ok(pos)
}

struct AsciiTokens<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> AsciiTokens<'a> {
    fn next(&mut self) -> Option<&'a str> {
        let b = self.bytes;
        while self.pos < b.len() && b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        let start = self.pos;
        while self.pos < b.len() && !b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        (start < self.pos).then(|| std::str::from_utf8(&b[start..self.pos]).unwrap_or("\u{fffd}"))
    }
    fn left(&self) -> usize {
        self.bytes.len() - self.pos
    }
}

/// Convert an ASCII element to little-endian binary records of its declared types.
fn ascii_element<'a>(decl: &ElementDecl, tokens: &mut AsciiTokens) -> Result<Option<ElementData<'a>>> {
    let Some(stride) = decl.fixed_stride() else {
        // Walk over list elements without keeping them.
        for r in 0..decl.count {
            for p in &decl.properties {
                let bad = || format!("element '{}' record {r}: missing or bad value for '{}'", decl.name, p.name);
                let tok = tokens.next().with_context(bad)?;
                if let PropertyType::List(..) = p.ty {
                    let n: usize = tok.parse().ok().with_context(bad)?;
                    ensure!(n <= tokens.left(), "{}", bad());
                    for _ in 0..n {
                        tokens.next().with_context(bad)?;
                    }
                }
            }
        }
        return Ok(None);
    };
    if decl.properties.is_empty() {
        return Ok(Some(ElementData {
            decl: decl.clone(),
            stride: 0,
            big_endian: false,
            bytes: Cow::Owned(Vec::new()),
        }));
    }
    // Every value takes at least one character and a separator.
    let values = decl.count.saturating_mul(decl.properties.len());
    ensure!(
        values <= tokens.left() / 2 + 1,
        "element '{}' declares {} records but the file is too short to hold them",
        decl.name,
        decl.count
    );
    let mut out = Vec::with_capacity(decl.count * stride);
    for r in 0..decl.count {
        for p in &decl.properties {
            let PropertyType::Scalar(ty) = p.ty else { unreachable!() };
            let bad = || format!("element '{}' record {r}: missing or bad {:?} value for '{}'", decl.name, ty, p.name);
            let tok = tokens.next().with_context(bad)?;
            push_ascii_value(&mut out, tok, ty).with_context(bad)?;
        }
    }
    Ok(Some(ElementData { decl: decl.clone(), stride, big_endian: false, bytes: Cow::Owned(out) }))
}

fn push_ascii_value(out: &mut Vec<u8>, tok: &str, ty: ScalarType) -> Option<()> {
    match ty {
        ScalarType::I8 => out.extend_from_slice(&tok.parse::<i8>().ok()?.to_le_bytes()),
        ScalarType::U8 => out.extend_from_slice(&tok.parse::<u8>().ok()?.to_le_bytes()),
        ScalarType::I16 => out.extend_from_slice(&tok.parse::<i16>().ok()?.to_le_bytes()),
        ScalarType::U16 => out.extend_from_slice(&tok.parse::<u16>().ok()?.to_le_bytes()),
        ScalarType::I32 => out.extend_from_slice(&tok.parse::<i32>().ok()?.to_le_bytes()),
        ScalarType::U32 => out.extend_from_slice(&tok.parse::<u32>().ok()?.to_le_bytes()),
        ScalarType::F32 => out.extend_from_slice(&tok.parse::<f32>().ok()?.to_le_bytes()),
        ScalarType::F64 => out.extend_from_slice(&tok.parse::<f64>().ok()?.to_le_bytes()),
    }
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_binary_and_ascii_with_lists_and_trailing_bytes() {
        let mut bin = b"ply\nformat binary_big_endian 1.0\ncomment hi\nelement face 1\nproperty list uchar int idx\nelement vertex 2\nproperty uchar a\nproperty double b\nend_header\n".to_vec();
        bin.extend_from_slice(&[2, 0, 0, 0, 1, 0, 0, 0, 2]);
        for (a, b) in [(7u8, 1.5f64), (9, -2.25)] {
            bin.push(a);
            bin.extend_from_slice(&b.to_be_bytes());
        }
        bin.extend_from_slice(b"junk after the data");
        let ply = PlyFile::parse(&bin).unwrap();
        let v = ply.element("vertex").unwrap().unwrap();
        assert_eq!(v.f32_column("a").unwrap(), vec![7.0, 9.0]);
        assert_eq!(v.f32_column("b").unwrap(), vec![1.5, -2.25]);
        assert!(ply.element("face").is_err());
        assert_eq!(ply.header.comments, vec!["hi".to_string()]);

        let ascii = b"ply\r\nformat ascii 1.0\r\nelement vertex 2\r\nproperty float x\r\nproperty int n\r\nend_header\r\n0.5 -3\n1e2 4\n";
        let ply = PlyFile::parse(ascii).unwrap();
        let v = ply.element("vertex").unwrap().unwrap();
        assert_eq!(v.f32_column("x").unwrap(), vec![0.5, 100.0]);
        assert_eq!(v.f32_column("n").unwrap(), vec![-3.0, 4.0]);
    }

    #[test]
    fn rejects_bad_headers_and_short_data() {
        assert!(parse_header(b"plx\n").is_err());
        assert!(parse_header(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n").is_err());
        assert!(parse_header(b"ply\nformat ascii 1.0\nproperty float x\nend_header\n").is_err());
        let huge = b"ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\nproperty float x\nend_header\n";
        let err = PlyFile::parse(huge).err().unwrap().to_string();
        assert!(err.contains("only 0 bytes are left"), "{err}");
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 1000000000\nproperty float x\nend_header\n1 2 3\n";
        assert!(PlyFile::parse(ascii).is_err());
        let bad_value = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty uchar x\nend_header\n300\n";
        assert!(PlyFile::parse(bad_value).is_err());
    }
}
