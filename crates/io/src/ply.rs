//! PLY point clouds: a reader for ASCII and binary (little or big endian) files with any
//! scalar type for x y z, optional colours (`red green blue`), `confidence` and normals
//! (`nx ny nz`), and a fast binary little-endian writer.
//!
//! Only the `vertex` element is read; other elements (faces of a mesh, camera blocks written by
//! some tools) are skipped, including list properties.

use crate::error::{IoError, Result};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// A point cloud in memory. Coordinates are f64 (the scene frame, metres); the optional
/// attributes, when present, have one entry per point.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<[f64; 3]>,
    pub colors: Option<Vec<[u8; 3]>>,
    pub confidence: Option<Vec<f32>>,
    pub normals: Option<Vec<[f32; 3]>>,
}

impl PointCloud {
    pub fn from_points(points: Vec<[f64; 3]>) -> Self {
        PointCloud {
            points,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// The points at `keep` (indices) with their attributes.
    pub fn subset(&self, keep: &[usize]) -> PointCloud {
        fn pick<T: Copy>(v: &[T], keep: &[usize]) -> Vec<T> {
            keep.iter().map(|&i| v[i]).collect()
        }
        PointCloud {
            points: pick(&self.points, keep),
            colors: self.colors.as_deref().map(|c| pick(c, keep)),
            confidence: self.confidence.as_deref().map(|c| pick(c, keep)),
            normals: self.normals.as_deref().map(|c| pick(c, keep)),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Number of points with a non-finite coordinate.
    pub fn count_non_finite(&self) -> usize {
        self.points
            .iter()
            .filter(|p| !p.iter().all(|c| c.is_finite()))
            .count()
    }

    /// Checks that every attribute has one entry per point (a caller-built cloud may not).
    pub fn check_lengths(&self) -> std::result::Result<(), String> {
        let n = self.points.len();
        let lens = [
            ("colors", self.colors.as_ref().map(Vec::len)),
            ("confidence", self.confidence.as_ref().map(Vec::len)),
            ("normals", self.normals.as_ref().map(Vec::len)),
        ];
        for (what, len) in lens {
            if let Some(len) = len {
                if len != n {
                    return Err(format!("{what} has {len} entries for {n} points"));
                }
            }
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Decode one value from the front of `b` (which holds at least `size()` bytes).
    fn decode(self, b: &[u8], big_endian: bool) -> f64 {
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                if big_endian {
                    <$t>::from_be_bytes(a) as f64
                } else {
                    <$t>::from_le_bytes(a) as f64
                }
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => get!(i16, 2),
            Scalar::U16 => get!(u16, 2),
            Scalar::I32 => get!(i32, 4),
            Scalar::U32 => get!(u32, 4),
            Scalar::F32 => get!(f32, 4),
            Scalar::F64 => get!(f64, 8),
        }
    }
}

#[derive(Clone, Debug)]
enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    kind: PropKind,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the body.
    body_start: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header> {
    let mut pos = 0usize;
    let next_line = |pos: &mut usize| -> Option<String> {
        if *pos >= bytes.len() {
            return None;
        }
        let end = bytes[*pos..]
            .iter()
            .position(|&c| c == b'\n')
            .map(|k| *pos + k);
        let (line, next) = match end {
            Some(e) => (&bytes[*pos..e], e + 1),
            None => (&bytes[*pos..], bytes.len()),
        };
        *pos = next;
        Some(
            String::from_utf8_lossy(line)
                .trim_end_matches('\r')
                .trim()
                .to_string(),
        )
    };
    if next_line(&mut pos).as_deref() != Some("ply") {
        return Err(IoError::format(
            path,
            "not a PLY file (first line is not `ply`)",
        ));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut line_index = 1usize;
    loop {
        let Some(line) = next_line(&mut pos) else {
            return Err(IoError::format(path, "PLY header has no `end_header`"));
        };
        line_index += 1;
        let toks: Vec<&str> = line.split_whitespace().collect();
        match toks.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                encoding = Some(match toks.get(1).copied() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLe,
                    Some("binary_big_endian") => Encoding::BinaryBe,
                    other => {
                        return Err(IoError::line(
                            path,
                            line_index,
                            format!("unknown PLY format {other:?}"),
                        ))
                    }
                });
            }
            Some("element") => {
                let (Some(name), Some(count)) = (toks.get(1), toks.get(2)) else {
                    return Err(IoError::line(
                        path,
                        line_index,
                        "`element` needs a name and a count",
                    ));
                };
                let count = count.parse::<usize>().map_err(|_| {
                    IoError::line(
                        path,
                        line_index,
                        format!("element count {count:?} is not a number"),
                    )
                })?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let Some(element) = elements.last_mut() else {
                    return Err(IoError::line(
                        path,
                        line_index,
                        "`property` before any `element`",
                    ));
                };
                let bad = || {
                    IoError::line(
                        path,
                        line_index,
                        format!("malformed property line {line:?}"),
                    )
                };
                let kind = if toks.get(1) == Some(&"list") {
                    let count = toks.get(2).and_then(|t| Scalar::parse(t)).ok_or_else(bad)?;
                    let item = toks.get(3).and_then(|t| Scalar::parse(t)).ok_or_else(bad)?;
                    if count.is_float() {
                        return Err(bad());
                    }
                    PropKind::List { count, item }
                } else {
                    PropKind::Scalar(toks.get(1).and_then(|t| Scalar::parse(t)).ok_or_else(bad)?)
                };
                let name = toks.last().filter(|_| toks.len() >= 3).ok_or_else(bad)?;
                element.props.push(Property {
                    name: name.to_string(),
                    kind,
                });
            }
            Some("end_header") => break,
            Some(other) => {
                return Err(IoError::line(
                    path,
                    line_index,
                    format!("unexpected PLY header keyword {other:?}"),
                ))
            }
        }
    }
    let encoding =
        encoding.ok_or_else(|| IoError::format(path, "PLY header has no `format` line"))?;
    Ok(Header {
        encoding,
        elements,
        body_start: pos,
    })
}

/// Which vertex properties feed which attribute.
struct VertexLayout {
    xyz: [usize; 3],
    rgb: Option<[usize; 3]>,
    confidence: Option<usize>,
    normal: Option<[usize; 3]>,
}

impl VertexLayout {
    fn of(element: &Element, path: &Path) -> Result<VertexLayout> {
        let find = |names: &[&str]| -> Option<usize> {
            element.props.iter().position(|p| {
                names.contains(&p.name.as_str()) && matches!(p.kind, PropKind::Scalar(_))
            })
        };
        let find3 = |a: &[&str], b: &[&str], c: &[&str]| -> Option<[usize; 3]> {
            Some([find(a)?, find(b)?, find(c)?])
        };
        let xyz = find3(&["x"], &["y"], &["z"]).ok_or_else(|| {
            IoError::format(path, "the vertex element has no scalar x, y, z properties")
        })?;
        Ok(VertexLayout {
            xyz,
            rgb: find3(
                &["red", "r", "diffuse_red"],
                &["green", "g", "diffuse_green"],
                &["blue", "b", "diffuse_blue"],
            ),
            confidence: find(&["confidence", "conf"]),
            normal: find3(&["nx"], &["ny"], &["nz"]),
        })
    }
}

/// Colour channel to 8 bits: integers are taken as 8-bit (or 16-bit, scaled) values, floats as
/// fractions in [0, 1].
fn to_u8(v: f64, kind: Scalar) -> u8 {
    let scaled = match kind {
        Scalar::F32 | Scalar::F64 => v * 255.0,
        Scalar::U16 | Scalar::I16 | Scalar::U32 | Scalar::I32 => v / 257.0,
        _ => v,
    };
    scaled.round().clamp(0.0, 255.0) as u8
}

fn prop_scalar(element: &Element, k: usize) -> Scalar {
    match element.props[k].kind {
        PropKind::Scalar(s) => s,
        PropKind::List { .. } => unreachable!("layout only picks scalar properties"),
    }
}

/// Collects the decoded vertex values into a cloud.
struct Collector<'a> {
    element: &'a Element,
    layout: VertexLayout,
    cloud: PointCloud,
}

impl<'a> Collector<'a> {
    /// Reserves room for at most `body_len` vertices: the header may claim any count, and
    /// each vertex takes at least one byte of the body, so a count beyond that is truncated
    /// anyway (and reserving it could exhaust memory before the truncation is seen).
    fn new(element: &'a Element, layout: VertexLayout, body_len: usize) -> Self {
        let n = element.count.min(body_len);
        let cloud = PointCloud {
            points: Vec::with_capacity(n),
            colors: layout.rgb.map(|_| Vec::with_capacity(n)),
            confidence: layout.confidence.map(|_| Vec::with_capacity(n)),
            normals: layout.normal.map(|_| Vec::with_capacity(n)),
        };
        Collector {
            element,
            layout,
            cloud,
        }
    }

    /// `values[k]` is the value of scalar property k of one vertex.
    fn push(&mut self, values: &[f64]) {
        let l = &self.layout;
        self.cloud
            .points
            .push([values[l.xyz[0]], values[l.xyz[1]], values[l.xyz[2]]]);
        if let (Some(rgb), Some(colors)) = (l.rgb, self.cloud.colors.as_mut()) {
            colors.push(std::array::from_fn(|c| {
                to_u8(values[rgb[c]], prop_scalar(self.element, rgb[c]))
            }));
        }
        if let (Some(k), Some(conf)) = (l.confidence, self.cloud.confidence.as_mut()) {
            conf.push(values[k] as f32);
        }
        if let (Some(n), Some(normals)) = (l.normal, self.cloud.normals.as_mut()) {
            normals.push([
                values[n[0]] as f32,
                values[n[1]] as f32,
                values[n[2]] as f32,
            ]);
        }
    }
}

/// Parse a PLY file held in memory. `path` is used in error messages only.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<PointCloud> {
    let header = parse_header(bytes, path)?;
    let vertex_at = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| IoError::format(path, "PLY file has no `vertex` element"))?;
    let vertex = &header.elements[vertex_at];
    let layout = VertexLayout::of(vertex, path)?;
    let body = &bytes[header.body_start..];
    match header.encoding {
        Encoding::Ascii => parse_ascii(body, &header.elements, vertex_at, layout, path),
        Encoding::BinaryLe => parse_binary(body, &header.elements, vertex_at, layout, false, path),
        Encoding::BinaryBe => parse_binary(body, &header.elements, vertex_at, layout, true, path),
    }
}

fn parse_ascii(
    body: &[u8],
    elements: &[Element],
    vertex_at: usize,
    layout: VertexLayout,
    path: &Path,
) -> Result<PointCloud> {
    let text = std::str::from_utf8(body)
        .map_err(|_| IoError::format(path, "ASCII PLY body is not valid text"))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    // Records before the vertex element: one line each, whatever they hold.
    for element in &elements[..vertex_at] {
        for _ in 0..element.count {
            if lines.next().is_none() {
                return Err(IoError::format(
                    path,
                    format!("file ends inside element `{}`", element.name),
                ));
            }
        }
    }
    let vertex = &elements[vertex_at];
    let mut collector = Collector::new(vertex, layout, body.len());
    let mut values = vec![0.0f64; vertex.props.len()];
    for i in 0..vertex.count {
        let Some((ln, line)) = lines.next() else {
            return Err(IoError::format(
                path,
                format!("file ends after {i} of {} vertices", vertex.count),
            ));
        };
        let mut toks = line.split_ascii_whitespace();
        for (k, prop) in vertex.props.iter().enumerate() {
            let mut next = || -> Result<f64> {
                let tok = toks.next().ok_or_else(|| {
                    IoError::format(path, format!("body line {}: too few values", ln + 1))
                })?;
                tok.parse::<f64>().map_err(|_| {
                    IoError::format(
                        path,
                        format!("body line {}: {tok:?} is not a number", ln + 1),
                    )
                })
            };
            match prop.kind {
                PropKind::Scalar(_) => values[k] = next()?,
                PropKind::List { .. } => {
                    let n = next()?;
                    for _ in 0..(n.max(0.0) as usize) {
                        next()?;
                    }
                }
            }
        }
        collector.push(&values);
    }
    Ok(collector.cloud)
}

/// Byte length of one record of `element` starting at `b`, or `None` when `b` is too short.
fn record_len(element: &Element, b: &[u8], big_endian: bool) -> Option<usize> {
    let mut off = 0usize;
    for prop in &element.props {
        match prop.kind {
            PropKind::Scalar(s) => off += s.size(),
            PropKind::List { count, item } => {
                let n = count.decode(b.get(off..off + count.size())?, big_endian);
                off += count.size() + (n.max(0.0) as usize) * item.size();
            }
        }
        if off > b.len() {
            return None;
        }
    }
    Some(off)
}

fn parse_binary(
    body: &[u8],
    elements: &[Element],
    vertex_at: usize,
    layout: VertexLayout,
    big_endian: bool,
    path: &Path,
) -> Result<PointCloud> {
    let mut off = 0usize;
    // Records of an element without properties take no bytes: there is nothing to skip,
    // however many the header claims (counting them one by one could take forever).
    for element in elements[..vertex_at].iter().filter(|e| !e.props.is_empty()) {
        for _ in 0..element.count {
            let len = record_len(element, &body[off..], big_endian).ok_or_else(|| {
                IoError::format(path, format!("file ends inside element `{}`", element.name))
            })?;
            off += len;
        }
    }
    let vertex = &elements[vertex_at];
    let fixed = vertex
        .props
        .iter()
        .all(|p| matches!(p.kind, PropKind::Scalar(_)));
    let mut collector = Collector::new(vertex, layout, body.len());
    let mut values = vec![0.0f64; vertex.props.len()];
    let truncated = |i: usize| {
        IoError::format(
            path,
            format!("file ends after {i} of {} vertices", vertex.count),
        )
    };
    if fixed {
        // The usual case: a fixed record size, so the body is a table.
        let offsets: Vec<(usize, Scalar)> = vertex
            .props
            .iter()
            .scan(0usize, |o, p| {
                let s = match p.kind {
                    PropKind::Scalar(s) => s,
                    PropKind::List { .. } => unreachable!("checked above"),
                };
                let at = *o;
                *o += s.size();
                Some((at, s))
            })
            .collect();
        let stride: usize = offsets.iter().map(|(_, s)| s.size()).sum();
        let need = stride
            .checked_mul(vertex.count)
            .ok_or_else(|| truncated(0))?;
        let end = off.checked_add(need).ok_or_else(|| truncated(0))?;
        let table = body
            .get(off..end)
            .ok_or_else(|| truncated(body.len().saturating_sub(off) / stride.max(1)))?;
        for record in table.chunks_exact(stride.max(1)) {
            for (k, &(at, s)) in offsets.iter().enumerate() {
                values[k] = s.decode(&record[at..], big_endian);
            }
            collector.push(&values);
        }
    } else {
        for i in 0..vertex.count {
            let rec = &body[off.min(body.len())..];
            let len = record_len(vertex, rec, big_endian).ok_or_else(|| truncated(i))?;
            let mut at = 0usize;
            for (k, prop) in vertex.props.iter().enumerate() {
                match prop.kind {
                    PropKind::Scalar(s) => {
                        values[k] = s.decode(&rec[at..], big_endian);
                        at += s.size();
                    }
                    PropKind::List { count, item } => {
                        let n = count.decode(&rec[at..], big_endian).max(0.0) as usize;
                        at += count.size() + n * item.size();
                    }
                }
            }
            collector.push(&values);
            off += len;
        }
    }
    Ok(collector.cloud)
}

/// Read a PLY point cloud.
pub fn read_ply(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    parse_ply(&bytes, path)
}

/// Precision of the coordinates written to a PLY file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CoordPrecision {
    /// 32-bit floats: a quarter less disk and what most viewers expect; in a local frame the
    /// spacing of representable values is under 1 mm up to 8 km from the origin.
    #[default]
    Float,
    /// 64-bit floats: exact round trip of the in-memory coordinates.
    Double,
}

/// Encode a cloud as binary little-endian PLY (x y z, then `red green blue` uchar,
/// `confidence` float and `nx ny nz` float for the attributes that are present).
pub fn encode_ply(
    cloud: &PointCloud,
    precision: CoordPrecision,
) -> std::result::Result<Vec<u8>, String> {
    let mut out = Vec::new();
    encode_ply_into(cloud, precision, &mut out).map_err(|e| e.to_string())?;
    Ok(out)
}

/// Stream the PLY encoding of `cloud` into `w` (no copy of the whole file in memory).
fn encode_ply_into(
    cloud: &PointCloud,
    precision: CoordPrecision,
    w: &mut impl std::io::Write,
) -> std::io::Result<()> {
    cloud
        .check_lengths()
        .map_err(|m| std::io::Error::new(std::io::ErrorKind::InvalidInput, m))?;
    let coord = match precision {
        CoordPrecision::Float => "float",
        CoordPrecision::Double => "double",
    };
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\n",
        cloud.len()
    );
    for axis in ["x", "y", "z"] {
        header.push_str(&format!("property {coord} {axis}\n"));
    }
    if cloud.colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if cloud.confidence.is_some() {
        header.push_str("property float confidence\n");
    }
    if cloud.normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    header.push_str("end_header\n");
    w.write_all(header.as_bytes())?;
    let mut rec = Vec::with_capacity(64);
    for (i, p) in cloud.points.iter().enumerate() {
        rec.clear();
        for &c in p {
            match precision {
                CoordPrecision::Float => rec.extend_from_slice(&(c as f32).to_le_bytes()),
                CoordPrecision::Double => rec.extend_from_slice(&c.to_le_bytes()),
            }
        }
        if let Some(colors) = &cloud.colors {
            rec.extend_from_slice(&colors[i]);
        }
        if let Some(conf) = &cloud.confidence {
            rec.extend_from_slice(&conf[i].to_le_bytes());
        }
        if let Some(normals) = &cloud.normals {
            for c in normals[i] {
                rec.extend_from_slice(&c.to_le_bytes());
            }
        }
        w.write_all(&rec)?;
    }
    Ok(())
}

/// Write a cloud as binary little-endian PLY, streamed through a buffer.
pub fn write_ply(path: &Path, cloud: &PointCloud, precision: CoordPrecision) -> Result<()> {
    cloud
        .check_lengths()
        .map_err(|m| IoError::format(path, m))?;
    let mut file = std::io::BufWriter::with_capacity(
        1 << 20,
        std::fs::File::create(path).map_err(|e| IoError::io(path, e))?,
    );
    encode_ply_into(cloud, precision, &mut file)
        .and_then(|_| file.flush())
        .map_err(|e| IoError::io(path, e))
}

/// Writes as one PLY file the clouds of `parts` one after the other: binary little-endian PLY
/// files of one vertex element with the same properties (as [`write_ply`] writes them), whose
/// records are copied, not decoded. The file is the one [`write_ply`] writes for the clouds
/// concatenated. Atomic; returns the points written.
pub fn write_ply_from_parts(path: &Path, parts: &[PathBuf]) -> Result<u64> {
    // The count's line, with the newline before it so that no comment can match.
    let vertex_line = |n: usize| format!("\nelement vertex {n}\n");
    let mut heads = Vec::with_capacity(parts.len());
    for part in parts {
        let head = part_header(part)?;
        // The same properties: the headers agree but for the count.
        if let Some(first) = heads.first() {
            let shape = |h: &PartHeader| h.text.replacen(&vertex_line(h.count), "", 1);
            if shape(first) != shape(&head) {
                return Err(IoError::format(
                    part,
                    format!("its properties differ from those of {}", parts[0].display()),
                ));
            }
        }
        heads.push(head);
    }
    let Some(first) = heads.first() else {
        return Err(IoError::format(path, "no PLY parts to put together"));
    };
    let total: usize = heads.iter().map(|h| h.count).sum();
    let header = first
        .text
        .replacen(&vertex_line(first.count), &vertex_line(total), 1);
    crate::atomic::write_atomic_seekable(path, |w| {
        use std::io::{Read, Seek, SeekFrom};
        w.write_all(header.as_bytes())?;
        for (part, head) in parts.iter().zip(&heads) {
            let named =
                |e: std::io::Error| std::io::Error::other(format!("{}: {e}", part.display()));
            let mut f = std::fs::File::open(part).map_err(named)?;
            f.seek(SeekFrom::Start(head.text.len() as u64))
                .map_err(named)?;
            let copied = std::io::copy(&mut f.take(head.body), w).map_err(named)?;
            if copied != head.body {
                return Err(named(std::io::Error::other(
                    "shorter than when it was read",
                )));
            }
        }
        Ok(())
    })?;
    Ok(total as u64)
}

/// What [`write_ply_from_parts`] needs of a part: its header's text, its points, the bytes
/// of its records.
struct PartHeader {
    text: String,
    count: usize,
    body: u64,
}

/// Bytes read to find a part's header (ours are a few hundred).
const PART_HEADER_MAX: u64 = 64 * 1024;

/// A binary little-endian PLY file of one vertex element with fixed-size records, as
/// [`write_ply`] writes: its header, the bytes it was parsed from, the record length and the
/// bytes of the records. `bad` says what is wrong with another file.
struct VertexTable {
    prefix: Vec<u8>,
    header: Header,
    record: u64,
    body: u64,
}

fn vertex_table(path: &Path, bad: &str) -> Result<VertexTable> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    let len = f.metadata().map_err(|e| IoError::io(path, e))?.len();
    let mut prefix = Vec::new();
    f.take(PART_HEADER_MAX)
        .read_to_end(&mut prefix)
        .map_err(|e| IoError::io(path, e))?;
    let h = parse_header(&prefix, path)?;
    let refuse = |m: &str| Err(IoError::format(path, format!("{bad}: {m}")));
    if h.encoding != Encoding::BinaryLe {
        return refuse("not binary little-endian");
    }
    let [vertex] = &h.elements[..] else {
        return refuse("not one vertex element");
    };
    if vertex.name != "vertex" {
        return refuse("not one vertex element");
    }
    let mut record = 0u64;
    for p in &vertex.props {
        match p.kind {
            PropKind::Scalar(s) => record += s.size() as u64,
            PropKind::List { .. } => return refuse("a list property"),
        }
    }
    let body = len - h.body_start as u64;
    if body != vertex.count as u64 * record {
        return Err(IoError::format(
            path,
            format!(
                "{body} bytes of records, {} points of {record} bytes expected",
                vertex.count
            ),
        ));
    }
    Ok(VertexTable {
        prefix,
        header: h,
        record,
        body,
    })
}

/// A part's header, refusing what [`write_ply_from_parts`] cannot copy: another encoding or
/// element, list properties, records of the wrong length.
fn part_header(path: &Path) -> Result<PartHeader> {
    let table = vertex_table(path, "cannot be put together")?;
    let count = table.header.elements[0].count;
    // Copied as it is: a header that is not UTF-8 is refused rather than changed.
    let bad = |m: &str| {
        Err(IoError::format(
            path,
            format!("cannot be put together: {m}"),
        ))
    };
    let Ok(text) = String::from_utf8(table.prefix[..table.header.body_start].to_vec()) else {
        return bad("its header is not UTF-8");
    };
    if !text.contains(&format!("\nelement vertex {count}\n")) {
        return bad("its count is not on an `element vertex` line of its own");
    }
    Ok(PartHeader {
        text,
        count,
        body: table.body,
    })
}

/// The vertices of a binary little-endian PLY file of one vertex element with fixed-size
/// records (as [`write_ply`] writes), from its header (the records' length checked).
pub fn ply_vertex_count(path: &Path) -> Result<usize> {
    Ok(vertex_table(path, "not a table of vertices")?
        .header
        .elements[0]
        .count)
}

/// The vertices at `indices` (ascending, each below the file's count) of a binary
/// little-endian PLY file of one vertex element with fixed-size records (as [`write_ply`]
/// writes), read record by record without reading the rest of the file.
pub fn read_ply_at(path: &Path, indices: &[usize]) -> Result<PointCloud> {
    use std::io::{Read, Seek, SeekFrom};
    let table = vertex_table(path, "cannot be read by index")?;
    let vertex = &table.header.elements[0];
    if indices.windows(2).any(|w| w[0] >= w[1]) {
        return Err(IoError::format(path, "vertices asked for out of order"));
    }
    if let Some(&last) = indices.last().filter(|&&i| i >= vertex.count) {
        return Err(IoError::format(
            path,
            format!("vertex {last} asked for, the file has {}", vertex.count),
        ));
    }
    let layout = VertexLayout::of(vertex, path)?;
    let offsets: Vec<(usize, Scalar)> = vertex
        .props
        .iter()
        .scan(0usize, |o, p| {
            let PropKind::Scalar(s) = p.kind else {
                unreachable!("checked by vertex_table")
            };
            let at = *o;
            *o += s.size();
            Some((at, s))
        })
        .collect();
    let mut collector = Collector::new(vertex, layout, indices.len());
    let io = |e| IoError::io(path, e);
    let file = std::fs::File::open(path).map_err(io)?;
    let mut reader = std::io::BufReader::new(file);
    let start = table.header.body_start as u64;
    let mut record = vec![0u8; table.record as usize];
    let mut values = vec![0.0f64; vertex.props.len()];
    let mut at = 0u64;
    reader.seek(SeekFrom::Start(start)).map_err(io)?;
    for &i in indices {
        let want = i as u64 * table.record;
        // Forward within the buffer where it can: most gaps are a few records.
        reader.seek_relative((want - at) as i64).map_err(io)?;
        reader.read_exact(&mut record).map_err(io)?;
        at = want + table.record;
        for (k, &(off, s)) in offsets.iter().enumerate() {
            values[k] = s.decode(&record[off..], false);
        }
        collector.push(&values);
    }
    Ok(collector.cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("t.ply")
    }

    #[test]
    fn ascii_with_colours_and_a_face_element() {
        let text = "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 2\nproperty double x\nproperty double y\n\
                    property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
                    element face 1\nproperty list uchar int vertex_indices\nend_header\n\
                    1.5 2 3 255 0 10\n-4 5e-1 6 1 2 3\n3 0 1 1\n";
        let c = parse_ply(text.as_bytes(), p()).unwrap();
        assert_eq!(c.points, vec![[1.5, 2.0, 3.0], [-4.0, 0.5, 6.0]]);
        assert_eq!(c.colors.unwrap(), vec![[255, 0, 10], [1, 2, 3]]);
        assert!(c.confidence.is_none() && c.normals.is_none());
    }

    #[test]
    fn big_endian_float_with_list_before_vertices() {
        let mut bytes = b"ply\r\nformat binary_big_endian 1.0\r\nelement camera 1\r\nproperty list uchar float k\r\n\
                          element vertex 2\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
                          property float confidence\r\nend_header\r\n"
            .to_vec();
        bytes.push(2);
        bytes.extend_from_slice(&1.0f32.to_be_bytes());
        bytes.extend_from_slice(&2.0f32.to_be_bytes());
        for v in [1.0f32, 2.0, 3.0, 0.5, -1.0, -2.0, -3.0, 0.25] {
            bytes.extend_from_slice(&v.to_be_bytes());
        }
        let c = parse_ply(&bytes, p()).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [-1.0, -2.0, -3.0]]);
        assert_eq!(c.confidence.unwrap(), vec![0.5, 0.25]);
    }

    #[test]
    fn writer_round_trips_every_attribute() {
        let cloud = PointCloud {
            points: vec![[0.1, 1e3 + 0.123456789, -7.0], [1.0, 2.0, 3.0]],
            colors: Some(vec![[1, 2, 3], [250, 251, 252]]),
            confidence: Some(vec![0.5, 2.0]),
            normals: Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
        };
        let back = parse_ply(&encode_ply(&cloud, CoordPrecision::Double).unwrap(), p()).unwrap();
        assert_eq!(back, cloud);
        let single = parse_ply(&encode_ply(&cloud, CoordPrecision::Float).unwrap(), p()).unwrap();
        assert!((single.points[0][1] - cloud.points[0][1]).abs() < 1e-4);
        let bad = PointCloud {
            colors: Some(vec![[0, 0, 0]]),
            ..cloud
        };
        assert!(encode_ply(&bad, CoordPrecision::Float)
            .unwrap_err()
            .contains("colors"));
    }

    #[test]
    fn malformed_files_are_errors_not_panics() {
        let cases: &[&[u8]] = &[
            b"",
            b"plyx\n",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 nope\n",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999999999999999\nproperty float x\nend_header\n",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty list uchar float x\nproperty float y\nproperty float z\nend_header\n\xff",
            b"ply\nformat utf9 1.0\nend_header\n",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
        ];
        for (i, case) in cases.iter().enumerate() {
            let err = parse_ply(case, Path::new("bad.ply"));
            assert!(err.is_err(), "case {i} parsed");
            assert!(err.unwrap_err().to_string().contains("bad.ply"));
        }
    }

    /// Found reading the size handling for `geoff3d bench fuzz`: a vertex count far beyond
    /// the body was reserved up front (an allocation failure aborts the process), and the
    /// zero-byte records of a property-less element were skipped one by one (a near-endless
    /// loop).
    #[test]
    fn absurd_counts_are_refused_quickly() {
        let huge_ascii = b"ply\nformat ascii 1.0\nelement vertex 4000000000000000\n\
            property float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n";
        let huge_binary =
            b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000000000\n\
            property float x\nproperty float y\nproperty float z\nproperty list uchar int i\n\
            end_header\n\0\0\0\0\0\0\0\0\0\0\0\0\0";
        let empty_element = b"ply\nformat binary_little_endian 1.0\nelement pad 18446744073709551615\n\
            element vertex 1\nproperty uchar x\nproperty uchar y\nproperty uchar z\nend_header\n\x01\x02\x03";
        for case in [&huge_ascii[..], &huge_binary[..]] {
            let err = parse_ply(case, Path::new("big.ply"))
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("big.ply") && err.contains("file ends after 1 of"),
                "{err}"
            );
        }
        let c = parse_ply(empty_element, p()).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0]]);
    }

    fn cloud(range: std::ops::Range<usize>, colors: bool) -> PointCloud {
        let points: Vec<[f64; 3]> = range
            .clone()
            .map(|i| [i as f64 * 0.5, -(i as f64), 3.25])
            .collect();
        PointCloud {
            colors: colors.then(|| range.clone().map(|i| [i as u8, 7, 9]).collect()),
            confidence: Some(range.map(|i| i as f32 * 0.1).collect()),
            normals: None,
            points,
        }
    }

    fn concat(parts: &[PointCloud]) -> PointCloud {
        let mut out = cloud(0..0, true);
        for c in parts {
            out.points.extend(&c.points);
            out.colors
                .as_mut()
                .unwrap()
                .extend(c.colors.as_ref().unwrap());
            out.confidence
                .as_mut()
                .unwrap()
                .extend(c.confidence.as_ref().unwrap());
        }
        out
    }

    #[test]
    fn vertices_read_by_index_are_those_of_the_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        for colors in [true, false] {
            let whole = cloud(0..5000, colors);
            let path = dir.path().join("c.ply");
            write_ply(&path, &whole, CoordPrecision::Float).unwrap();
            let all = read_ply(&path).unwrap();
            let keep: Vec<usize> = (0..5000).filter(|i| i % 7 == 3 || *i == 4999).collect();
            let some = read_ply_at(&path, &keep).unwrap();
            assert_eq!(some, all.subset(&keep));
            assert!(read_ply_at(&path, &[]).unwrap().is_empty());
            let e = read_ply_at(&path, &[3, 2]).unwrap_err().to_string();
            assert!(e.contains("out of order"), "{e}");
            let e = read_ply_at(&path, &[5000]).unwrap_err().to_string();
            assert!(e.contains("c.ply") && e.contains("5000"), "{e}");
        }
    }

    #[test]
    fn parts_put_together_are_the_file_of_the_clouds_concatenated() {
        let dir = tempfile::tempdir().unwrap();
        let clouds = [cloud(0..5, true), cloud(5..5, true), cloud(5..1005, true)];
        let files: Vec<PathBuf> = clouds
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let f = dir.path().join(format!("band_{k}.ply"));
                write_ply(&f, c, CoordPrecision::Float).unwrap();
                f
            })
            .collect();
        let whole = dir.path().join("whole.ply");
        write_ply(&whole, &concat(&clouds), CoordPrecision::Float).unwrap();
        let assembled = dir.path().join("assembled.ply");
        assert_eq!(write_ply_from_parts(&assembled, &files).unwrap(), 1005);
        assert_eq!(
            std::fs::read(&assembled).unwrap(),
            std::fs::read(&whole).unwrap()
        );
    }

    #[test]
    fn parts_that_cannot_be_copied_together_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let put = |name: &str, bytes: &[u8]| {
            let f = dir.path().join(name);
            std::fs::write(&f, bytes).unwrap();
            f
        };
        let good = dir.path().join("good.ply");
        write_ply(&good, &cloud(0..3, true), CoordPrecision::Float).unwrap();
        let grey = dir.path().join("grey.ply");
        write_ply(&grey, &cloud(0..3, false), CoordPrecision::Float).unwrap();
        let double = dir.path().join("double.ply");
        write_ply(&double, &cloud(0..3, true), CoordPrecision::Double).unwrap();
        let bytes = std::fs::read(&good).unwrap();
        let cut = put("cut.ply", &bytes[..bytes.len() - 2]);
        let ascii = put(
            "ascii.ply",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
              property float z\nend_header\n1 2 3\n",
        );
        let faces = put(
            "faces.ply",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n\
              element face 0\nproperty list uchar int vertex_indices\nend_header\n",
        );
        let out = dir.path().join("points.ply");
        for (bad, why) in [
            (&grey, "properties differ"),
            (&double, "properties differ"),
            (&cut, "bytes of records"),
            (&ascii, "binary little-endian"),
            (&faces, "one vertex element"),
        ] {
            let err = write_ply_from_parts(&out, &[good.clone(), bad.clone()]).unwrap_err();
            let text = err.to_string();
            assert!(text.contains(why), "{text}");
            assert!(
                text.contains(bad.file_name().unwrap().to_str().unwrap()),
                "{text}"
            );
        }
        let gone = dir.path().join("gone.ply");
        assert!(write_ply_from_parts(&out, &[good, gone]).is_err());
        assert!(write_ply_from_parts(&out, &[]).is_err());
        assert!(!out.exists());
    }
}
