//! CDR encoding (OMG XCDR1, little endian, as ROS 2 writes it) and ROS 2 `.msg` schema text for
//! capstep's fixed-size messages.
//!
//! A serialised message starts with the 4-byte encapsulation header `00 01 00 00` (CDR_LE); every
//! primitive is aligned to its own size, counted from the byte after that header. Fixed-size
//! arrays carry no length prefix.

/// Why bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The buffer ended before the message did.
    #[error("CDR data ends at byte {at}, {needed} more needed")]
    Truncated {
        /// Offset where more bytes were needed.
        at: usize,
        /// How many.
        needed: usize,
    },
    /// The encapsulation header is not little-endian plain CDR.
    #[error("unsupported CDR encapsulation {0:02x?}")]
    Encapsulation([u8; 4]),
    /// Bytes remained after the message.
    #[error("{0} bytes left after the message")]
    Trailing(usize),
    /// A boolean byte other than 0 or 1.
    #[error("invalid boolean byte {0} at {1}")]
    Bool(u8, usize),
}

const HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Writes CDR into a reusable buffer.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// A writer whose buffer starts with the encapsulation header.
    pub fn new() -> Self {
        let mut w = Self { buf: Vec::new() };
        w.reset();
        w
    }

    /// Empties the buffer (keeping its capacity) and writes the header again.
    pub fn reset(&mut self) {
        self.buf.clear();
        self.buf.extend_from_slice(&HEADER);
    }

    /// Appends a little-endian primitive, aligned to its size.
    pub fn put<const N: usize>(&mut self, bytes: [u8; N]) {
        // As the reader pads; N is a constant (1, 2, 4, 8), so the remainders are masks, and most
        // fields follow one of their own size, with nothing to pad.
        let pad = (N - (self.buf.len() - HEADER.len()) % N) % N;
        if pad != 0 {
            self.buf.resize(self.buf.len() + pad, 0);
        }
        self.buf.extend_from_slice(&bytes);
    }

    /// Appends primitives of `N` bytes back to back: aligned once, as each one after the first
    /// follows one of its own size.
    pub fn put_all<T: Copy, const N: usize>(&mut self, items: &[T], bytes: impl Fn(T) -> [u8; N]) {
        let Some((&first, rest)) = items.split_first() else {
            return;
        };
        self.put(bytes(first));
        let start = self.buf.len();
        self.buf.resize(start + rest.len() * N, 0);
        for (out, &v) in self.buf[start..].chunks_exact_mut(N).zip(rest) {
            out.copy_from_slice(&bytes(v));
        }
    }

    /// Appends a `string`: its length with the terminating zero (`uint32`), the bytes, the zero.
    pub fn put_str(&mut self, s: &str) {
        self.put_len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// Appends the length of a sequence (`uint32`, saturated).
    pub fn put_len(&mut self, n: usize) {
        self.put(u32::try_from(n).unwrap_or(u32::MAX).to_le_bytes());
    }

    /// The encoded message.
    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }
}

/// Reads CDR written by [`CdrWriter`] (or any little-endian XCDR1 writer).
#[derive(Debug)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        let head: [u8; 4] =
            buf.get(..4)
                .and_then(|h| h.try_into().ok())
                .ok_or(CdrError::Truncated {
                    at: 0,
                    needed: 4 - buf.len().min(4),
                })?;
        if head != HEADER {
            return Err(CdrError::Encapsulation(head));
        }
        Ok(Self { buf, pos: 4 })
    }

    /// Reads a little-endian primitive, aligned to its size.
    pub fn take<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        let rel = self.pos - 4;
        self.pos += (N - rel % N) % N;
        let end = self.pos + N;
        let bytes = self.buf.get(self.pos..end).ok_or(CdrError::Truncated {
            at: self.pos,
            needed: end.saturating_sub(self.buf.len()),
        })?;
        let mut out = [0u8; N];
        out.copy_from_slice(bytes);
        self.pos = end;
        Ok(out)
    }

    /// Position, for error messages.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Fails if bytes remain (CDR may pad the end to 4 bytes; that padding is accepted).
    pub fn finish(self) -> Result<(), CdrError> {
        let left = self.buf.len() - self.pos;
        if left >= 4 || self.buf[self.pos..].iter().any(|&b| b != 0) {
            return Err(CdrError::Trailing(left));
        }
        Ok(())
    }
}

/// A field type of a message: its ROS 2 type name, its CDR form, and its validity.
pub trait CdrField: Sized {
    /// The type as written in a `.msg` field declaration (`float64`, `float64[32]`, `pkg/Name`).
    fn ros_type() -> String;
    /// Definitions of the message types this one is or contains, as `(pkg/Name, definition)`.
    fn dependencies(_out: &mut Vec<(String, String)>) {}
    /// Appends the CDR form.
    fn write(&self, w: &mut CdrWriter);
    /// Appends the CDR forms of `items`, back to back (a fixed array's elements).
    fn write_all(items: &[Self], w: &mut CdrWriter) {
        for v in items {
            v.write(w);
        }
    }
    /// Reads the CDR form.
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;
    /// Whether every floating-point value in it is finite.
    fn finite(&self) -> bool {
        true
    }
}

macro_rules! primitive {
    ($t:ty, $ros:literal) => {
        impl CdrField for $t {
            fn ros_type() -> String {
                $ros.to_string()
            }
            fn write(&self, w: &mut CdrWriter) {
                w.put(self.to_le_bytes());
            }
            fn write_all(items: &[Self], w: &mut CdrWriter) {
                w.put_all(items, |v| v.to_le_bytes());
            }
            fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
                Ok(<$t>::from_le_bytes(r.take()?))
            }
        }
    };
}

primitive!(u8, "uint8");
primitive!(u16, "uint16");
primitive!(u32, "uint32");
primitive!(u64, "uint64");
primitive!(i32, "int32");
primitive!(i64, "int64");

impl CdrField for f64 {
    fn ros_type() -> String {
        "float64".into()
    }
    fn write(&self, w: &mut CdrWriter) {
        w.put(self.to_le_bytes());
    }
    fn write_all(items: &[Self], w: &mut CdrWriter) {
        w.put_all(items, |v| v.to_le_bytes());
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(f64::from_le_bytes(r.take()?))
    }
    fn finite(&self) -> bool {
        self.is_finite()
    }
}

impl CdrField for bool {
    fn ros_type() -> String {
        "bool".into()
    }
    fn write(&self, w: &mut CdrWriter) {
        w.put([u8::from(*self)]);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let at = r.position();
        match r.take::<1>()?[0] {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(CdrError::Bool(b, at)),
        }
    }
}

impl<T: CdrField + Copy + Default, const N: usize> CdrField for [T; N] {
    fn ros_type() -> String {
        // Arrays of arrays are flattened in the schema: ROS 2 has no nested fixed arrays, and the
        // CDR bytes of T[a][b] and T[a*b] are the same.
        let inner = T::ros_type();
        match inner.split_once('[') {
            Some((base, rest)) => {
                let m: usize = rest.trim_end_matches(']').parse().unwrap_or(1);
                format!("{base}[{}]", N * m)
            }
            None => format!("{inner}[{N}]"),
        }
    }
    fn dependencies(out: &mut Vec<(String, String)>) {
        T::dependencies(out);
    }
    fn write(&self, w: &mut CdrWriter) {
        T::write_all(self, w);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let mut out = [T::default(); N];
        for v in &mut out {
            *v = T::read(r)?;
        }
        Ok(out)
    }
    fn finite(&self) -> bool {
        self.iter().all(CdrField::finite)
    }
}

/// A top-level message: a ROS 2 type with its complete schema.
pub trait Ros2Message: CdrField {
    /// The full ROS 2 name, `capstep_msgs/msg/Name`, used as the MCAP schema name.
    const ROS_NAME: &'static str;

    /// The `ros2msg` schema: the definition, then every nested type after a separator line.
    fn schema() -> String {
        let mut text = Self::definition();
        let mut deps = Vec::new();
        Self::field_dependencies(&mut deps);
        let mut seen: Vec<String> = Vec::new();
        for (name, def) in deps {
            if seen.contains(&name) {
                continue;
            }
            text.push_str(&"=".repeat(80));
            text.push_str(&format!("\nMSG: {name}\n{def}"));
            seen.push(name);
        }
        text
    }

    /// Own field declarations, one per line.
    fn definition() -> String;

    /// The nested message types of the fields, depth first.
    fn field_dependencies(out: &mut Vec<(String, String)>);

    /// The CDR bytes of `self`, with header, written into `w` (which is reset first).
    fn encode(&self, w: &mut CdrWriter) {
        w.reset();
        self.write(w);
    }

    /// Decodes a complete CDR message.
    fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let v = Self::read(&mut r)?;
        r.finish()?;
        Ok(v)
    }
}

/// Defines a fixed-size, zero-copy message type: the `#[repr(C)]` struct with its iceoryx2 type
/// name, its ROS 2 schema and its CDR codec, all from one field list.
#[macro_export]
macro_rules! message {
    (
        $(#[$meta:meta])*
        $name:ident = $ros:literal, $type_name:literal {
            $( $(#[$fmeta:meta])* $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Default, iceoryx2::prelude::ZeroCopySend, serde::Serialize, serde::Deserialize)]
        #[repr(C)]
        #[type_name($type_name)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $ty, )*
        }

        impl $crate::cdr::CdrField for $name {
            fn ros_type() -> String {
                // Field declarations name nested types without the `msg/` part.
                $ros.replacen("/msg/", "/", 1)
            }
            fn dependencies(out: &mut Vec<(String, String)>) {
                out.push((
                    <Self as $crate::cdr::CdrField>::ros_type(),
                    <Self as $crate::cdr::Ros2Message>::definition(),
                ));
                <Self as $crate::cdr::Ros2Message>::field_dependencies(out);
            }
            fn write(&self, w: &mut $crate::cdr::CdrWriter) {
                $( $crate::cdr::CdrField::write(&self.$field, w); )*
            }
            fn read(r: &mut $crate::cdr::CdrReader<'_>) -> Result<Self, $crate::cdr::CdrError> {
                Ok(Self { $( $field: $crate::cdr::CdrField::read(r)?, )* })
            }
            fn finite(&self) -> bool {
                true $( && $crate::cdr::CdrField::finite(&self.$field) )*
            }
        }

        impl $crate::cdr::Ros2Message for $name {
            const ROS_NAME: &'static str = $ros;
            fn field_dependencies(out: &mut Vec<(String, String)>) {
                $( <$ty as $crate::cdr::CdrField>::dependencies(out); )*
            }
            fn definition() -> String {
                let mut s = String::new();
                $(
                    s.push_str(&<$ty as $crate::cdr::CdrField>::ros_type());
                    s.push(' ');
                    s.push_str(stringify!($field));
                    s.push('\n');
                )*
                s
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_are_aligned_from_after_the_header() {
        let mut w = CdrWriter::new();
        1u8.write(&mut w);
        2.5f64.write(&mut w);
        3u32.write(&mut w);
        let b = w.bytes();
        assert_eq!(&b[..4], &HEADER);
        assert_eq!(b[4], 1);
        // u8 at 0, pad to 8, f64 at 8..16, u32 at 16..20.
        assert_eq!(&b[5..12], &[0; 7]);
        assert_eq!(&b[12..20], &2.5f64.to_le_bytes());
        assert_eq!(&b[20..24], &3u32.to_le_bytes());
        assert_eq!(b.len(), 24);
        let mut r = CdrReader::new(b).expect("header");
        assert_eq!(u8::read(&mut r), Ok(1));
        assert_eq!(f64::read(&mut r), Ok(2.5));
        assert_eq!(u32::read(&mut r), Ok(3));
        r.finish().expect("nothing left");
    }

    #[test]
    fn truncated_and_foreign_data_are_errors() {
        let mut w = CdrWriter::new();
        7u64.write(&mut w);
        let b = w.bytes();
        let mut r = CdrReader::new(&b[..10]).expect("header");
        assert!(matches!(u64::read(&mut r), Err(CdrError::Truncated { .. })));
        assert!(matches!(
            CdrReader::new(&[0, 0, 0, 0]),
            Err(CdrError::Encapsulation(_))
        ));
        assert!(matches!(
            CdrReader::new(&[0, 1]),
            Err(CdrError::Truncated { .. })
        ));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2]).expect("header");
        assert!(matches!(bool::read(&mut r), Err(CdrError::Bool(2, 4))));
    }

    #[test]
    fn arrays_are_written_as_their_elements_one_by_one() {
        let (a, b, c) = ([7u8, 8, 9], [[1.5f64, -2.0]; 2], [3u16, 4, 5]);
        let mut whole = CdrWriter::new();
        a.write(&mut whole);
        b.write(&mut whole);
        c.write(&mut whole);
        let mut single = CdrWriter::new();
        for v in a {
            single.put(v.to_le_bytes());
        }
        for v in b.as_flattened() {
            single.put(v.to_le_bytes());
        }
        for v in c {
            single.put(v.to_le_bytes());
        }
        // 3 bytes, 5 of padding, 4 doubles, 3 u16.
        assert_eq!(whole.bytes().len(), 4 + 8 + 32 + 6);
        assert_eq!(whole.bytes(), single.bytes());
        let mut r = CdrReader::new(whole.bytes()).expect("header");
        assert_eq!(<[u8; 3]>::read(&mut r), Ok(a));
        assert_eq!(<[[f64; 2]; 2]>::read(&mut r), Ok(b));
        assert_eq!(<[u16; 3]>::read(&mut r), Ok(c));
    }

    #[test]
    fn nested_arrays_flatten_in_the_schema() {
        assert_eq!(<[[f64; 3]; 2]>::ros_type(), "float64[6]");
        assert_eq!(<[u8; 8]>::ros_type(), "uint8[8]");
    }
}
