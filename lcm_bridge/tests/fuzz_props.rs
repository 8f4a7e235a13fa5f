//! Property and fuzz tests: round trips of every generated type, and random
//! or mutated inputs to the datagram parser, the reassembler, every decoder
//! and the log reader, none of which may panic. About 150,000 cases in all;
//! `lcm_bridge/fuzz/` runs the same entry points under libFuzzer for longer.

use lcm_bridge::Lcm;
use lcm_bridge::codec::{LcmMessage, Sample, SampleRng};
use lcm_bridge::fuzzing;
use lcm_bridge::log::LogWriter;
use lcm_bridge::packet::{MAX_DATAGRAM_SIZE, build_datagrams};
use lcm_bridge::types::{ALL_TYPES, optitrack, umbrella, umbrella_test};
use proptest::prelude::*;
use std::fmt::Debug;
use std::net::SocketAddr;

/// Seeded mutations of a valid encoding: bit flips, byte overwrites,
/// truncation, extension, and 1/2/4/8-byte windows set to boundary values
/// (which hit length prefixes and array sizes).
fn mutate(rng: &mut SampleRng, input: &[u8]) -> Vec<u8> {
    let mut v = input.to_vec();
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        match rng.below(7) {
            0 if !v.is_empty() => {
                let i = rng.below(v.len() as u64) as usize;
                v[i] ^= 1 << rng.below(8);
            }
            1 if !v.is_empty() => {
                let i = rng.below(v.len() as u64) as usize;
                v[i] = rng.u8();
            }
            2 => {
                let keep = rng.below(v.len() as u64 + 1) as usize;
                v.truncate(keep);
            }
            3 => {
                for _ in 0..rng.below(16) {
                    v.push(rng.u8());
                }
            }
            4 | 5 if v.len() >= 8 => {
                let w = [1usize, 2, 4, 8][rng.below(4) as usize];
                let i = rng.below((v.len() - w + 1) as u64) as usize;
                let val: u64 = match rng.below(6) {
                    0 => 0,
                    1 => u64::MAX,
                    2 => 1 << (w * 8 - 1),
                    3 => (1 << (w * 8 - 1)) - 1,
                    4 => rng.below(300),
                    _ => rng.next_u64(),
                };
                let bytes = val.to_be_bytes();
                v[i..i + w].copy_from_slice(&bytes[8 - w..]);
            }
            _ if v.len() > 1 => {
                let i = rng.below(v.len() as u64) as usize;
                v.remove(i);
            }
            _ => v.push(0),
        }
    }
    v
}

fn roundtrip<T: LcmMessage + Sample + PartialEq + Debug>(seed: u64) {
    let mut rng = SampleRng::with_max_count(seed, 4);
    let v = T::sample(&mut rng);
    let bytes = v.encode();
    assert_eq!(&bytes[..8], &T::FINGERPRINT.to_be_bytes());
    let back = T::decode(&bytes).unwrap_or_else(|e| panic!("{}: {e}", T::LCM_NAME));
    assert_eq!(back, v);
    let (p, used) = T::decode_prefix(&[&bytes[..], b"tail"].concat()).unwrap();
    assert_eq!((p, used), (v, bytes.len()));
    // Every strict prefix fails cleanly.
    for cut in [0, 7, 8, bytes.len() / 2, bytes.len() - 1] {
        if cut < bytes.len() {
            assert!(T::decode(&bytes[..cut]).is_err());
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, failure_persistence: None, ..ProptestConfig::default() })]

    /// encode → decode is the identity for every generated type.
    #[test]
    fn roundtrip_every_type(seed in any::<u64>()) {
        roundtrip::<umbrella::Dispatch>(seed);
        roundtrip::<umbrella::PlanStep>(seed);
        roundtrip::<umbrella::PlanSummary>(seed);
        roundtrip::<umbrella::PlannerStatus>(seed);
        roundtrip::<umbrella::RobotStatus>(seed);
        roundtrip::<umbrella::TaskRelease>(seed);
        roundtrip::<umbrella::TaskReply>(seed);
        roundtrip::<umbrella::TaskRequest>(seed);
        roundtrip::<optitrack::OptitrackForceplate>(seed);
        roundtrip::<optitrack::OptitrackFrame>(seed);
        roundtrip::<optitrack::OptitrackMarker>(seed);
        roundtrip::<optitrack::OptitrackMarkerSet>(seed);
        roundtrip::<optitrack::OptitrackRigidBody>(seed);
        roundtrip::<optitrack::OptitrackSkeleton>(seed);
        roundtrip::<umbrella_test::AllTypes>(seed);
        roundtrip::<umbrella_test::Inner>(seed);
        roundtrip::<umbrella_test::Node>(seed);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, failure_persistence: None, ..ProptestConfig::default() })]

    /// Arbitrary bytes as a datagram never panic the receive path.
    #[test]
    fn random_datagrams_never_panic(data in proptest::collection::vec(any::<u8>(), 0..300)) {
        fuzzing::datagrams(&data);
    }

    /// Arbitrary bytes never panic any decoder, with or without a valid fingerprint.
    #[test]
    fn random_bytes_never_panic_decoders(data in proptest::collection::vec(any::<u8>(), 0..120)) {
        fuzzing::decoders(&data);
    }
}

#[test]
fn mutated_encodings_never_panic_decoders() {
    const CASES: usize = 60_000;
    let mut rng = SampleRng::new(0xdec0de);
    let (mut ok, mut err) = (0usize, 0usize);
    for i in 0..CASES {
        let t = &ALL_TYPES[i % ALL_TYPES.len()];
        let valid = (t.sample_encoded)(&mut rng);
        let bad = mutate(&mut rng, &valid);
        match (t.reencode)(&bad) {
            Ok(once) => {
                ok += 1;
                let twice = (t.reencode)(&once).unwrap();
                assert_eq!(once, twice, "{}: unstable re-encoding", t.lcm_name);
            }
            Err(e) => {
                err += 1;
                // Errors render with their location.
                assert!(!e.to_string().is_empty());
            }
        }
        let _ = (t.decode_body)(&bad);
        let other = &ALL_TYPES[rng.below(ALL_TYPES.len() as u64) as usize];
        let _ = (other.decode_body)(&bad[bad.len().min(8)..]);
    }
    assert_eq!(ok + err, CASES);
    assert!(
        err > CASES / 4,
        "mutations should mostly break messages ({ok} ok / {err} err)"
    );
}

#[test]
fn mutated_datagrams_never_panic_transport() {
    const CASES: usize = 30_000;
    let mut rng = SampleRng::new(0xda7a);
    let mut lcm = Lcm::new("memq://").unwrap();
    lcm.subscribe("CHAN.*").unwrap();
    lcm.subscribe_msg::<umbrella::Dispatch>("TYPED_.*").unwrap();
    let from: SocketAddr = "127.0.0.1:7667".parse().unwrap();
    let mut delivered = 0;
    for i in 0..CASES {
        let t = &ALL_TYPES[i % ALL_TYPES.len()];
        let mut payload = (t.sample_encoded)(&mut rng);
        if i % 50 == 0 {
            payload.extend(std::iter::repeat_n(
                0xab,
                70_000 + rng.below(70_000) as usize,
            ));
        }
        let channel = if i % 3 == 0 { "TYPED_X" } else { "CHAN" };
        let max = if i % 5 == 0 {
            300 + rng.below(2_000) as usize
        } else {
            MAX_DATAGRAM_SIZE
        };
        let mut dgs = build_datagrams(channel, i as u32, &payload, max).unwrap();
        if rng.below(3) == 0 {
            // Reorder or duplicate fragments.
            let n = dgs.len();
            dgs.swap(rng.below(n as u64) as usize, rng.below(n as u64) as usize);
            let d = dgs[0].clone();
            dgs.push(d);
        }
        for d in &dgs {
            let d = if rng.below(4) == 0 {
                mutate(&mut rng, d)
            } else {
                d.clone()
            };
            if lcm.inject_datagram(&d, from).is_some() {
                delivered += 1;
            }
        }
    }
    let s = lcm.stats();
    assert!(delivered > CASES / 3, "{s:?}");
    assert!(
        s.dropped_malformed > 0 && s.dropped_fingerprint > 0,
        "{s:?}"
    );
    eprintln!("{CASES} mutated message sets: {s:?}");
}

#[test]
fn mutated_logs_never_panic_reader() {
    const CASES: usize = 10_000;
    let mut rng = SampleRng::new(0x106);
    let mut w = LogWriter::new(Vec::new());
    for (i, t) in ALL_TYPES.iter().enumerate() {
        w.write_event(i as i64, t.lcm_name, &(t.sample_encoded)(&mut rng))
            .unwrap();
    }
    let log = w.into_inner().unwrap();
    for _ in 0..CASES {
        let bad = mutate(&mut rng, &log);
        fuzzing::log(&bad);
    }
}
