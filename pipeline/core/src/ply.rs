//! PLY (Stanford polygon format) input and output for point clouds and triangle meshes.
//!
//! Reading understands the three encodings of PLY 1.0 (`ascii`, `binary_little_endian`,
//! `binary_big_endian`), every scalar type and its sized alias, any number of elements in any
//! order, and list properties. Only the `vertex` element (positions, colours, normals) and the
//! `face` element (vertex index lists, fan-triangulated) are kept; everything else is skipped.
//! Malformed input of any kind is reported as a [`PlyError`], never a panic.
//!
//! Writing produces `x y z` (float), `red green blue` (uchar) and, when the cloud holds at least
//! one known normal, `nx ny nz` (float), in ASCII or binary little-endian.

use std::borrow::Cow;
use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Read, Write};
use std::path::Path;

use glam::Vec3;

use crate::cloud::PointCloud;

/// Longest header line accepted, in bytes; guards against reading a binary blob as one line.
const MAX_HEADER_LINE: usize = 64 * 1024;
/// Longest ASCII data token accepted, in bytes.
const MAX_TOKEN: usize = 1024;
/// At most this many points are reserved up front, whatever the header claims.
const MAX_RESERVE: usize = 1 << 22;

/// Everything we read from a PLY file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlyData {
    /// The vertices. Colours are `[255, 255, 255]` when the file has none, normals `Vec3::ZERO`
    /// when the file has none.
    pub cloud: PointCloud,
    /// True when the vertex element has all three colour properties.
    pub has_colors: bool,
    /// True when the vertex element has all three of `nx`, `ny`, `nz`.
    pub has_normals: bool,
    /// Triangles as vertex indices: polygons fan-triangulated, polygons with fewer than three
    /// vertices dropped. Empty when the file has no `face` element.
    pub faces: Vec<[u32; 3]>,
}

/// Why a PLY file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// The file could not be opened, read, created or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: io::Error,
    },
    /// The header is malformed or incomplete.
    #[error("{path}: header line {line}: {message}")]
    Header {
        /// The file.
        path: String,
        /// 1-based header line where the problem was found.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// An element the reader needs is absent from the header.
    #[error("{path}: no element {element}")]
    MissingElement {
        /// The file.
        path: String,
        /// The element's name.
        element: String,
    },
    /// A property the reader needs is absent from its element.
    #[error("{path}: element {element} has no property {property}")]
    MissingProperty {
        /// The file.
        path: String,
        /// The element's name.
        element: String,
        /// The missing property's name.
        property: String,
    },
    /// The body is truncated or holds something that is not a valid value.
    #[error("{path}: {element} {index}: {message}")]
    Data {
        /// The file.
        path: String,
        /// The element being read.
        element: String,
        /// 0-based index of the record within its element.
        index: usize,
        /// What is wrong, naming the property.
        message: String,
    },
    /// A vertex has a NaN or infinite coordinate, normal component or float colour (also after
    /// conversion of a `double` to `f32`).
    #[error("{path}: vertex {index}: property {property} is not finite")]
    NonFinite {
        /// The file.
        path: String,
        /// 0-based vertex index.
        index: usize,
        /// The offending property.
        property: String,
    },
    /// A face refers to a vertex that does not exist.
    #[error("{path}: face {face}: vertex index {vertex} out of range ({vertex_count} vertices)")]
    FaceIndex {
        /// The file.
        path: String,
        /// 0-based face index.
        face: usize,
        /// The offending vertex index.
        vertex: u32,
        /// Number of vertices the file declares.
        vertex_count: usize,
    },
}

/// Encoding of a written PLY file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyFormat {
    /// `format ascii 1.0`: human-readable, floats written in shortest round-trip form.
    Ascii,
    /// `format binary_little_endian 1.0`: compact and fast.
    BinaryLittleEndian,
}

// ---------------------------------------------------------------------------------------------
// Header model

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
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
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn is_integer(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }

    fn name(self) -> &'static str {
        match self {
            Self::I8 => "char",
            Self::U8 => "uchar",
            Self::I16 => "short",
            Self::U16 => "ushort",
            Self::I32 => "int",
            Self::U32 => "uint",
            Self::F32 => "float",
            Self::F64 => "double",
        }
    }

    /// Inclusive range of an integer type.
    fn range(self) -> (f64, f64) {
        match self {
            Self::I8 => (f64::from(i8::MIN), f64::from(i8::MAX)),
            Self::U8 => (0.0, f64::from(u8::MAX)),
            Self::I16 => (f64::from(i16::MIN), f64::from(i16::MAX)),
            Self::U16 => (0.0, f64::from(u16::MAX)),
            Self::I32 => (f64::from(i32::MIN), f64::from(i32::MAX)),
            Self::U32 => (0.0, f64::from(u32::MAX)),
            Self::F32 | Self::F64 => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    kind: Kind,
    /// Header line that declares it.
    line: usize,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
}

fn header_err(path: &str, line: usize, message: impl Into<String>) -> PlyError {
    PlyError::Header {
        path: path.to_owned(),
        line,
        message: message.into(),
    }
}

fn io_err(path: &str, source: io::Error) -> PlyError {
    PlyError::Io {
        path: path.to_owned(),
        source,
    }
}

fn parse_header<R: BufRead>(r: &mut R, path: &str) -> Result<Header, PlyError> {
    let mut buf = Vec::with_capacity(128);
    let mut lineno = 0usize;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        buf.clear();
        let n = (&mut *r)
            .take(MAX_HEADER_LINE as u64 + 1)
            .read_until(b'\n', &mut buf)
            .map_err(|e| io_err(path, e))?;
        if n == 0 {
            let message = if lineno == 0 {
                "empty file"
            } else {
                "end of file before end_header"
            };
            return Err(header_err(path, lineno + 1, message));
        }
        lineno += 1;
        if buf.len() > MAX_HEADER_LINE {
            return Err(header_err(
                path,
                lineno,
                format!("line longer than {MAX_HEADER_LINE} bytes"),
            ));
        }
        let text: Cow<str> = String::from_utf8_lossy(&buf);
        let text = text.trim();
        if lineno == 1 {
            if text != "ply" {
                return Err(header_err(
                    path,
                    1,
                    "not a PLY file: first line must be `ply`",
                ));
            }
            continue;
        }
        let mut words = text.split_ascii_whitespace();
        let Some(keyword) = words.next() else {
            continue;
        };
        let rest: Vec<&str> = words.collect();
        match keyword {
            "comment" | "obj_info" => {}
            "format" => {
                if encoding.is_some() {
                    return Err(header_err(path, lineno, "second format line"));
                }
                let [name, version] = rest[..] else {
                    return Err(header_err(path, lineno, "expected `format <encoding> 1.0`"));
                };
                let enc = match name {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::LittleEndian,
                    "binary_big_endian" => Encoding::BigEndian,
                    other => {
                        return Err(header_err(
                            path,
                            lineno,
                            format!("unknown format `{other}`"),
                        ));
                    }
                };
                if version != "1.0" && version != "1" {
                    return Err(header_err(
                        path,
                        lineno,
                        format!("unsupported version `{version}`"),
                    ));
                }
                encoding = Some(enc);
            }
            "element" => {
                let [name, count] = rest[..] else {
                    return Err(header_err(
                        path,
                        lineno,
                        "expected `element <name> <count>`",
                    ));
                };
                let count: usize = count.parse().map_err(|_| {
                    header_err(path, lineno, format!("element {name}: bad count `{count}`"))
                })?;
                if (name == "vertex" || name == "face") && elements.iter().any(|e| e.name == name) {
                    return Err(header_err(path, lineno, format!("second element {name}")));
                }
                elements.push(Element {
                    name: name.to_owned(),
                    count,
                    props: Vec::new(),
                });
            }
            "property" => {
                let Some(element) = elements.last_mut() else {
                    return Err(header_err(path, lineno, "property before any element"));
                };
                let ty = |s: &str| {
                    Scalar::parse(s).ok_or_else(|| {
                        header_err(path, lineno, format!("unknown property type `{s}`"))
                    })
                };
                let (kind, name) = match rest[..] {
                    ["list", count, item, name] => {
                        let count = ty(count)?;
                        if !count.is_integer() {
                            return Err(header_err(
                                path,
                                lineno,
                                format!("list {name}: count type must be an integer type"),
                            ));
                        }
                        (
                            Kind::List {
                                count,
                                item: ty(item)?,
                            },
                            name,
                        )
                    }
                    [t, name] if t != "list" => (Kind::Scalar(ty(t)?), name),
                    _ => {
                        return Err(header_err(
                            path,
                            lineno,
                            "expected `property <type> <name>` or \
                             `property list <count type> <item type> <name>`",
                        ));
                    }
                };
                if element.props.iter().any(|p| p.name == name) {
                    return Err(header_err(
                        path,
                        lineno,
                        format!("element {}: second property {name}", element.name),
                    ));
                }
                element.props.push(Property {
                    name: name.to_owned(),
                    kind,
                    line: lineno,
                });
            }
            "end_header" => {
                let Some(encoding) = encoding else {
                    return Err(header_err(path, lineno, "no format line before end_header"));
                };
                return Ok(Header { encoding, elements });
            }
            other => {
                return Err(header_err(
                    path,
                    lineno,
                    format!("unknown keyword `{other}`"),
                ));
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Value sources

/// Why one value could not be read.
enum Fail {
    Eof,
    Io(io::Error),
    Bad(String),
}

impl From<io::Error> for Fail {
    fn from(e: io::Error) -> Self {
        if e.kind() == io::ErrorKind::UnexpectedEof {
            Self::Eof
        } else {
            Self::Io(e)
        }
    }
}

/// A stream of scalar values in one of the PLY encodings. Every PLY scalar fits an `f64`
/// exactly.
trait Values {
    fn value(&mut self, t: Scalar) -> Result<f64, Fail>;
}

/// Binary values; `BIG` selects big-endian byte order.
struct Binary<R, const BIG: bool> {
    r: R,
}

impl<R: BufRead, const BIG: bool> Values for Binary<R, BIG> {
    #[inline]
    fn value(&mut self, t: Scalar) -> Result<f64, Fail> {
        macro_rules! rd {
            ($ty:ty, $n:expr) => {{
                let mut b = [0u8; $n];
                self.r.read_exact(&mut b)?;
                f64::from(if BIG {
                    <$ty>::from_be_bytes(b)
                } else {
                    <$ty>::from_le_bytes(b)
                })
            }};
        }
        Ok(match t {
            Scalar::I8 => rd!(i8, 1),
            Scalar::U8 => rd!(u8, 1),
            Scalar::I16 => rd!(i16, 2),
            Scalar::U16 => rd!(u16, 2),
            Scalar::I32 => rd!(i32, 4),
            Scalar::U32 => rd!(u32, 4),
            Scalar::F32 => rd!(f32, 4),
            Scalar::F64 => {
                let mut b = [0u8; 8];
                self.r.read_exact(&mut b)?;
                if BIG {
                    f64::from_be_bytes(b)
                } else {
                    f64::from_le_bytes(b)
                }
            }
        })
    }
}

/// Whitespace-separated ASCII values; one reused token buffer, no allocation per value.
struct Ascii<R> {
    r: R,
    tok: Vec<u8>,
}

impl<R: BufRead> Ascii<R> {
    /// Read the next token into `self.tok`; false at end of data.
    fn next_token(&mut self) -> Result<bool, Fail> {
        self.tok.clear();
        loop {
            let buf = match self.r.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            };
            if buf.is_empty() {
                return Ok(false);
            }
            match buf.iter().position(|b| !b.is_ascii_whitespace()) {
                Some(i) => {
                    self.r.consume(i);
                    break;
                }
                None => {
                    let n = buf.len();
                    self.r.consume(n);
                }
            }
        }
        loop {
            let buf = match self.r.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            };
            if buf.is_empty() {
                return Ok(true);
            }
            let (take, done) = match buf.iter().position(|b| b.is_ascii_whitespace()) {
                Some(i) => (i, true),
                None => (buf.len(), false),
            };
            self.tok.extend_from_slice(&buf[..take]);
            self.r.consume(take);
            if self.tok.len() > MAX_TOKEN {
                return Err(Fail::Bad(format!("value longer than {MAX_TOKEN} bytes")));
            }
            if done {
                return Ok(true);
            }
        }
    }

    fn bad(&self, t: Scalar) -> Fail {
        let shown: String = String::from_utf8_lossy(&self.tok)
            .chars()
            .take(40)
            .collect();
        Fail::Bad(format!("`{shown}` is not a valid {}", t.name()))
    }
}

impl<R: BufRead> Values for Ascii<R> {
    fn value(&mut self, t: Scalar) -> Result<f64, Fail> {
        if !self.next_token()? {
            return Err(Fail::Eof);
        }
        let Ok(s) = std::str::from_utf8(&self.tok) else {
            return Err(self.bad(t));
        };
        match t {
            Scalar::F32 => s.parse::<f32>().map(f64::from).map_err(|_| self.bad(t)),
            Scalar::F64 => s.parse::<f64>().map_err(|_| self.bad(t)),
            _ => {
                // Integers; tolerate an integral float such as `255.0`.
                let v = match s.parse::<i64>() {
                    // Every integer the accepted ranges hold converts exactly; larger ones fail the
                    // range check below either way.
                    Ok(i) => i as f64,
                    Err(_) => match s.parse::<f64>() {
                        Ok(f) if f.is_finite() && f.fract() == 0.0 => f,
                        _ => return Err(self.bad(t)),
                    },
                };
                let (lo, hi) = t.range();
                if v < lo || v > hi {
                    return Err(Fail::Bad(format!("{s} is out of range for {}", t.name())));
                }
                Ok(v)
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Element readers

/// Where a failed read happened within a record: the property and, for lists, the item.
fn data_err(
    path: &str,
    el: &Element,
    index: usize,
    prop: &str,
    item: Option<usize>,
    fail: Fail,
) -> PlyError {
    let what = match item {
        Some(i) => format!("property {prop}: item {i}"),
        None => format!("property {prop}"),
    };
    let message = match fail {
        Fail::Io(source) => return io_err(path, source),
        Fail::Eof => format!("{what}: unexpected end of data"),
        Fail::Bad(m) => format!("{what}: {m}"),
    };
    PlyError::Data {
        path: path.to_owned(),
        element: el.name.clone(),
        index,
        message,
    }
}

/// Read a list length (an integer type, checked in the header).
fn list_len<V: Values>(src: &mut V, count: Scalar) -> Result<usize, Fail> {
    let n = src.value(count)?;
    if n < 0.0 {
        return Err(Fail::Bad(format!("negative list length {n}")));
    }
    // Integral and at most u32::MAX.
    Ok(n as usize)
}

/// Read and drop one list; the error carries the failing item (None for the length).
fn skip_list<V: Values>(
    src: &mut V,
    count: Scalar,
    item: Scalar,
) -> Result<(), (Option<usize>, Fail)> {
    let n = list_len(src, count).map_err(|f| (None, f))?;
    for i in 0..n {
        src.value(item).map_err(|f| (Some(i), f))?;
    }
    Ok(())
}

fn skip_element<V: Values>(src: &mut V, el: &Element, path: &str) -> Result<(), PlyError> {
    if el.props.is_empty() {
        return Ok(());
    }
    for index in 0..el.count {
        for p in &el.props {
            match p.kind {
                Kind::Scalar(t) => {
                    src.value(t)
                        .map_err(|f| data_err(path, el, index, &p.name, None, f))?;
                }
                Kind::List { count, item } => skip_list(src, count, item)
                    .map_err(|(i, f)| data_err(path, el, index, &p.name, i, f))?,
            }
        }
    }
    Ok(())
}

/// Slots of the vertex values we keep.
const X: usize = 0;
const R: usize = 3;
const NX: usize = 6;
const SLOT_NAMES: [&str; 9] = ["x", "y", "z", "red", "green", "blue", "nx", "ny", "nz"];

/// Which vertex property feeds which slot.
struct VertexLayout {
    slots: Vec<Option<usize>>,
    color_types: [Scalar; 3],
    has_colors: bool,
    has_normals: bool,
}

fn vertex_layout(el: &Element, path: &str) -> Result<VertexLayout, PlyError> {
    let mut slots = vec![None; el.props.len()];
    let mut found: [Option<(usize, Scalar)>; 9] = [None; 9];
    for (pi, p) in el.props.iter().enumerate() {
        let slot = match p.name.as_str() {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            "red" | "r" | "diffuse_red" => 3,
            "green" | "g" | "diffuse_green" => 4,
            "blue" | "b" | "diffuse_blue" => 5,
            "nx" => 6,
            "ny" => 7,
            "nz" => 8,
            _ => continue,
        };
        let Kind::Scalar(t) = p.kind else {
            return Err(header_err(
                path,
                p.line,
                format!("element vertex: property {} must not be a list", p.name),
            ));
        };
        if found[slot].is_some() {
            return Err(header_err(
                path,
                p.line,
                format!("element vertex: second property for {}", SLOT_NAMES[slot]),
            ));
        }
        found[slot] = Some((pi, t));
    }
    for (slot, name) in SLOT_NAMES.iter().enumerate().take(3) {
        if found[slot].is_none() {
            return Err(PlyError::MissingProperty {
                path: path.to_owned(),
                element: el.name.clone(),
                property: (*name).to_owned(),
            });
        }
    }
    let has_colors = found[R..R + 3].iter().all(Option::is_some);
    let has_normals = found[NX..NX + 3].iter().all(Option::is_some);
    let mut color_types = [Scalar::U8; 3];
    for (slot, f) in found.iter().enumerate() {
        let Some((pi, t)) = *f else { continue };
        let keep = match slot {
            0..3 => true,
            3..6 => has_colors,
            _ => has_normals,
        };
        if keep {
            slots[pi] = Some(slot);
        }
        if (R..R + 3).contains(&slot) {
            color_types[slot - R] = t;
        }
    }
    Ok(VertexLayout {
        slots,
        color_types,
        has_colors,
        has_normals,
    })
}

/// One colour channel: `uchar` as is, floats in [0, 1] scaled, `ushort` as 16-bit, other
/// integers clamped.
#[inline]
fn channel(v: f64, t: Scalar) -> u8 {
    match t {
        Scalar::U8 => v as u8,
        Scalar::F32 | Scalar::F64 => (v.clamp(0.0, 1.0) * 255.0).round() as u8,
        Scalar::U16 => (v / 257.0).round() as u8,
        _ => v.clamp(0.0, 255.0) as u8,
    }
}

fn read_vertices<V: Values>(
    src: &mut V,
    el: &Element,
    layout: &VertexLayout,
    path: &str,
    cloud: &mut PointCloud,
) -> Result<(), PlyError> {
    let reserve = el.count.min(MAX_RESERVE);
    cloud.positions.reserve(reserve);
    cloud.colors.reserve(reserve);
    cloud.normals.reserve(reserve);
    let non_finite = |index: usize, slot: usize| PlyError::NonFinite {
        path: path.to_owned(),
        index,
        property: SLOT_NAMES[slot].to_owned(),
    };
    for index in 0..el.count {
        let mut v = [0f64; 9];
        for (p, slot) in el.props.iter().zip(&layout.slots) {
            match p.kind {
                Kind::Scalar(t) => {
                    let x = src
                        .value(t)
                        .map_err(|f| data_err(path, el, index, &p.name, None, f))?;
                    if let Some(s) = *slot {
                        v[s] = x;
                    }
                }
                Kind::List { count, item } => skip_list(src, count, item)
                    .map_err(|(i, f)| data_err(path, el, index, &p.name, i, f))?,
            }
        }
        let position = Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32);
        for k in 0..3 {
            if !position[k].is_finite() {
                return Err(non_finite(index, X + k));
            }
        }
        let mut color = [255u8; 3];
        if layout.has_colors {
            for k in 0..3 {
                let c = v[R + k];
                if !c.is_finite() {
                    return Err(non_finite(index, R + k));
                }
                color[k] = channel(c, layout.color_types[k]);
            }
        }
        let mut normal = Vec3::ZERO;
        if layout.has_normals {
            normal = Vec3::new(v[NX] as f32, v[NX + 1] as f32, v[NX + 2] as f32);
            for k in 0..3 {
                if !normal[k].is_finite() {
                    return Err(non_finite(index, NX + k));
                }
            }
        }
        cloud.push(position, color, normal);
    }
    Ok(())
}

fn read_faces<V: Values>(
    src: &mut V,
    el: &Element,
    list: usize,
    vertex_count: usize,
    path: &str,
    faces: &mut Vec<[u32; 3]>,
) -> Result<(), PlyError> {
    faces.reserve(el.count.min(MAX_RESERVE));
    let mut idx: Vec<u32> = Vec::with_capacity(8);
    for face in 0..el.count {
        for (pi, p) in el.props.iter().enumerate() {
            let fail = |(i, f)| data_err(path, el, face, &p.name, i, f);
            match p.kind {
                Kind::List { count, item } if pi == list => {
                    let n = list_len(src, count).map_err(|f| fail((None, f)))?;
                    idx.clear();
                    for i in 0..n {
                        let v = src.value(item).map_err(|f| fail((Some(i), f)))?;
                        if v < 0.0 || v > f64::from(u32::MAX) {
                            return Err(fail((
                                Some(i),
                                Fail::Bad(format!("invalid vertex index {v}")),
                            )));
                        }
                        let vertex = v as u32;
                        if vertex as usize >= vertex_count {
                            return Err(PlyError::FaceIndex {
                                path: path.to_owned(),
                                face,
                                vertex,
                                vertex_count,
                            });
                        }
                        idx.push(vertex);
                    }
                    if let Some((&first, rest)) = idx.split_first() {
                        for w in rest.windows(2) {
                            if let [a, b] = *w {
                                faces.push([first, a, b]);
                            }
                        }
                    }
                }
                Kind::Scalar(t) => {
                    src.value(t).map_err(|f| fail((None, f)))?;
                }
                Kind::List { count, item } => skip_list(src, count, item).map_err(fail)?,
            }
        }
    }
    Ok(())
}

/// Index of the face element's vertex index list, if it has one.
fn face_list(el: &Element, path: &str) -> Result<Option<usize>, PlyError> {
    let Some(i) = el
        .props
        .iter()
        .position(|p| p.name == "vertex_indices" || p.name == "vertex_index")
    else {
        return Ok(None);
    };
    let p = &el.props[i];
    match p.kind {
        Kind::List { item, .. } if item.is_integer() => Ok(Some(i)),
        Kind::List { .. } => Err(header_err(
            path,
            p.line,
            format!("element face: {} must hold integers", p.name),
        )),
        Kind::Scalar(_) => Err(header_err(
            path,
            p.line,
            format!("element face: {} must be a list", p.name),
        )),
    }
}

fn read_body<V: Values>(src: &mut V, header: &Header, path: &str) -> Result<PlyData, PlyError> {
    let Some(vertex) = header.elements.iter().find(|e| e.name == "vertex") else {
        return Err(PlyError::MissingElement {
            path: path.to_owned(),
            element: "vertex".to_owned(),
        });
    };
    let layout = vertex_layout(vertex, path)?;
    let list = match header.elements.iter().find(|e| e.name == "face") {
        Some(face) => face_list(face, path)?,
        None => None,
    };
    let vertex_count = vertex.count;
    let mut data = PlyData {
        has_colors: layout.has_colors,
        has_normals: layout.has_normals,
        ..PlyData::default()
    };
    for el in &header.elements {
        match (el.name.as_str(), list) {
            ("vertex", _) => read_vertices(src, el, &layout, path, &mut data.cloud)?,
            ("face", Some(i)) => read_faces(src, el, i, vertex_count, path, &mut data.faces)?,
            _ => skip_element(src, el, path)?,
        }
    }
    Ok(data)
}

/// Read a PLY file from `reader`; `name` (normally the file's path) labels error messages.
///
/// Keeps the `vertex` element (`x y z` required; `red green blue`, also spelt `r g b` or
/// `diffuse_red …`, and `nx ny nz` used when all three of a group are present) and the `face`
/// element's `vertex_indices` (or `vertex_index`) lists; skips every other element and property.
/// Colours of type `uchar` are taken as is, `float`/`double` ones in [0, 1] are scaled to 0..255,
/// `ushort` ones are taken as 16-bit, other integer types are clamped. Data after the last
/// element is ignored.
pub fn read_ply(mut reader: impl BufRead, name: &str) -> Result<PlyData, PlyError> {
    let header = parse_header(&mut reader, name)?;
    match header.encoding {
        Encoding::Ascii => read_body(
            &mut Ascii {
                r: reader,
                tok: Vec::with_capacity(32),
            },
            &header,
            name,
        ),
        Encoding::LittleEndian => read_body(&mut Binary::<_, false> { r: reader }, &header, name),
        Encoding::BigEndian => read_body(&mut Binary::<_, true> { r: reader }, &header, name),
    }
}

/// Read the PLY file at `path`; see [`read_ply`].
pub fn read_ply_file(path: &Path) -> Result<PlyData, PlyError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|e| io_err(&name, e))?;
    read_ply(BufReader::with_capacity(1 << 16, file), &name)
}

// ---------------------------------------------------------------------------------------------
// Writing

/// Write `cloud` as PLY: `x y z` (float), `red green blue` (uchar), and `nx ny nz` (float) when
/// the cloud has any non-zero normal.
///
/// The output is buffered internally and flushed before returning. Points beyond the end of a
/// short `colors` or `normals` vector are written white and with a zero normal. Non-finite
/// positions are written as they are (which [`read_ply`] then rejects).
pub fn write_ply(writer: impl Write, cloud: &PointCloud, format: PlyFormat) -> io::Result<()> {
    let mut w = BufWriter::with_capacity(1 << 16, writer);
    let normals = cloud.has_normals();
    let encoding = match format {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
    };
    write!(
        w,
        "ply\nformat {encoding} 1.0\ncomment written by holorig\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n",
        cloud.len()
    )?;
    if normals {
        w.write_all(b"property float nx\nproperty float ny\nproperty float nz\n")?;
    }
    w.write_all(b"end_header\n")?;
    for (i, p) in cloud.positions.iter().enumerate() {
        let c = cloud.colors.get(i).copied().unwrap_or([255; 3]);
        let n = cloud.normals.get(i).copied().unwrap_or(Vec3::ZERO);
        match format {
            PlyFormat::Ascii => {
                write!(w, "{} {} {} {} {} {}", p.x, p.y, p.z, c[0], c[1], c[2])?;
                if normals {
                    write!(w, " {} {} {}", n.x, n.y, n.z)?;
                }
                w.write_all(b"\n")?;
            }
            PlyFormat::BinaryLittleEndian => {
                let mut rec = [0u8; 27];
                rec[0..4].copy_from_slice(&p.x.to_le_bytes());
                rec[4..8].copy_from_slice(&p.y.to_le_bytes());
                rec[8..12].copy_from_slice(&p.z.to_le_bytes());
                rec[12..15].copy_from_slice(&c);
                let len = if normals {
                    rec[15..19].copy_from_slice(&n.x.to_le_bytes());
                    rec[19..23].copy_from_slice(&n.y.to_le_bytes());
                    rec[23..27].copy_from_slice(&n.z.to_le_bytes());
                    27
                } else {
                    15
                };
                w.write_all(&rec[..len])?;
            }
        }
    }
    w.flush()
}

/// Create (or truncate) the file at `path` and write `cloud` to it; see [`write_ply`].
pub fn write_ply_file(path: &Path, cloud: &PointCloud, format: PlyFormat) -> Result<(), PlyError> {
    let name = path.display().to_string();
    let file = File::create(path).map_err(|e| io_err(&name, e))?;
    write_ply(file, cloud, format).map_err(|e| io_err(&name, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_cloud(n: usize, normals: bool) -> PointCloud {
        let mut c = PointCloud::with_capacity(n);
        for i in 0..n {
            let f = i as f32;
            let p = Vec3::new(f * 0.1 - 3.3, (f * 0.37).sin(), 1.0e-7 * f + 2.5);
            let col = [
                (i * 7 % 256) as u8,
                (i * 13 % 256) as u8,
                (i * 29 % 256) as u8,
            ];
            let nrm = if normals {
                Vec3::new(f.cos(), f.sin(), 0.0).normalize()
            } else {
                Vec3::ZERO
            };
            c.push(p, col, nrm);
        }
        c
    }

    fn round_trip(format: PlyFormat, normals: bool) {
        let cloud = sample_cloud(100, normals);
        let mut bytes = Vec::new();
        write_ply(&mut bytes, &cloud, format).unwrap();
        let data = read_ply(&bytes[..], "mem.ply").unwrap();
        assert_eq!(data.cloud, cloud);
        assert!(data.has_colors);
        assert_eq!(data.has_normals, normals);
        assert!(data.faces.is_empty());
    }

    #[test]
    fn round_trip_ascii() {
        round_trip(PlyFormat::Ascii, false);
        round_trip(PlyFormat::Ascii, true);
    }

    #[test]
    fn round_trip_binary() {
        round_trip(PlyFormat::BinaryLittleEndian, false);
        round_trip(PlyFormat::BinaryLittleEndian, true);
    }

    #[test]
    fn round_trip_empty_and_file() {
        let dir = crate::scratch::ScratchDir::new("ply").expect("dir");
        let path = dir.join("cloud.ply");
        let cloud = sample_cloud(10, true);
        write_ply_file(&path, &cloud, PlyFormat::BinaryLittleEndian).unwrap();
        assert_eq!(read_ply_file(&path).unwrap().cloud, cloud);
        write_ply_file(&path, &PointCloud::default(), PlyFormat::Ascii).unwrap();
        assert!(read_ply_file(&path).unwrap().cloud.is_empty());
        let err = read_ply_file(&dir.join("missing.ply")).unwrap_err();
        assert!(matches!(err, PlyError::Io { .. }), "{err}");
    }

    #[test]
    fn big_endian_with_skipped_lists() {
        let mut b = b"ply\r\nformat binary_big_endian 1.0\r\ncomment hand made\r\n\
            element camera 1\r\nproperty list uchar float params\r\nproperty int id\r\n\
            element vertex 2\r\nproperty double x\r\nproperty float y\r\nproperty float z\r\n\
            property list ushort short junk\r\nproperty uchar red\r\nproperty uchar green\r\n\
            property uchar blue\r\nproperty int16 extra\r\nend_header\r\n"
            .to_vec();
        // camera: 2 params, id
        b.push(2);
        b.extend(1.5f32.to_be_bytes());
        b.extend(2.5f32.to_be_bytes());
        b.extend(7i32.to_be_bytes());
        for (i, (x, y, z)) in [(1.0f64, 2.0f32, 3.0f32), (-4.0, 5.5, -6.25)]
            .into_iter()
            .enumerate()
        {
            b.extend(x.to_be_bytes());
            b.extend(y.to_be_bytes());
            b.extend(z.to_be_bytes());
            b.extend((i as u16 + 1).to_be_bytes());
            for k in 0..=i as i16 {
                b.extend((k - 300).to_be_bytes());
            }
            b.extend([10 + i as u8, 20, 30]);
            b.extend((-1i16).to_be_bytes());
        }
        let d = read_ply(&b[..], "be.ply").unwrap();
        assert_eq!(
            d.cloud.positions,
            vec![Vec3::new(1.0, 2.0, 3.0), Vec3::new(-4.0, 5.5, -6.25)]
        );
        assert_eq!(d.cloud.colors, vec![[10, 20, 30], [11, 20, 30]]);
        assert_eq!(d.cloud.normals, vec![Vec3::ZERO; 2]);
        assert!(d.has_colors && !d.has_normals);
    }

    const QUAD_MESH: &str = "ply
format ascii 1.0
comment a quad, a triangle, a pentagon and a degenerate line
obj_info nothing
element vertex 5
property float32 x
property float32 y
property float32 z
element face 4
property uchar flags
property list uint8 int32 vertex_indices
property list uchar float uv
end_header
0 0 0
1 0 0
1 1 0
0 1 0
0.5 2 0
1 4 0 1 2 3 2 0.1 0.2
0 3 0 1 4 0
0 5 0 1 2 3 4 1 9
0 2 0 1 0
";

    #[test]
    fn quads_fan_triangulated() {
        let d = read_ply(QUAD_MESH.as_bytes(), "mesh.ply").unwrap();
        assert_eq!(d.cloud.len(), 5);
        assert!(!d.has_colors && !d.has_normals);
        assert_eq!(d.cloud.colors, vec![[255; 3]; 5]);
        assert_eq!(
            d.faces,
            vec![
                [0, 1, 2],
                [0, 2, 3],
                [0, 1, 4],
                [0, 1, 2],
                [0, 2, 3],
                [0, 3, 4]
            ]
        );
    }

    /// The same mesh in binary little-endian, faces first, with `vertex_index` and uint counts.
    #[test]
    fn binary_faces_before_vertices() {
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement face 1\n\
            property list uint uint16 vertex_index\nelement vertex 4\nproperty float x\n\
            property float y\nproperty float z\nproperty float nx\nproperty float ny\n\
            property float nz\nend_header\n"
            .to_vec();
        b.extend(4u32.to_le_bytes());
        for i in [3u16, 2, 1, 0] {
            b.extend(i.to_le_bytes());
        }
        for i in 0..4 {
            for v in [i as f32, 0.0, 0.0, 0.0, 0.0, 1.0] {
                b.extend(v.to_le_bytes());
            }
        }
        let d = read_ply(&b[..], "m.ply").unwrap();
        assert_eq!(d.faces, vec![[3, 2, 1], [3, 1, 0]]);
        assert!(d.has_normals);
        assert_eq!(d.cloud.normals, vec![Vec3::Z; 4]);
    }

    #[test]
    fn float_and_short_colours() {
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
            property float z\nproperty float r\nproperty double g\nproperty float b\n\
            property uchar alpha\nend_header\n\
            0 0 0 0 0.5 1 255\n1 1 1 1.5 -2 0.2 0\n2 2 2 1 1 1 7\n";
        let d = read_ply(text.as_bytes(), "c.ply").unwrap();
        assert!(d.has_colors);
        assert_eq!(
            d.cloud.colors,
            vec![[0, 128, 255], [255, 0, 51], [255, 255, 255]]
        );

        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
            property float z\nproperty ushort red\nproperty ushort green\nproperty ushort blue\n\
            end_header\n0 0 0 65535 0 32896\n";
        let d = read_ply(text.as_bytes(), "c.ply").unwrap();
        assert_eq!(d.cloud.colors, vec![[255, 0, 128]]);
    }

    #[test]
    fn partial_colours_ignored() {
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
            property float z\nproperty uchar red\nend_header\n1 2 3 4\n";
        let d = read_ply(text.as_bytes(), "c.ply").unwrap();
        assert!(!d.has_colors);
        assert_eq!(d.cloud.colors, vec![[255; 3]]);
        assert_eq!(d.cloud.positions, vec![Vec3::new(1.0, 2.0, 3.0)]);
    }

    fn vertex_header(format: &str, n: usize) -> String {
        format!(
            "ply\nformat {format} 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n\
             property float z\nend_header\n"
        )
    }

    #[test]
    fn truncated_binary_names_element_index_property() {
        let mut b = vertex_header("binary_little_endian", 20).into_bytes();
        for i in 0..17 * 3 + 1 {
            b.extend((i as f32).to_le_bytes());
        }
        b.extend([0, 0]); // half a float
        match read_ply(&b[..], "t.ply").unwrap_err() {
            PlyError::Data {
                path,
                element,
                index,
                message,
            } => {
                assert_eq!(path, "t.ply");
                assert_eq!(element, "vertex");
                assert_eq!(index, 17);
                assert_eq!(message, "property y: unexpected end of data");
            }
            e => panic!("wrong error {e}"),
        }
    }

    #[test]
    fn truncated_list_names_item() {
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
            property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n\
            0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1\n";
        match read_ply(text.as_bytes(), "t.ply").unwrap_err() {
            PlyError::Data {
                element,
                index,
                message,
                ..
            } => {
                assert_eq!(element, "face");
                assert_eq!(index, 1);
                assert_eq!(
                    message,
                    "property vertex_indices: item 2: unexpected end of data"
                );
            }
            e => panic!("wrong error {e}"),
        }
    }

    #[test]
    fn ascii_not_a_number() {
        let text = vertex_header("ascii", 3) + "0 0 0\n1 1 1\n2 two 2\n";
        match read_ply(text.as_bytes(), "a.ply").unwrap_err() {
            PlyError::Data {
                element,
                index,
                message,
                ..
            } => {
                assert_eq!((element.as_str(), index), ("vertex", 2));
                assert!(message.starts_with("property y: `two`"), "{message}");
            }
            e => panic!("wrong error {e}"),
        }
        // Out of range integer list length.
        let text = "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
            property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
            300 1 2 3\n";
        let e = read_ply(text.as_bytes(), "a.ply").unwrap_err();
        assert!(matches!(e, PlyError::Data { index: 0, .. }), "{e}");
    }

    #[test]
    fn non_finite_coordinates() {
        let text = vertex_header("ascii", 3) + "0 0 0\n1 1 1\n2 2 nan\n";
        match read_ply(text.as_bytes(), "n.ply").unwrap_err() {
            PlyError::NonFinite {
                index, property, ..
            } => {
                assert_eq!((index, property.as_str()), (2, "z"));
            }
            e => panic!("wrong error {e}"),
        }
        let mut b = vertex_header("binary_little_endian", 2).into_bytes();
        for v in [0.0f32, 0.0, 0.0, f32::INFINITY, 0.0, 0.0] {
            b.extend(v.to_le_bytes());
        }
        match read_ply(&b[..], "n.ply").unwrap_err() {
            PlyError::NonFinite {
                index, property, ..
            } => {
                assert_eq!((index, property.as_str()), (1, "x"));
            }
            e => panic!("wrong error {e}"),
        }
        // A finite double too large for f32.
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty double x\n\
            property double y\nproperty double z\nend_header\n0 1e300 0\n";
        let e = read_ply(text.as_bytes(), "n.ply").unwrap_err();
        assert!(matches!(e, PlyError::NonFinite { index: 0, .. }), "{e}");
    }

    #[test]
    fn face_index_out_of_range() {
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
            property float z\nelement face 2\nproperty list uchar uint vertex_indices\nend_header\n\
            0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 3\n";
        match read_ply(text.as_bytes(), "f.ply").unwrap_err() {
            PlyError::FaceIndex {
                face,
                vertex,
                vertex_count,
                ..
            } => {
                assert_eq!((face, vertex, vertex_count), (1, 3, 3));
            }
            e => panic!("wrong error {e}"),
        }
        let text = text
            .replace("uint vertex", "int vertex")
            .replace("3 0 1 3", "3 0 -1 2");
        let e = read_ply(text.as_bytes(), "f.ply").unwrap_err();
        assert!(matches!(e, PlyError::Data { index: 1, .. }), "{e}");
    }

    #[test]
    fn missing_coordinate() {
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float z\n\
            end_header\n0 0\n";
        match read_ply(text.as_bytes(), "m.ply").unwrap_err() {
            PlyError::MissingProperty {
                element, property, ..
            } => {
                assert_eq!((element.as_str(), property.as_str()), ("vertex", "y"));
            }
            e => panic!("wrong error {e}"),
        }
        let text = "ply\nformat ascii 1.0\nelement thing 1\nproperty float x\nend_header\n0\n";
        let e = read_ply(text.as_bytes(), "m.ply").unwrap_err();
        assert!(matches!(e, PlyError::MissingElement { .. }), "{e}");
    }

    fn header_line(text: &[u8]) -> usize {
        match read_ply(text, "h.ply").unwrap_err() {
            PlyError::Header { line, .. } => line,
            e => panic!("wrong error {e}"),
        }
    }

    #[test]
    fn header_errors() {
        // No end_header: the line after the last one.
        assert_eq!(
            header_line(b"ply\r\nformat ascii 1.0\r\nelement vertex 1\r\n"),
            4
        );
        assert_eq!(header_line(b""), 1);
        assert_eq!(header_line(b"plx\nformat ascii 1.0\nend_header\n"), 1);
        assert_eq!(header_line(b"ply\nformat ascii 2.0\nend_header\n"), 2);
        assert_eq!(header_line(b"ply\nformat utf8 1.0\nend_header\n"), 2);
        assert_eq!(header_line(b"ply\nend_header\n"), 2);
        assert_eq!(
            header_line(b"ply\nformat ascii 1.0\nproperty float x\nend_header\n"),
            3
        );
        assert_eq!(
            header_line(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n"),
            4
        );
        assert_eq!(
            header_line(b"ply\nformat ascii 1.0\nelement vertex -1\nend_header\n"),
            3
        );
        assert_eq!(
            header_line(b"ply\nformat ascii 1.0\nbogus\nend_header\n"),
            3
        );
        assert_eq!(
            header_line(
                b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n"
            ),
            4
        );
        // Vertex coordinate as a list, face indices as floats.
        assert_eq!(
            header_line(
                b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\n\
                  property float y\nproperty float z\nend_header\n"
            ),
            4
        );
        assert_eq!(
            header_line(
                b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                  property float z\nelement face 0\nproperty list uchar float vertex_indices\n\
                  end_header\n"
            ),
            8
        );
        // A binary blob without newlines.
        let mut blob = b"ply\n".to_vec();
        blob.extend(vec![0xffu8; MAX_HEADER_LINE + 10]);
        assert_eq!(header_line(&blob), 2);
    }

    #[test]
    fn huge_counts_do_not_allocate_or_hang() {
        let text = "ply\nformat binary_little_endian 1.0\nelement nothing 18446744073709551615\n\
            element vertex 18446744073709551615\nproperty float x\nproperty float y\n\
            property float z\nend_header\n";
        let e = read_ply(text.as_bytes(), "h.ply").unwrap_err();
        assert!(matches!(e, PlyError::Data { index: 0, .. }), "{e}");
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n\
            property float y\nproperty float z\nelement face 1\n\
            property list uint int vertex_indices\nend_header\n"
            .to_vec();
        b.extend(u32::MAX.to_le_bytes());
        let e = read_ply(&b[..], "h.ply").unwrap_err();
        assert!(matches!(e, PlyError::Data { index: 0, .. }), "{e}");
    }

    /// Every prefix and a sample of corruptions of a valid file must give a result, not a panic.
    #[test]
    fn fuzzed_inputs_never_panic() {
        let mut bytes = Vec::new();
        write_ply(
            &mut bytes,
            &sample_cloud(5, true),
            PlyFormat::BinaryLittleEndian,
        )
        .unwrap();
        let inputs = [bytes, QUAD_MESH.as_bytes().to_vec()];
        for input in &inputs {
            for n in 0..input.len() {
                let _ = read_ply(&input[..n], "p.ply");
            }
            let mut rng = crate::rng::Rng::new(7);
            for _ in 0..2000 {
                let mut c = input.clone();
                for _ in 0..3 {
                    let i = (rng.next_u64() as usize) % c.len();
                    c[i] = rng.next_u64() as u8;
                }
                let _ = read_ply(&c[..], "p.ply");
            }
        }
    }

    /// Tokens and values straddling buffer refills.
    #[test]
    fn tiny_read_buffers() {
        let d = read_ply(BufReader::with_capacity(3, QUAD_MESH.as_bytes()), "t.ply").unwrap();
        assert_eq!(d.faces.len(), 6);
        let cloud = sample_cloud(50, true);
        for format in [PlyFormat::Ascii, PlyFormat::BinaryLittleEndian] {
            let mut bytes = Vec::new();
            write_ply(&mut bytes, &cloud, format).unwrap();
            let d = read_ply(BufReader::with_capacity(5, &bytes[..]), "t.ply").unwrap();
            assert_eq!(d.cloud, cloud);
        }
    }

    #[test]
    fn short_colour_and_normal_vectors_write_defaults() {
        let cloud = PointCloud {
            positions: vec![Vec3::ONE, Vec3::X],
            colors: vec![[1, 2, 3]],
            normals: vec![],
        };
        let mut bytes = Vec::new();
        write_ply(&mut bytes, &cloud, PlyFormat::Ascii).unwrap();
        let d = read_ply(&bytes[..], "s.ply").unwrap();
        assert_eq!(d.cloud.colors, vec![[1, 2, 3], [255; 3]]);
        assert!(!d.has_normals);
    }
}
