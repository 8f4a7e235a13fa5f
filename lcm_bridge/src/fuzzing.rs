//! Entry points shared by the property tests and the `cargo fuzz` targets in
//! `lcm_bridge/fuzz/`. Each takes arbitrary bytes and must never panic; the
//! only panics are assertions of invariants that hold for any input.

use crate::Lcm;
use crate::log::{LogReader, Resync};
use crate::types::ALL_TYPES;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};

/// Run `data` through every generated decoder: as a full message, as a
/// message with each type's fingerprint put in front (to get past the
/// fingerprint check), and as a bare body. A successful decode must
/// re-encode to a stable byte string (decode ∘ encode is the identity on
/// encoder output).
pub fn decoders(data: &[u8]) {
    let mut buf = Vec::with_capacity(data.len() + 8);
    for t in ALL_TYPES {
        check_reencode(t, data);
        buf.clear();
        buf.extend_from_slice(&t.fingerprint.to_be_bytes());
        buf.extend_from_slice(data);
        check_reencode(t, &buf);
        let _ = (t.decode_body)(data);
    }
}

fn check_reencode(t: &crate::codec::TypeInfo, data: &[u8]) {
    if let Ok(once) = (t.reencode)(data) {
        let twice = (t.reencode)(&once).expect("re-encoded message must decode");
        assert_eq!(once, twice, "{}: re-encoding is not stable", t.lcm_name);
    }
}

/// Feed `data` as datagrams into a receiving [`Lcm`] subscribed to every
/// channel. The bytes are split into datagrams at `0xff 0xfe` markers so one
/// input can hold several fragments of one message.
pub fn datagrams(data: &[u8]) {
    let Ok(mut lcm) = Lcm::new("memq://") else {
        return;
    };
    if lcm.subscribe(".*").is_err() {
        return;
    }
    let from = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 7667));
    let mut rest = data;
    loop {
        let cut = rest.windows(2).position(|w| w == [0xff, 0xfe]);
        let (dg, next) = match cut {
            Some(i) => (&rest[..i], Some(&rest[i + 2..])),
            None => (rest, None),
        };
        if let Some(m) = lcm.inject_datagram(dg, from) {
            assert!(m.channel.len() <= crate::packet::MAX_CHANNEL_LEN);
        }
        match next {
            Some(n) => rest = n,
            None => break,
        }
    }
    let s = lcm.stats();
    assert!(s.delivered <= s.received);
}

/// Read `data` as an event log with both resync policies.
pub fn log(data: &[u8]) {
    for policy in [Resync::Strict, Resync::Scan] {
        let mut r = LogReader::new(data).with_resync(policy);
        let mut last = 0u64;
        for e in r.by_ref().flatten() {
            assert!(e.offset >= last);
            last = e.offset;
        }
        assert!(r.offset() <= data.len() as u64);
    }
}

/// Drive a [`Reassembler`](crate::fragments::Reassembler) with small limits through fragments
/// described by `data`, 9 bytes each plus their payload: sender, sequence number, message size
/// (u16), fragment count, index, offset (u16), payload length, milliseconds to advance the
/// clock. Each is built into an `LC03` datagram and parsed first, as the receive path does.
/// The reassembler's bounds must hold after every fragment, and a completed message must have
/// the size its fragments declared.
pub fn fragments(data: &[u8]) {
    use crate::fragments::{FragmentOutcome, Reassembler, ReassemblyLimits};
    use crate::packet::{Datagram, MAGIC_LONG, parse_datagram};
    use std::time::{Duration, Instant};

    let limits = ReassemblyLimits {
        max_message_size: 3000,
        max_pending_bytes: 5000,
        max_pending: 3,
        timeout: Duration::from_millis(40),
    };
    let mut r = Reassembler::new(limits);
    let mut now = Instant::now();
    let mut rest = data;
    while rest.len() >= 9 {
        let (h, tail) = rest.split_at(9);
        let len = (h[8] as usize).min(tail.len());
        let (payload, tail) = tail.split_at(len);
        rest = tail;
        let from = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::new(10, 0, 0, h[0] % 3), 7667));
        let seq = u32::from(h[1] % 4);
        let msg_size = u32::from(u16::from_be_bytes([h[2], h[3]])) % 4000;
        let count = u16::from(h[4] % 8) + 1;
        let index = u16::from(h[5]) % (count + 1); // sometimes out of range
        let offset = u32::from(u16::from_be_bytes([h[6], h[7]])) % 4000;
        now += Duration::from_millis(u64::from(h[8] % 16));
        let mut dg = Vec::with_capacity(20 + 4 + payload.len());
        dg.extend_from_slice(&MAGIC_LONG.to_be_bytes());
        dg.extend_from_slice(&seq.to_be_bytes());
        dg.extend_from_slice(&msg_size.to_be_bytes());
        dg.extend_from_slice(&offset.to_be_bytes());
        dg.extend_from_slice(&index.to_be_bytes());
        dg.extend_from_slice(&count.to_be_bytes());
        if index == 0 {
            dg.extend_from_slice(b"CH\0");
        }
        dg.extend_from_slice(payload);
        let Ok(Datagram::Fragment(f)) = parse_datagram(&dg) else {
            continue;
        };
        match r.push(from, &f, now) {
            FragmentOutcome::Complete {
                payload, seq: s, ..
            } => {
                assert_eq!(payload.len(), msg_size as usize);
                assert!(payload.len() <= limits.max_message_size);
                assert_eq!(s, seq);
            }
            FragmentOutcome::Pending
            | FragmentOutcome::Duplicate
            | FragmentOutcome::Oversized
            | FragmentOutcome::Malformed => {}
        }
        assert!(r.pending() <= limits.max_pending, "{r:?}");
        assert!(r.buffered_bytes() <= limits.max_pending_bytes, "{r:?}");
    }
    r.expire(now + Duration::from_secs(1));
    assert_eq!((r.pending(), r.buffered_bytes()), (0, 0));
}
