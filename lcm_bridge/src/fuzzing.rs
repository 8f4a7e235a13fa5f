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
