//! ROS 1 wire format: little-endian primitives, `u32`-length-prefixed strings and variable arrays,
//! fixed arrays without prefix, `time`/`duration` as two 32-bit integers. No I/O here.

use std::fmt;

/// A ROS 1 `time`: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RosTime {
    /// Whole seconds.
    pub sec: u32,
    /// Nanoseconds (normally below 1e9).
    pub nsec: u32,
}

impl RosTime {
    /// A time from its two parts.
    pub const fn new(sec: u32, nsec: u32) -> Self {
        Self { sec, nsec }
    }

    /// Nanoseconds since the epoch (`sec * 1e9 + nsec`).
    pub const fn as_nanos(self) -> u64 {
        self.sec as u64 * 1_000_000_000 + self.nsec as u64
    }

    /// A time from nanoseconds since the epoch; saturates at the largest representable time.
    pub const fn from_nanos(ns: u64) -> Self {
        let sec = ns / 1_000_000_000;
        if sec > u32::MAX as u64 {
            return Self::new(u32::MAX, 999_999_999);
        }
        Self::new(sec as u32, (ns % 1_000_000_000) as u32)
    }

    /// Seconds as a float.
    pub fn as_secs_f64(self) -> f64 {
        self.sec as f64 + self.nsec as f64 * 1e-9
    }

    /// A time from float seconds, rounded to the nearest nanosecond; negative or non-finite
    /// inputs give zero, too large ones saturate.
    pub fn from_secs_f64(s: f64) -> Self {
        if !s.is_finite() || s <= 0.0 {
            return Self::default();
        }
        Self::from_nanos((s * 1e9).round().min(u64::MAX as f64) as u64)
    }

    /// Whether both parts are zero (publishers that do not stamp their messages leave this).
    pub const fn is_zero(self) -> bool {
        self.sec == 0 && self.nsec == 0
    }
}

impl fmt::Display for RosTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{:09}", self.sec, self.nsec)
    }
}

/// A ROS 1 `duration`: signed seconds and nanoseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RosDuration {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nsec: i32,
}

/// What went wrong while decoding (see [`RosDecodeError`] for where).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeErrorKind {
    /// The data ends before a value is complete.
    #[error("unexpected end of data: needed {needed} bytes, {available} left")]
    UnexpectedEnd {
        /// Bytes the value needs.
        needed: usize,
        /// Bytes left.
        available: usize,
    },
    /// A length prefix claims more elements than the remaining bytes can hold.
    #[error(
        "length prefix {len} is impossible: {remaining} bytes left, each element needs at least {min_element_size}"
    )]
    LengthTooLarge {
        /// The length prefix.
        len: u32,
        /// Bytes left after the prefix.
        remaining: usize,
        /// Smallest encoded size of one element.
        min_element_size: usize,
    },
    /// A `string` is not valid UTF-8.
    #[error("string of {len} bytes is not valid UTF-8")]
    InvalidUtf8 {
        /// Byte length of the string.
        len: usize,
    },
    /// Bytes are left over after the message.
    #[error("{extra} trailing bytes after the message")]
    TrailingBytes {
        /// How many.
        extra: usize,
    },
}

/// A message could not be decoded: which type, at which byte offset, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot decode {message_type}: {kind} (at byte {offset})")]
pub struct RosDecodeError {
    /// The ROS type being decoded (`pkg/Type`).
    pub message_type: &'static str,
    /// Offset in the serialized message where decoding failed.
    pub offset: usize,
    /// The cause.
    pub kind: DecodeErrorKind,
}

/// A bounds-checked cursor over serialized bytes.
#[derive(Debug)]
pub struct WireReader<'a> {
    data: &'a [u8],
    pos: usize,
    message_type: &'static str,
}

impl<'a> WireReader<'a> {
    /// A reader over `data` decoding a `message_type` (used in error reports).
    pub fn new(data: &'a [u8], message_type: &'static str) -> Self {
        Self {
            data,
            pos: 0,
            message_type,
        }
    }

    /// Bytes not consumed yet.
    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    /// Current offset.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// An error of `kind` at the current offset.
    pub fn error(&self, kind: DecodeErrorKind) -> RosDecodeError {
        RosDecodeError {
            message_type: self.message_type,
            offset: self.pos,
            kind,
        }
    }

    /// The next `n` bytes.
    pub fn take(&mut self, n: usize) -> Result<&'a [u8], RosDecodeError> {
        if n > self.remaining() {
            return Err(self.error(DecodeErrorKind::UnexpectedEnd {
                needed: n,
                available: self.remaining(),
            }));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    /// The next `N` bytes as an array.
    pub fn take_array<const N: usize>(&mut self) -> Result<[u8; N], RosDecodeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    /// Read a `u32` length prefix for `min_element_size`-byte elements and check that the
    /// remaining data can hold that many, before anything is allocated.
    pub fn length(&mut self, min_element_size: usize) -> Result<usize, RosDecodeError> {
        let start = self.pos;
        let len = u32::from_le_bytes(self.take_array()?);
        let need = (len as usize).saturating_mul(min_element_size.max(1));
        if need > self.remaining() {
            let remaining = self.remaining();
            self.pos = start;
            return Err(self.error(DecodeErrorKind::LengthTooLarge {
                len,
                remaining,
                min_element_size: min_element_size.max(1),
            }));
        }
        Ok(len as usize)
    }

    /// Fail unless every byte was consumed.
    pub fn finish(&self) -> Result<(), RosDecodeError> {
        match self.remaining() {
            0 => Ok(()),
            extra => Err(self.error(DecodeErrorKind::TrailingBytes { extra })),
        }
    }
}

/// A value with a ROS 1 wire encoding.
pub trait RosWire: Sized {
    /// The smallest number of bytes any value of this type encodes to (used to reject absurd
    /// length prefixes before allocating).
    const MIN_WIRE_SIZE: usize;
    /// Append the encoding of `self` to `out`.
    fn encode(&self, out: &mut Vec<u8>);
    /// Decode one value, advancing `r`.
    fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError>;
}

macro_rules! wire_primitive {
    ($($t:ty),*) => {$(
        impl RosWire for $t {
            const MIN_WIRE_SIZE: usize = std::mem::size_of::<$t>();
            fn encode(&self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
            fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
                Ok(<$t>::from_le_bytes(r.take_array()?))
            }
        }
    )*};
}
wire_primitive!(u8, i8, u16, i16, u32, i32, u64, i64, f32, f64);

impl RosWire for bool {
    const MIN_WIRE_SIZE: usize = 1;
    fn encode(&self, out: &mut Vec<u8>) {
        out.push(u8::from(*self));
    }
    /// Any non-zero byte is `true`, as in genpy and roscpp.
    fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
        Ok(r.take(1)?[0] != 0)
    }
}

impl RosWire for String {
    const MIN_WIRE_SIZE: usize = 4;
    fn encode(&self, out: &mut Vec<u8>) {
        // ROS strings cannot exceed u32::MAX bytes; a message that large cannot be sent anyway
        (self.len() as u32).encode(out);
        out.extend_from_slice(self.as_bytes());
    }
    fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
        let len = r.length(1)?;
        let start = r.position();
        let bytes = r.take(len)?;
        match std::str::from_utf8(bytes) {
            Ok(s) => Ok(s.to_string()),
            Err(_) => Err(RosDecodeError {
                message_type: r.message_type,
                offset: start,
                kind: DecodeErrorKind::InvalidUtf8 { len },
            }),
        }
    }
}

impl RosWire for RosTime {
    const MIN_WIRE_SIZE: usize = 8;
    fn encode(&self, out: &mut Vec<u8>) {
        self.sec.encode(out);
        self.nsec.encode(out);
    }
    fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
        Ok(Self {
            sec: u32::decode(r)?,
            nsec: u32::decode(r)?,
        })
    }
}

impl RosWire for RosDuration {
    const MIN_WIRE_SIZE: usize = 8;
    fn encode(&self, out: &mut Vec<u8>) {
        self.sec.encode(out);
        self.nsec.encode(out);
    }
    fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
        Ok(Self {
            sec: i32::decode(r)?,
            nsec: i32::decode(r)?,
        })
    }
}

/// Variable-length arrays (`type[]`).
impl<T: RosWire> RosWire for Vec<T> {
    const MIN_WIRE_SIZE: usize = 4;
    fn encode(&self, out: &mut Vec<u8>) {
        (self.len() as u32).encode(out);
        for v in self {
            v.encode(out);
        }
    }
    fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
        let len = r.length(T::MIN_WIRE_SIZE)?;
        let mut v = Vec::with_capacity(len);
        for _ in 0..len {
            v.push(T::decode(r)?);
        }
        Ok(v)
    }
}

/// Fixed-length arrays (`type[N]`): no length prefix.
impl<T: RosWire + Copy + Default, const N: usize> RosWire for [T; N] {
    const MIN_WIRE_SIZE: usize = N * T::MIN_WIRE_SIZE;
    fn encode(&self, out: &mut Vec<u8>) {
        for v in self {
            v.encode(out);
        }
    }
    fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
        let mut a = [T::default(); N];
        for slot in a.iter_mut() {
            *slot = T::decode(r)?;
        }
        Ok(a)
    }
}

/// A ROS 1 message type: its name, md5sum, full definition and wire codec.
pub trait RosMessage: RosWire {
    /// The ROS type name, `pkg/Type`.
    const TYPE: &'static str;
    /// The genmsg md5sum of the type, 32 lowercase hex digits.
    const MD5: &'static str;
    /// The full definition as rospy and rosbag store it (the `.msg` text, then each dependency
    /// after a line of 80 `=` and `MSG: pkg/Type`).
    const DEFINITION: &'static str;

    /// Serialize to a new buffer.
    fn serialize(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.encode(&mut out);
        out
    }

    /// Append the serialization to `out`.
    fn serialize_into(&self, out: &mut Vec<u8>) {
        self.encode(out);
    }

    /// Deserialize one complete message; trailing bytes are an error. Never panics: every read
    /// is bounds-checked and impossible lengths are rejected before allocating.
    fn deserialize(bytes: &[u8]) -> Result<Self, RosDecodeError> {
        let mut r = WireReader::new(bytes, Self::TYPE);
        let v = Self::decode(&mut r)?;
        r.finish()?;
        Ok(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absurd_lengths_are_rejected_before_allocating() {
        let bytes = u32::MAX.to_le_bytes();
        let mut r = WireReader::new(&bytes, "t/T");
        let err = Vec::<String>::decode(&mut r).unwrap_err();
        assert!(
            matches!(err.kind, DecodeErrorKind::LengthTooLarge { .. }),
            "{err}"
        );
        assert_eq!(err.offset, 0);
    }

    #[test]
    fn time_conversions() {
        let t = RosTime::new(12, 500_000_000);
        assert_eq!(t.as_nanos(), 12_500_000_000);
        assert_eq!(RosTime::from_nanos(t.as_nanos()), t);
        assert_eq!(RosTime::from_secs_f64(12.5), t);
        assert_eq!(t.to_string(), "12.500000000");
        assert_eq!(RosTime::from_secs_f64(-1.0), RosTime::default());
        assert_eq!(RosTime::from_nanos(u64::MAX).sec, u32::MAX);
    }

    #[test]
    fn invalid_utf8_reports_offset() {
        let mut bytes = 2u32.to_le_bytes().to_vec();
        bytes.extend_from_slice(&[0xff, 0xfe]);
        let err = String::decode(&mut WireReader::new(&bytes, "t/T")).unwrap_err();
        assert_eq!(err.offset, 4);
        assert!(matches!(err.kind, DecodeErrorKind::InvalidUtf8 { len: 2 }));
    }
}
