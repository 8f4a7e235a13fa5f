//! LCM's UDP datagram format (no I/O): parsing and building datagrams.
//!
//! Short message (`LC02`): BE u32 magic `0x4c433032`, BE u32 sequence number,
//! the channel name NUL-terminated (at most 63 bytes), then the payload.
//!
//! Fragment (`LC03`): BE u32 magic `0x4c433033`, u32 sequence number, u32
//! payload size (whole message, channel excluded), u32 offset of this
//! fragment's data in the payload, u16 fragment number, u16 fragment count;
//! fragment 0 carries the NUL-terminated channel before its data.
//!
//! As in the official library, a message goes out short when the datagram
//! fits [`MAX_DATAGRAM_SIZE`] (65,507 bytes, the largest IPv4 UDP payload) and
//! in fragments of at most [`MAX_FRAGMENT_PAYLOAD`] bytes after the header
//! otherwise.

/// Magic of a short (single-datagram) message: "LC02".
pub const MAGIC_SHORT: u32 = 0x4c43_3032;
/// Magic of a fragment: "LC03".
pub const MAGIC_LONG: u32 = 0x4c43_3033;
/// Longest channel name, in bytes (without the NUL).
pub const MAX_CHANNEL_LEN: usize = 63;
/// Header of a short message.
pub const SHORT_HEADER_SIZE: usize = 8;
/// Header of a fragment.
pub const FRAGMENT_HEADER_SIZE: usize = 20;
/// Largest datagram sent (IPv4 UDP payload limit).
pub const MAX_DATAGRAM_SIZE: usize = 65_507;
/// Bytes after the header in a full fragment (65,487, as the official library).
pub const MAX_FRAGMENT_PAYLOAD: usize = MAX_DATAGRAM_SIZE - FRAGMENT_HEADER_SIZE;

/// A parsed datagram borrowing from the receive buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Datagram<'a> {
    /// A complete message in one datagram.
    Short {
        /// Sender's sequence number.
        seq: u32,
        /// Channel name.
        channel: &'a str,
        /// Encoded message.
        payload: &'a [u8],
    },
    /// One fragment of a larger message.
    Fragment(Fragment<'a>),
}

/// One `LC03` fragment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Fragment<'a> {
    /// Sender's sequence number (shared by all fragments of the message).
    pub seq: u32,
    /// Size of the whole payload (channel excluded).
    pub msg_size: u32,
    /// Offset of `data` in the payload.
    pub offset: u32,
    /// Fragment number, `0..count`.
    pub index: u16,
    /// Number of fragments of the message.
    pub count: u16,
    /// Channel name, present in fragment 0 only.
    pub channel: Option<&'a str>,
    /// This fragment's share of the payload.
    pub data: &'a [u8],
}

/// Why a datagram was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    /// Shorter than its header.
    #[error("datagram of {len} bytes is shorter than the {need}-byte header")]
    TooShort {
        /// Datagram length.
        len: usize,
        /// Header length needed.
        need: usize,
    },
    /// Neither `LC02` nor `LC03`.
    #[error("bad magic {magic:#010x} at offset 0")]
    BadMagic {
        /// Magic found.
        magic: u32,
    },
    /// No NUL within the first 64 bytes of the channel field.
    #[error("channel name at offset {offset} is not NUL-terminated within {max} bytes")]
    ChannelTooLong {
        /// Offset of the channel name.
        offset: usize,
        /// The limit.
        max: usize,
    },
    /// Channel name is not UTF-8.
    #[error("channel name at offset {offset} is not valid UTF-8")]
    ChannelNotUtf8 {
        /// Offset of the channel name.
        offset: usize,
    },
    /// Fragment number not below the fragment count.
    #[error("fragment {index} of {count} is out of range")]
    FragmentIndex {
        /// Fragment number.
        index: u16,
        /// Fragment count.
        count: u16,
    },
    /// Fragment data lies outside the message.
    #[error("fragment data [{offset}, {offset}+{len}) exceeds the {msg_size}-byte message")]
    FragmentRange {
        /// Fragment offset.
        offset: u32,
        /// Fragment data length.
        len: usize,
        /// Message size.
        msg_size: u32,
    },
    /// Channel name longer than [`MAX_CHANNEL_LEN`] or containing NUL (send side).
    #[error("channel {channel:?} is invalid: {why}")]
    BadChannel {
        /// The channel.
        channel: String,
        /// Why.
        why: &'static str,
    },
    /// Payload too large for the fragment header fields (send side).
    #[error("message of {len} bytes cannot be fragmented (limit {max})")]
    MessageTooLarge {
        /// Payload length.
        len: usize,
        /// Limit.
        max: usize,
    },
}

impl PacketError {
    /// True for errors about sizes (counted as oversized rather than malformed).
    pub fn is_oversized(&self) -> bool {
        matches!(
            self,
            PacketError::ChannelTooLong { .. } | PacketError::MessageTooLarge { .. }
        )
    }
}

fn be32(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[at..at + 4]);
    u32::from_be_bytes(a)
}

fn be16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

/// Split a NUL-terminated channel name starting at `at`.
fn channel_at(buf: &[u8], at: usize) -> Result<(&str, usize), PacketError> {
    let window = &buf[at..buf.len().min(at + MAX_CHANNEL_LEN + 1)];
    let Some(nul) = window.iter().position(|b| *b == 0) else {
        return Err(PacketError::ChannelTooLong {
            offset: at,
            max: MAX_CHANNEL_LEN,
        });
    };
    let name = std::str::from_utf8(&window[..nul])
        .map_err(|_| PacketError::ChannelNotUtf8 { offset: at })?;
    Ok((name, at + nul + 1))
}

/// Parse one received datagram. Never panics.
pub fn parse_datagram(buf: &[u8]) -> Result<Datagram<'_>, PacketError> {
    if buf.len() < SHORT_HEADER_SIZE {
        return Err(PacketError::TooShort {
            len: buf.len(),
            need: SHORT_HEADER_SIZE,
        });
    }
    let magic = be32(buf, 0);
    let seq = be32(buf, 4);
    match magic {
        MAGIC_SHORT => {
            let (channel, data_at) = channel_at(buf, SHORT_HEADER_SIZE)?;
            Ok(Datagram::Short {
                seq,
                channel,
                payload: &buf[data_at..],
            })
        }
        MAGIC_LONG => {
            if buf.len() < FRAGMENT_HEADER_SIZE {
                return Err(PacketError::TooShort {
                    len: buf.len(),
                    need: FRAGMENT_HEADER_SIZE,
                });
            }
            let msg_size = be32(buf, 8);
            let offset = be32(buf, 12);
            let index = be16(buf, 16);
            let count = be16(buf, 18);
            if index >= count {
                return Err(PacketError::FragmentIndex { index, count });
            }
            let (channel, data_at) = if index == 0 {
                let (c, at) = channel_at(buf, FRAGMENT_HEADER_SIZE)?;
                (Some(c), at)
            } else {
                (None, FRAGMENT_HEADER_SIZE)
            };
            let data = &buf[data_at..];
            if offset as u64 + data.len() as u64 > msg_size as u64 {
                return Err(PacketError::FragmentRange {
                    offset,
                    len: data.len(),
                    msg_size,
                });
            }
            Ok(Datagram::Fragment(Fragment {
                seq,
                msg_size,
                offset,
                index,
                count,
                channel,
                data,
            }))
        }
        magic => Err(PacketError::BadMagic { magic }),
    }
}

/// Check a channel name for publishing.
pub fn check_channel(channel: &str) -> Result<(), PacketError> {
    if channel.len() > MAX_CHANNEL_LEN {
        return Err(PacketError::BadChannel {
            channel: channel.to_string(),
            why: "longer than 63 bytes",
        });
    }
    if channel.as_bytes().contains(&0) {
        return Err(PacketError::BadChannel {
            channel: channel.to_string(),
            why: "contains NUL",
        });
    }
    Ok(())
}

/// Build the datagrams for one message: one `LC02` datagram when it fits
/// `max_datagram` bytes, else `LC03` fragments of at most `max_datagram`
/// bytes each. `max_datagram` is clamped to `[FRAGMENT_HEADER_SIZE + 65,
/// MAX_DATAGRAM_SIZE]`.
pub fn build_datagrams(
    channel: &str,
    seq: u32,
    payload: &[u8],
    max_datagram: usize,
) -> Result<Vec<Vec<u8>>, PacketError> {
    check_channel(channel)?;
    let max_datagram = max_datagram.clamp(
        FRAGMENT_HEADER_SIZE + MAX_CHANNEL_LEN + 2,
        MAX_DATAGRAM_SIZE,
    );
    let short_len = SHORT_HEADER_SIZE + channel.len() + 1 + payload.len();
    if short_len <= max_datagram {
        let mut d = Vec::with_capacity(short_len);
        d.extend_from_slice(&MAGIC_SHORT.to_be_bytes());
        d.extend_from_slice(&seq.to_be_bytes());
        d.extend_from_slice(channel.as_bytes());
        d.push(0);
        d.extend_from_slice(payload);
        return Ok(vec![d]);
    }
    let room = max_datagram - FRAGMENT_HEADER_SIZE;
    let total = channel.len() + 1 + payload.len();
    let count = total.div_ceil(room);
    let max_len = (u16::MAX as usize * room).min(u32::MAX as usize) - channel.len() - 1;
    if count > u16::MAX as usize || payload.len() > u32::MAX as usize {
        return Err(PacketError::MessageTooLarge {
            len: payload.len(),
            max: max_len,
        });
    }
    let mut out = Vec::with_capacity(count);
    let mut offset = 0usize;
    for index in 0..count {
        let mut d = Vec::with_capacity(max_datagram);
        let head = if index == 0 { channel.len() + 1 } else { 0 };
        let take = (room - head).min(payload.len() - offset);
        d.extend_from_slice(&MAGIC_LONG.to_be_bytes());
        d.extend_from_slice(&seq.to_be_bytes());
        d.extend_from_slice(&(payload.len() as u32).to_be_bytes());
        d.extend_from_slice(&(offset as u32).to_be_bytes());
        d.extend_from_slice(&(index as u16).to_be_bytes());
        d.extend_from_slice(&(count as u16).to_be_bytes());
        if index == 0 {
            d.extend_from_slice(channel.as_bytes());
            d.push(0);
        }
        d.extend_from_slice(&payload[offset..offset + take]);
        offset += take;
        out.push(d);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_roundtrip() {
        let d = build_datagrams("CH", 7, b"hello", MAX_DATAGRAM_SIZE).unwrap();
        assert_eq!(d.len(), 1);
        assert_eq!(&d[0][..4], b"LC02");
        assert_eq!(
            parse_datagram(&d[0]).unwrap(),
            Datagram::Short {
                seq: 7,
                channel: "CH",
                payload: b"hello"
            }
        );
    }

    #[test]
    fn fragments_cover_payload() {
        let payload: Vec<u8> = (0..200_000u32).map(|i| (i % 251) as u8).collect();
        let d = build_datagrams("BIG", 9, &payload, MAX_DATAGRAM_SIZE).unwrap();
        assert_eq!(d.len(), 4);
        let mut rebuilt = vec![0u8; payload.len()];
        for (i, dg) in d.iter().enumerate() {
            assert!(dg.len() <= MAX_DATAGRAM_SIZE);
            let Datagram::Fragment(f) = parse_datagram(dg).unwrap() else {
                panic!("not a fragment")
            };
            assert_eq!((f.seq, f.index as usize, f.count), (9, i, 4));
            assert_eq!(f.channel.is_some(), i == 0);
            rebuilt[f.offset as usize..f.offset as usize + f.data.len()].copy_from_slice(f.data);
        }
        assert_eq!(rebuilt, payload);
        // Exactly at the limit stays short; one more byte fragments.
        let fit = vec![0u8; MAX_DATAGRAM_SIZE - SHORT_HEADER_SIZE - 4];
        assert_eq!(
            build_datagrams("ABC", 0, &fit, MAX_DATAGRAM_SIZE)
                .unwrap()
                .len(),
            1
        );
        let over = vec![0u8; fit.len() + 1];
        assert_eq!(
            build_datagrams("ABC", 0, &over, MAX_DATAGRAM_SIZE)
                .unwrap()
                .len(),
            2
        );
    }

    #[test]
    fn rejects_bad_datagrams() {
        assert!(matches!(
            parse_datagram(b"LC02"),
            Err(PacketError::TooShort { .. })
        ));
        assert!(matches!(
            parse_datagram(b"XXXX\0\0\0\0a\0"),
            Err(PacketError::BadMagic { .. })
        ));
        let mut long = b"LC02\0\0\0\0".to_vec();
        long.extend_from_slice(&[b'a'; 64]);
        long.push(0);
        assert!(matches!(
            parse_datagram(&long),
            Err(PacketError::ChannelTooLong { .. })
        ));
        let mut ok63 = b"LC02\0\0\0\0".to_vec();
        ok63.extend_from_slice(&[b'a'; 63]);
        ok63.push(0);
        assert!(parse_datagram(&ok63).is_ok());
        // seq 1, msg_size 4, offset 2, fragment 1 of 1 (index out of range).
        let mut frag = Vec::new();
        frag.extend_from_slice(&MAGIC_LONG.to_be_bytes());
        frag.extend_from_slice(&[0, 0, 0, 1, 0, 0, 0, 4, 0, 0, 0, 2, 0, 1, 0, 1]);
        frag.extend_from_slice(b"abcd");
        assert!(matches!(
            parse_datagram(&frag),
            Err(PacketError::FragmentIndex { .. })
        ));
        // Fragment 1 of 2: 4 bytes at offset 2 overrun the 4-byte message.
        frag[18..20].copy_from_slice(&2u16.to_be_bytes());
        assert!(matches!(
            parse_datagram(&frag),
            Err(PacketError::FragmentRange { .. })
        ));
        assert!(build_datagrams(&"x".repeat(64), 0, b"", MAX_DATAGRAM_SIZE).is_err());
        assert!(build_datagrams("a\0b", 0, b"", MAX_DATAGRAM_SIZE).is_err());
    }
}
