//! TCPROS framing: the connection header (a `u32` length, then fields each a `u32` length and
//! `key=value`) and message frames (a `u32` length, then the serialized message). No I/O
//! policy here beyond bounded reads: every length is checked before allocating.

use std::collections::BTreeMap;
use std::io::{Read, Write};

/// Largest connection header accepted (rospy's are a few KiB: the message definition).
pub const MAX_HEADER: usize = 1 << 20;
/// Largest message frame accepted by default.
pub const MAX_FRAME: usize = 64 << 20;

/// A malformed TCPROS header or frame, or a transport failure.
#[derive(Debug, thiserror::Error)]
pub enum TcprosError {
    /// Reading or writing failed (including the peer closing the connection).
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// A length prefix is over the limit.
    #[error("{what} of {len} bytes is over the {limit}-byte limit")]
    TooLarge {
        /// Header or frame.
        what: &'static str,
        /// Claimed length.
        len: usize,
        /// The limit.
        limit: usize,
    },
    /// The header's fields do not add up.
    #[error("malformed connection header: {0}")]
    BadHeader(String),
}

impl TcprosError {
    /// Whether this is the peer closing the connection cleanly (between frames).
    pub fn is_eof(&self) -> bool {
        matches!(self, TcprosError::Io(e) if e.kind() == std::io::ErrorKind::UnexpectedEof)
    }
}

/// A parsed connection header.
pub type Header = BTreeMap<String, String>;

/// Encodes a connection header (with its length prefix).
pub fn encode_header(fields: &[(&str, &str)]) -> Vec<u8> {
    let mut body = Vec::new();
    for (k, v) in fields {
        let f = format!("{k}={v}");
        body.extend_from_slice(&(f.len() as u32).to_le_bytes());
        body.extend_from_slice(f.as_bytes());
    }
    let mut out = (body.len() as u32).to_le_bytes().to_vec();
    out.extend_from_slice(&body);
    out
}

/// Decodes the fields of a header body (without its total length prefix).
pub fn parse_header(body: &[u8]) -> Result<Header, TcprosError> {
    let mut out = Header::new();
    let mut pos = 0;
    while pos < body.len() {
        let Some(len) = body.get(pos..pos + 4) else {
            return Err(TcprosError::BadHeader(format!(
                "{} stray bytes at offset {pos}",
                body.len() - pos
            )));
        };
        let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
        pos += 4;
        let Some(field) = body.get(pos..pos.saturating_add(len)) else {
            return Err(TcprosError::BadHeader(format!(
                "field at offset {} claims {len} bytes, {} left",
                pos - 4,
                body.len() - pos
            )));
        };
        pos += len;
        let Ok(field) = std::str::from_utf8(field) else {
            return Err(TcprosError::BadHeader(format!(
                "field at offset {} is not UTF-8",
                pos - len - 4
            )));
        };
        let Some((k, v)) = field.split_once('=') else {
            return Err(TcprosError::BadHeader(format!(
                "field {:?} has no `=`",
                field.chars().take(40).collect::<String>()
            )));
        };
        out.insert(k.to_string(), v.to_string());
    }
    Ok(out)
}

fn read_len(r: &mut impl Read) -> Result<usize, TcprosError> {
    let mut b = [0u8; 4];
    r.read_exact(&mut b)?;
    Ok(u32::from_le_bytes(b) as usize)
}

fn read_exact_vec(r: &mut impl Read, len: usize) -> Result<Vec<u8>, TcprosError> {
    // Grow as data arrives rather than trusting the prefix with one big allocation.
    let mut buf = Vec::with_capacity(len.min(1 << 16));
    let got = r.take(len as u64).read_to_end(&mut buf)?;
    if got < len {
        return Err(TcprosError::Io(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            format!("connection closed after {got} of {len} bytes"),
        )));
    }
    Ok(buf)
}

/// Reads one connection header.
pub fn read_header(r: &mut impl Read) -> Result<Header, TcprosError> {
    let len = read_len(r)?;
    if len > MAX_HEADER {
        return Err(TcprosError::TooLarge {
            what: "connection header",
            len,
            limit: MAX_HEADER,
        });
    }
    parse_header(&read_exact_vec(r, len)?)
}

/// Writes one connection header.
pub fn write_header(w: &mut impl Write, fields: &[(&str, &str)]) -> Result<(), TcprosError> {
    w.write_all(&encode_header(fields))?;
    w.flush()?;
    Ok(())
}

/// Reads one message frame of at most `limit` bytes.
pub fn read_frame(r: &mut impl Read, limit: usize) -> Result<Vec<u8>, TcprosError> {
    let len = read_len(r)?;
    if len > limit {
        return Err(TcprosError::TooLarge {
            what: "message frame",
            len,
            limit,
        });
    }
    read_exact_vec(r, len)
}

/// A frame: the length prefix and `payload`.
pub fn frame(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 4);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_round_trip() {
        let bytes = encode_header(&[
            ("callerid", "/umbrella"),
            ("topic", "/a"),
            ("md5sum", "*"),
            ("message_definition", "string data\nint32 x=1"),
        ]);
        let h = read_header(&mut bytes.as_slice()).unwrap();
        assert_eq!(h["callerid"], "/umbrella");
        assert_eq!(h["message_definition"], "string data\nint32 x=1");
        assert_eq!(h.len(), 4);
    }

    #[test]
    fn malformed_headers_are_errors() {
        // A field claiming more bytes than the header holds.
        let mut body = 100u32.to_le_bytes().to_vec();
        body.extend_from_slice(b"topic=/a");
        let e = parse_header(&body).unwrap_err().to_string();
        assert!(e.contains("claims 100 bytes"), "{e}");
        // No `=`.
        let bad = encode_header(&[("x", "y")]);
        let mut b2 = bad[4..].to_vec();
        b2[4 + 1] = b':';
        assert!(
            parse_header(&b2)
                .unwrap_err()
                .to_string()
                .contains("no `=`")
        );
        // Stray bytes, non-UTF-8.
        assert!(
            parse_header(&[1, 2])
                .unwrap_err()
                .to_string()
                .contains("stray")
        );
        let mut nu = 2u32.to_le_bytes().to_vec();
        nu.extend_from_slice(&[0xff, b'=']);
        assert!(parse_header(&nu).unwrap_err().to_string().contains("UTF-8"));
        // An absurd total length is refused before reading.
        let huge = u32::MAX.to_le_bytes();
        assert!(matches!(
            read_header(&mut huge.as_slice()),
            Err(TcprosError::TooLarge { .. })
        ));
        // Truncated.
        let t = encode_header(&[("topic", "/abc")]);
        let e = read_header(&mut &t[..t.len() - 2]).unwrap_err();
        assert!(e.is_eof(), "{e}");
    }

    #[test]
    fn frames_are_bounded() {
        let f = frame(b"hello");
        assert_eq!(read_frame(&mut f.as_slice(), 10).unwrap(), b"hello");
        assert!(matches!(
            read_frame(&mut f.as_slice(), 4),
            Err(TcprosError::TooLarge { len: 5, .. })
        ));
        let e = read_frame(&mut &f[..6], 10).unwrap_err();
        assert!(e.to_string().contains("after 2 of 5"), "{e}");
        assert!(read_frame(&mut &[][..], 10).unwrap_err().is_eof());
    }
}
