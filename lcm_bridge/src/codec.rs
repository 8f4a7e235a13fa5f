//! Runtime of the LCM wire codec: the [`LcmMessage`] trait the generated types
//! implement, the bounds-checked [`Reader`], errors, and a small deterministic
//! generator ([`SampleRng`], [`Sample`]) for tests and fuzzing.
//!
//! Wire format (as lcm-gen's C, Python and Java coders): big-endian integers
//! and IEEE floats, `boolean` and `byte` one byte each, `string` as a signed
//! 32-bit length that counts the terminating NUL, the bytes, then the NUL.
//! Arrays have no length prefix: their sizes are members encoded earlier.
//! Only a top-level message starts with its 8-byte fingerprint.
//!
//! Decoding policy (never panics, whatever the input):
//! - the fingerprint must match ([`DecodeError::Fingerprint`]);
//! - every read is bounds-checked ([`DecodeError::Truncated`]);
//! - a string length must be 1..=remaining, its last byte NUL and the rest
//!   UTF-8; interior NULs are kept (the Python coder can produce them);
//! - an array size must be non-negative and at most the bytes left divided by
//!   the smallest possible encoded element, checked *before* allocating, so
//!   memory stays proportional to the input length;
//! - nesting is limited to [`MAX_DEPTH`] struct levels (recursive types);
//! - a `boolean` byte other than 0 decodes as `true`, like the C and Python
//!   coders (so re-encoding normalises it to 1);
//! - [`LcmMessage::decode`] rejects trailing bytes after the message
//!   ([`DecodeError::TrailingBytes`]): LCM publishers send exactly one encoded
//!   message per event, so extra bytes mean a type or framing mismatch. Use
//!   [`LcmMessage::decode_prefix`] to accept them and learn the length used.

use std::fmt;

/// Maximum struct nesting depth accepted by decoders.
pub const MAX_DEPTH: usize = 64;

/// Why a buffer could not be decoded. Every variant names the field (or type)
/// and the byte offset in the message (fingerprint included) where it failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The buffer cannot even hold the fingerprint.
    #[error("{type_name}: {len}-byte buffer is shorter than the 8-byte fingerprint")]
    NoFingerprint {
        /// Type being decoded.
        type_name: &'static str,
        /// Buffer length.
        len: usize,
    },
    /// The fingerprint is not this type's.
    #[error(
        "{type_name}: fingerprint {got:#018x} at offset 0 does not match expected {expected:#018x}"
    )]
    Fingerprint {
        /// Type being decoded.
        type_name: &'static str,
        /// This type's fingerprint.
        expected: u64,
        /// Fingerprint found in the buffer.
        got: u64,
    },
    /// A value runs past the end of the buffer.
    #[error("{field}: needs {needed} bytes at offset {offset}, only {available} left")]
    Truncated {
        /// `package.type.member` being read.
        field: &'static str,
        /// Offset of the value.
        offset: usize,
        /// Bytes needed.
        needed: u64,
        /// Bytes left.
        available: usize,
    },
    /// A string length prefix is zero, negative or too large.
    #[error("{field}: string length {len} at offset {offset} is invalid ({available} bytes left)")]
    BadStringLength {
        /// `package.type.member` being read.
        field: &'static str,
        /// Offset of the length prefix.
        offset: usize,
        /// Length read (counts the NUL).
        len: i64,
        /// Bytes left after the prefix.
        available: usize,
    },
    /// A string does not end with NUL.
    #[error("{field}: string at offset {offset} is not NUL-terminated")]
    MissingNul {
        /// `package.type.member` being read.
        field: &'static str,
        /// Offset of the string bytes.
        offset: usize,
    },
    /// A string is not valid UTF-8.
    #[error(
        "{field}: string at offset {offset} is not valid UTF-8 (byte {valid_up_to} of the string)"
    )]
    Utf8 {
        /// `package.type.member` being read.
        field: &'static str,
        /// Offset of the string bytes.
        offset: usize,
        /// Length of the valid prefix.
        valid_up_to: usize,
    },
    /// A variable array size member is negative.
    #[error("{field}: array size {size} at offset {offset} is negative")]
    NegativeSize {
        /// `package.type.member` being read.
        field: &'static str,
        /// Offset where the array starts.
        offset: usize,
        /// Size read.
        size: i64,
    },
    /// An array size cannot be satisfied by the bytes left.
    #[error(
        "{field}: array of {size} elements (at least {min_elem} bytes each) at offset {offset} cannot fit in the {available} bytes left"
    )]
    ArrayTooLarge {
        /// `package.type.member` being read.
        field: &'static str,
        /// Offset where the array starts.
        offset: usize,
        /// Size read.
        size: i64,
        /// Smallest encoded element.
        min_elem: u64,
        /// Bytes left.
        available: usize,
    },
    /// Recursive types nested deeper than [`MAX_DEPTH`].
    #[error("{type_name}: struct nesting deeper than {max} at offset {offset}")]
    TooDeep {
        /// Type entered.
        type_name: &'static str,
        /// Offset where it starts.
        offset: usize,
        /// The limit.
        max: usize,
    },
    /// Bytes left over after a complete message.
    #[error("{type_name}: {extra} trailing bytes after the message end at offset {offset}")]
    TrailingBytes {
        /// Type decoded.
        type_name: &'static str,
        /// Where the message ended.
        offset: usize,
        /// Bytes left over.
        extra: usize,
    },
}

/// Why a value could not be encoded (the value is inconsistent, never I/O).
///
/// Size members are not a source of errors: the encoder writes each one from
/// the length of the array it sizes, whatever the struct's field holds. What
/// remains are values no LCM message can represent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// Two arrays (or two rows of one array) sized by the same member have
    /// different lengths, so no single value of the member fits both.
    #[error(
        "{size_member} sizes arrays of different lengths: {first_field} has {first_len}, {field} has {len}"
    )]
    SizeConflict {
        /// `package.type.member` of the size member.
        size_member: &'static str,
        /// The array seen first.
        first_field: &'static str,
        /// Its length.
        first_len: usize,
        /// The array that disagrees.
        field: &'static str,
        /// Its length.
        len: usize,
    },
    /// An array is longer than its size member's integer type can count.
    #[error(
        "{field}: array of {len} elements is too long for its size member {size_member} ({size_type})"
    )]
    SizeOverflow {
        /// `package.type.member` of the array.
        field: &'static str,
        /// Its length.
        len: usize,
        /// `package.type.member` of the size member.
        size_member: &'static str,
        /// The size member's LCM type (`int8_t`, …).
        size_type: &'static str,
    },
    /// A string does not fit the 32-bit length prefix.
    #[error("{field}: string of {len} bytes is too long for LCM")]
    StringTooLong {
        /// `package.type.member`.
        field: &'static str,
        /// Byte length.
        len: usize,
    },
}

/// A type generated from an `.lcm` struct.
pub trait LcmMessage: Sized {
    /// The recursive fingerprint sent first in every top-level message.
    const FINGERPRINT: u64;
    /// The struct's own (non-recursive) hash.
    const BASE_HASH: u64;
    /// `package.name` as written in the `.lcm` file.
    const LCM_NAME: &'static str;
    /// Smallest possible encoded body (used to bound array allocations).
    const MIN_BODY_SIZE: usize;

    /// Append the body (no fingerprint) to `w`.
    fn encode_body(&self, w: &mut Vec<u8>) -> Result<(), EncodeError>;

    /// Read a body (no fingerprint) from `r`.
    fn decode_body(r: &mut Reader<'_>) -> Result<Self, DecodeError>;

    /// Fingerprint + body. Size members are written from the lengths of the
    /// arrays they size (the struct's own value only when no array constrains
    /// it, e.g. the inner size of an empty 2-D array), so for a consistent
    /// value the bytes are lcm-gen's. Fails only for values no message can
    /// represent: arrays sized by one member with different lengths, an array
    /// longer than its size member's type counts, a string over 2 GiB.
    fn try_encode(&self) -> Result<Vec<u8>, EncodeError> {
        let mut w = Vec::with_capacity(8 + Self::MIN_BODY_SIZE);
        w.extend_from_slice(&Self::FINGERPRINT.to_be_bytes());
        self.encode_body(&mut w)?;
        Ok(w)
    }

    /// Fingerprint + body.
    ///
    /// A size member that disagrees with its array cannot make this fail: the
    /// array's length is what is sent.
    ///
    /// # Panics
    ///
    /// When [`LcmMessage::try_encode`] fails: arrays sized by one member with
    /// different lengths, an array longer than its size member's integer type
    /// counts, or a string of 2 GiB (a programming error, not input). Code
    /// that builds such values from input should call `try_encode`.
    fn encode(&self) -> Vec<u8> {
        match self.try_encode() {
            Ok(v) => v,
            Err(e) => panic!("cannot encode {}: {e}", Self::LCM_NAME),
        }
    }

    /// Decode a complete message; trailing bytes are an error.
    fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        let (v, used) = Self::decode_prefix(buf)?;
        if used != buf.len() {
            return Err(DecodeError::TrailingBytes {
                type_name: Self::LCM_NAME,
                offset: used,
                extra: buf.len() - used,
            });
        }
        Ok(v)
    }

    /// Decode a message at the start of `buf`; returns it and the bytes used.
    fn decode_prefix(buf: &[u8]) -> Result<(Self, usize), DecodeError> {
        let Some(fp) = buf.get(..8) else {
            return Err(DecodeError::NoFingerprint {
                type_name: Self::LCM_NAME,
                len: buf.len(),
            });
        };
        let got = u64::from_be_bytes(fp.try_into().unwrap_or([0; 8]));
        if got != Self::FINGERPRINT {
            return Err(DecodeError::Fingerprint {
                type_name: Self::LCM_NAME,
                expected: Self::FINGERPRINT,
                got,
            });
        }
        let mut r = Reader::new_at(buf, 8);
        let v = Self::decode_body(&mut r)?;
        Ok((v, r.pos()))
    }
}

/// The fingerprint at the start of an encoded message, if there are 8 bytes.
pub fn fingerprint_of(buf: &[u8]) -> Option<u64> {
    buf.get(..8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_be_bytes)
}

/// Bounds-checked big-endian cursor over a message buffer.
#[derive(Debug, Clone)]
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    depth: usize,
}

macro_rules! read_num {
    ($name:ident, $t:ty, $n:expr) => {
        #[doc = concat!("Read a big-endian `", stringify!($t), "`.")]
        pub fn $name(&mut self, field: &'static str) -> Result<$t, DecodeError> {
            let b = self.take(field, $n)?;
            let mut a = [0u8; $n];
            a.copy_from_slice(b);
            Ok(<$t>::from_be_bytes(a))
        }
    };
}

impl<'a> Reader<'a> {
    /// A reader over `buf` starting at offset 0 (a body without fingerprint).
    pub fn new(buf: &'a [u8]) -> Self {
        Self::new_at(buf, 0)
    }

    /// A reader over `buf` starting at `pos` (offsets stay relative to `buf`).
    pub fn new_at(buf: &'a [u8], pos: usize) -> Self {
        Reader {
            buf,
            pos: pos.min(buf.len()),
            depth: 0,
        }
    }

    /// Current offset.
    pub fn pos(&self) -> usize {
        self.pos
    }

    /// Bytes left.
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// Take `n` raw bytes.
    pub fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], DecodeError> {
        if n > self.remaining() {
            return Err(DecodeError::Truncated {
                field,
                offset: self.pos,
                needed: n as u64,
                available: self.remaining(),
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    read_num!(read_i8, i8, 1);
    read_num!(read_u8, u8, 1);
    read_num!(read_i16, i16, 2);
    read_num!(read_i32, i32, 4);
    read_num!(read_i64, i64, 8);
    read_num!(read_f32, f32, 4);
    read_num!(read_f64, f64, 8);

    /// Read a `boolean` (non-zero is `true`).
    pub fn read_bool(&mut self, field: &'static str) -> Result<bool, DecodeError> {
        Ok(self.read_u8(field)? != 0)
    }

    /// Read a `string`: length (with NUL), bytes, NUL.
    pub fn read_string(&mut self, field: &'static str) -> Result<String, DecodeError> {
        let at = self.pos;
        let len = self.read_i32(field)? as i64;
        if len < 1 || len as u64 > self.remaining() as u64 {
            return Err(DecodeError::BadStringLength {
                field,
                offset: at,
                len,
                available: self.remaining(),
            });
        }
        let start = self.pos;
        let bytes = self.take(field, len as usize)?;
        let (body, nul) = bytes.split_at(bytes.len() - 1);
        if nul != [0] {
            return Err(DecodeError::MissingNul {
                field,
                offset: start,
            });
        }
        match std::str::from_utf8(body) {
            Ok(s) => Ok(s.to_owned()),
            Err(e) => Err(DecodeError::Utf8 {
                field,
                offset: start,
                valid_up_to: e.valid_up_to(),
            }),
        }
    }

    /// Validate an array size against the bytes left, before allocating:
    /// `size * max(min_elem, 1)` must fit.
    pub fn array_len(
        &self,
        field: &'static str,
        size: i64,
        min_elem: u64,
    ) -> Result<usize, DecodeError> {
        if size < 0 {
            return Err(DecodeError::NegativeSize {
                field,
                offset: self.pos,
                size,
            });
        }
        let need = (size as u64).saturating_mul(min_elem.max(1));
        if need > self.remaining() as u64 {
            return Err(DecodeError::ArrayTooLarge {
                field,
                offset: self.pos,
                size,
                min_elem,
                available: self.remaining(),
            });
        }
        Ok(size as usize)
    }

    /// Read `size` raw bytes of a `byte[size]` array.
    pub fn read_bytes(&mut self, field: &'static str, size: i64) -> Result<&'a [u8], DecodeError> {
        let n = self.array_len(field, size, 1)?;
        self.take(field, n)
    }

    /// Read a fixed `byte[N]` array.
    pub fn read_byte_array<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[u8; N], DecodeError> {
        let b = self.take(field, N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(b);
        Ok(a)
    }

    /// Enter a nested struct (depth-limited).
    pub fn enter(&mut self, type_name: &'static str) -> Result<(), DecodeError> {
        if self.depth >= MAX_DEPTH {
            return Err(DecodeError::TooDeep {
                type_name,
                offset: self.pos,
                max: MAX_DEPTH,
            });
        }
        self.depth += 1;
        Ok(())
    }

    /// Leave a nested struct.
    pub fn leave(&mut self) {
        self.depth = self.depth.saturating_sub(1);
    }
}

/// Convert the `Vec` built for a fixed-size dimension into an array.
pub fn into_array<T, const N: usize>(
    v: Vec<T>,
    field: &'static str,
) -> Result<[T; N], DecodeError> {
    let len = v.len();
    v.try_into().map_err(|_| DecodeError::ArrayTooLarge {
        field,
        offset: 0,
        size: len as i64,
        min_elem: 0,
        available: 0,
    })
}

/// Append an LCM string.
pub fn put_string(w: &mut Vec<u8>, field: &'static str, s: &str) -> Result<(), EncodeError> {
    let len = s.len() + 1;
    let Ok(len32) = i32::try_from(len) else {
        return Err(EncodeError::StringTooLong {
            field,
            len: s.len(),
        });
    };
    w.extend_from_slice(&len32.to_be_bytes());
    w.extend_from_slice(s.as_bytes());
    w.push(0);
    Ok(())
}

/// The value of one size member while encoding: the length of the arrays it
/// sizes, checked to agree (generated `encode_body`s use it; see
/// [`LcmMessage::try_encode`]).
#[derive(Debug, Clone)]
pub struct SizeOf {
    member: &'static str,
    seen: Option<(&'static str, usize)>,
}

impl SizeOf {
    /// No array seen yet for size member `member` (`package.type.member`).
    pub fn new(member: &'static str) -> Self {
        SizeOf { member, seen: None }
    }

    /// One array (or row) of `len` elements sized by this member.
    pub fn observe(&mut self, field: &'static str, len: usize) -> Result<(), EncodeError> {
        match self.seen {
            None => {
                self.seen = Some((field, len));
                Ok(())
            }
            Some((_, l)) if l == len => Ok(()),
            Some((first_field, first_len)) => Err(EncodeError::SizeConflict {
                size_member: self.member,
                first_field,
                first_len,
                field,
                len,
            }),
        }
    }

    /// The value to write: the observed length converted to the member's
    /// type, or `unconstrained` (the struct's field) when no array was seen.
    pub fn value<T: TryFrom<usize>>(
        &self,
        unconstrained: T,
        size_type: &'static str,
    ) -> Result<T, EncodeError> {
        match self.seen {
            None => Ok(unconstrained),
            Some((field, len)) => T::try_from(len).map_err(|_| EncodeError::SizeOverflow {
                field,
                len,
                size_member: self.member,
                size_type,
            }),
        }
    }
}

/// Deterministic pseudo-random source for [`Sample`] (SplitMix64).
#[derive(Debug, Clone)]
pub struct SampleRng {
    state: u64,
    depth: usize,
    max_count: usize,
}

impl SampleRng {
    /// A generator from a seed; arrays get 0..=3 elements.
    pub fn new(seed: u64) -> Self {
        SampleRng {
            state: seed,
            depth: 0,
            max_count: 3,
        }
    }

    /// Like [`SampleRng::new`] with arrays of up to `max_count` elements.
    pub fn with_max_count(seed: u64, max_count: usize) -> Self {
        SampleRng {
            state: seed,
            depth: 0,
            max_count,
        }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`), else 0.
    pub fn below(&mut self, n: u64) -> u64 {
        if n == 0 { 0 } else { self.next_u64() % n }
    }

    /// Random `int8_t`.
    pub fn i8(&mut self) -> i8 {
        self.next_u64() as i8
    }
    /// Random `int16_t`.
    pub fn i16(&mut self) -> i16 {
        self.next_u64() as i16
    }
    /// Random `int32_t`.
    pub fn i32(&mut self) -> i32 {
        self.next_u64() as i32
    }
    /// Random `int64_t`.
    pub fn i64(&mut self) -> i64 {
        self.next_u64() as i64
    }
    /// Random `byte`.
    pub fn u8(&mut self) -> u8 {
        self.next_u64() as u8
    }
    /// Random `boolean`.
    pub fn bool(&mut self) -> bool {
        self.next_u64() & 1 == 1
    }
    /// Random finite `double` (some special values, never NaN).
    pub fn f64(&mut self) -> f64 {
        match self.below(8) {
            0 => 0.0,
            1 => -0.0,
            2 => (self.below(2001) as f64) - 1000.0,
            3 => f64::MAX,
            _ => {
                let v = f64::from_bits(self.next_u64());
                if v.is_finite() { v } else { 1.5 }
            }
        }
    }
    /// Random finite `float` (never NaN).
    pub fn f32(&mut self) -> f32 {
        match self.below(6) {
            0 => 0.0,
            1 => -0.0,
            2 => (self.below(2001) as f32) - 1000.0,
            _ => {
                let v = f32::from_bits(self.next_u64() as u32);
                if v.is_finite() { v } else { 0.25 }
            }
        }
    }
    /// Random short UTF-8 string (ASCII and multi-byte characters, no NUL).
    pub fn string(&mut self) -> String {
        const ALPHABET: &[char] = &['a', 'Z', '0', ' ', '_', '/', 'é', 'ß', '✓', '🦀', 'λ', '"'];
        let n = self.below(12);
        (0..n)
            .map(|_| ALPHABET[self.below(ALPHABET.len() as u64) as usize])
            .collect()
    }
    /// Random array size (0 once nested deeper than 3 levels).
    pub fn count(&mut self) -> usize {
        if self.depth > 3 {
            0
        } else {
            self.below(self.max_count as u64 + 1) as usize
        }
    }
    /// Enter a nested struct.
    pub fn enter(&mut self) {
        self.depth += 1;
    }
    /// Leave a nested struct.
    pub fn leave(&mut self) {
        self.depth = self.depth.saturating_sub(1);
    }
}

/// Random valid values of generated types, for tests and fuzzing.
pub trait Sample: Sized {
    /// A random value whose variable arrays agree with their size members.
    fn sample(rng: &mut SampleRng) -> Self;
}

/// Type-erased description of a generated type.
#[derive(Clone, Copy)]
pub struct TypeInfo {
    /// `package.name`.
    pub lcm_name: &'static str,
    /// Rust path of the generated type.
    pub rust_name: &'static str,
    /// Recursive fingerprint.
    pub fingerprint: u64,
    /// Non-recursive hash.
    pub base_hash: u64,
    /// Decode a full message (fingerprint included) and re-encode it.
    pub reencode: fn(&[u8]) -> Result<Vec<u8>, DecodeError>,
    /// Decode a body without fingerprint (reaches deeper for fuzzing).
    pub decode_body: fn(&[u8]) -> Result<(), DecodeError>,
    /// Encode a random value (fingerprint included).
    pub sample_encoded: fn(&mut SampleRng) -> Vec<u8>,
}

impl fmt::Debug for TypeInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TypeInfo")
            .field("lcm_name", &self.lcm_name)
            .field("rust_name", &self.rust_name)
            .field("fingerprint", &format_args!("{:#018x}", self.fingerprint))
            .finish()
    }
}

fn erased_reencode<T: LcmMessage>(buf: &[u8]) -> Result<Vec<u8>, DecodeError> {
    let v = T::decode(buf)?;
    // A decoded value always has consistent sizes; fall back to the input
    // rather than panic if that ever failed.
    Ok(v.try_encode().unwrap_or_else(|_| buf.to_vec()))
}

fn erased_decode_body<T: LcmMessage>(buf: &[u8]) -> Result<(), DecodeError> {
    T::decode_body(&mut Reader::new(buf)).map(|_| ())
}

fn erased_sample<T: LcmMessage + Sample>(rng: &mut SampleRng) -> Vec<u8> {
    let v = T::sample(rng);
    v.try_encode().unwrap_or_default()
}

impl TypeInfo {
    /// Describe `T`.
    pub const fn of<T: LcmMessage + Sample>(rust_name: &'static str) -> TypeInfo {
        TypeInfo {
            lcm_name: T::LCM_NAME,
            rust_name,
            fingerprint: T::FINGERPRINT,
            base_hash: T::BASE_HASH,
            reencode: erased_reencode::<T>,
            decode_body: erased_decode_body::<T>,
            sample_encoded: erased_sample::<T>,
        }
    }
}
