//! Attribute schemas: the names and storage types of the per-point fields besides x, y, z.

use std::fmt;

/// Storage type of one attribute, the PLY set (which also covers every LAS field and extra-bytes type but 64-bit ints).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScalarType {
    /// `char` / `int8`.
    I8,
    /// `uchar` / `uint8`.
    U8,
    /// `short` / `int16`.
    I16,
    /// `ushort` / `uint16`.
    U16,
    /// `int` / `int32`.
    I32,
    /// `uint` / `uint32`.
    U32,
    /// `float` / `float32`.
    F32,
    /// `double` / `float64`.
    F64,
}

impl ScalarType {
    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            ScalarType::I8 | ScalarType::U8 => 1,
            ScalarType::I16 | ScalarType::U16 => 2,
            ScalarType::I32 | ScalarType::U32 | ScalarType::F32 => 4,
            ScalarType::F64 => 8,
        }
    }

    /// Parses a PLY type name (both the classic and the sized spellings).
    pub fn from_ply(name: &str) -> Option<ScalarType> {
        Some(match name {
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

    /// The PLY type name written by this crate.
    pub fn ply_name(self) -> &'static str {
        match self {
            ScalarType::I8 => "char",
            ScalarType::U8 => "uchar",
            ScalarType::I16 => "short",
            ScalarType::U16 => "ushort",
            ScalarType::I32 => "int",
            ScalarType::U32 => "uint",
            ScalarType::F32 => "float",
            ScalarType::F64 => "double",
        }
    }

    /// True for the two floating-point types.
    pub fn is_float(self) -> bool {
        matches!(self, ScalarType::F32 | ScalarType::F64)
    }

    /// Whether `v` is representable in this type without change (used when a value moves between formats).
    pub fn holds(self, v: f64) -> bool {
        let int_in = |lo: f64, hi: f64| v.fract() == 0.0 && v >= lo && v <= hi;
        match self {
            ScalarType::I8 => int_in(i8::MIN as f64, i8::MAX as f64),
            ScalarType::U8 => int_in(0.0, u8::MAX as f64),
            ScalarType::I16 => int_in(i16::MIN as f64, i16::MAX as f64),
            ScalarType::U16 => int_in(0.0, u16::MAX as f64),
            ScalarType::I32 => int_in(i32::MIN as f64, i32::MAX as f64),
            ScalarType::U32 => int_in(0.0, u32::MAX as f64),
            ScalarType::F32 => v.is_nan() || (v as f32) as f64 == v,
            ScalarType::F64 => true,
        }
    }

    /// Decodes one value from the front of `bytes` (which holds at least [`size`](Self::size) bytes).
    #[inline]
    pub(crate) fn decode(self, bytes: &[u8], big_endian: bool) -> f64 {
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&bytes[..$n]);
                if big_endian {
                    <$t>::from_be_bytes(a) as f64
                } else {
                    <$t>::from_le_bytes(a) as f64
                }
            }};
        }
        match self {
            ScalarType::I8 => bytes[0] as i8 as f64,
            ScalarType::U8 => bytes[0] as f64,
            ScalarType::I16 => get!(i16, 2),
            ScalarType::U16 => get!(u16, 2),
            ScalarType::I32 => get!(i32, 4),
            ScalarType::U32 => get!(u32, 4),
            ScalarType::F32 => get!(f32, 4),
            ScalarType::F64 => get!(f64, 8),
        }
    }

    /// Appends one value in this type's binary form.
    #[inline]
    pub(crate) fn encode(self, v: f64, big_endian: bool, out: &mut Vec<u8>) {
        macro_rules! put {
            ($x:expr) => {{
                let x = $x;
                if big_endian {
                    out.extend_from_slice(&x.to_be_bytes())
                } else {
                    out.extend_from_slice(&x.to_le_bytes())
                }
            }};
        }
        match self {
            ScalarType::I8 => out.push(v as i8 as u8),
            ScalarType::U8 => out.push(v as u8),
            ScalarType::I16 => put!(v as i16),
            ScalarType::U16 => put!(v as u16),
            ScalarType::I32 => put!(v as i32),
            ScalarType::U32 => put!(v as u32),
            ScalarType::F32 => put!(v as f32),
            ScalarType::F64 => put!(v),
        }
    }

    /// Writes `v` as text: integers without a fraction, floats in the shortest form that reads back exactly.
    pub(crate) fn write_text(self, v: f64, out: &mut String) {
        use std::fmt::Write;
        let _ = match self {
            ScalarType::F32 => write!(out, "{}", v as f32),
            ScalarType::F64 => write!(out, "{}", v),
            _ => write!(out, "{}", v as i64),
        };
    }
}

impl fmt::Display for ScalarType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.ply_name())
    }
}

/// One per-point attribute besides the coordinates.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dimension {
    /// Name as the file spells it (PLY property, XYZ column, or this crate's name for a LAS field).
    pub name: String,
    /// Storage type.
    pub ty: ScalarType,
}

impl Dimension {
    /// A dimension called `name` of type `ty`.
    pub fn new(name: impl Into<String>, ty: ScalarType) -> Dimension {
        Dimension { name: name.into(), ty }
    }
}

/// The coordinates' storage type and the list of other attributes, in file order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schema {
    /// How x, y, z are stored (LAS: scaled `I32`; PLY: `F32` or `F64`; XYZ: `F64`).
    pub xyz: ScalarType,
    /// Every other attribute.
    pub dims: Vec<Dimension>,
}

impl Schema {
    /// Position of the attribute called `name`.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.dims.iter().position(|d| d.name == name)
    }
}
