//! Property and fuzz tests: round trips of every generated type, size members
//! derived from their arrays on encoding, and random or mutated inputs to the
//! datagram parser, the reassembler, every decoder and the log reader, none of
//! which may panic.
//!
//! Each target runs a few thousand cases by default (seconds); `PROPTEST_CASES`
//! sets the count of every target (the hand-rolled mutation loops scale with
//! it too), for long runs: `PROPTEST_CASES=1000000 cargo test --workspace
//! --features milp --test fuzz_props`. `lcm_bridge/fuzz/` runs the same
//! entry points ([`lcm_bridge::fuzzing`]) under libFuzzer.

use lcm_bridge::Lcm;
use lcm_bridge::codec::{LcmMessage, Sample, SampleRng};
use lcm_bridge::fuzzing;
use lcm_bridge::log::LogWriter;
use lcm_bridge::packet::{MAX_DATAGRAM_SIZE, build_datagrams};
use lcm_bridge::types::{ALL_TYPES, optitrack, umbrella, umbrella_test};
use proptest::prelude::*;
use std::fmt::Debug;
use std::net::SocketAddr;

/// Cases per target: `PROPTEST_CASES` when set, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(default)
}

/// Cases of a hand-rolled loop whose default is `default`: scaled like [`cases`].
fn loop_cases(default: usize) -> usize {
    match std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
    {
        Some(n) => n.max(1),
        None => default,
    }
}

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
    #![proptest_config(ProptestConfig { cases: cases(300), failure_persistence: None, ..ProptestConfig::default() })]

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
    #![proptest_config(ProptestConfig { cases: cases(5_000), failure_persistence: None, ..ProptestConfig::default() })]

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

    /// Arbitrary fragment sets keep the reassembler inside its limits.
    #[test]
    fn random_fragments_keep_reassembly_bounded(data in proptest::collection::vec(any::<u8>(), 0..600)) {
        fuzzing::fragments(&data);
    }

}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(2_000), failure_persistence: None, ..ProptestConfig::default() })]

    /// Arbitrary bytes as an event log never panic the reader.
    #[test]
    fn random_logs_never_panic_reader(data in proptest::collection::vec(any::<u8>(), 0..400)) {
        fuzzing::log(&data);
    }

    /// A size member set by hand to anything is ignored: what is sent is
    /// what the arrays hold, byte for byte what a consistent value encodes to.
    #[test]
    fn hand_set_sizes_are_derived_from_the_arrays(seed in any::<u64>(), junk in any::<[i32; 4]>()) {
        hand_set_sizes(seed, junk);
    }
}

fn hand_set_sizes(seed: u64, junk: [i32; 4]) {
    let mut rng = SampleRng::with_max_count(seed, 4);
    fn check<T: LcmMessage + Sample + Clone + PartialEq + Debug>(
        rng: &mut SampleRng,
        spoil: impl Fn(&mut T),
    ) {
        let good = T::sample(rng);
        let mut bad = good.clone();
        spoil(&mut bad);
        let bytes = bad
            .try_encode()
            .expect("hand-set sizes never make encoding fail");
        assert_eq!(bytes, good.encode(), "{}", T::LCM_NAME);
        assert_eq!(bad.encode(), bytes);
        assert_eq!(T::decode(&bytes).unwrap(), good, "{}", T::LCM_NAME);
    }
    let [a, b, c, d] = junk;
    check::<umbrella::Dispatch>(&mut rng, |v| v.num_group = a);
    check::<umbrella::PlanSummary>(&mut rng, |v| {
        v.num_robots = a;
        v.num_steps = b;
    });
    check::<umbrella::PlannerStatus>(&mut rng, |v| v.num_bodies = c);
    check::<optitrack::OptitrackFrame>(&mut rng, |v| {
        v.num_rigid_bodies = a;
        v.num_skeletons = b;
        v.num_other_markers = c;
        v.num_marker_sets = d;
        for r in &mut v.rigid_bodies {
            r.num_markers = d.wrapping_add(1);
        }
    });
    check::<umbrella_test::AllTypes>(&mut rng, |v| {
        v.n = a;
        v.m = b as i16;
        v.k = c as i8;
        v.tree.num_children = d as i8;
    });
}

#[test]
fn wrong_size_fields_encode_what_the_arrays_hold() {
    // Before size members were derived, each of these panicked in encode().
    let d = umbrella::Dispatch {
        robot: "uav1".into(),
        num_group: 5,
        group: vec!["uav1".into(), "uav2".into()],
        ..Default::default()
    };
    let back = umbrella::Dispatch::decode(&d.encode()).unwrap();
    assert_eq!((back.num_group, back.group), (2, d.group.clone()));
    let s = umbrella::PlannerStatus {
        num_bodies: -1,
        body_names: vec!["a".into()],
        staleness_s: vec![0.5],
        stale: vec![false],
        ..Default::default()
    };
    assert_eq!(
        umbrella::PlannerStatus::decode(&s.encode())
            .unwrap()
            .num_bodies,
        1
    );
}

#[test]
fn unrepresentable_values_are_typed_errors() {
    // Arrays sized by one member with different lengths: no size fits both.
    let s = umbrella::PlannerStatus {
        body_names: vec!["a".into(), "b".into()],
        staleness_s: vec![0.5],
        stale: vec![false, true],
        ..Default::default()
    };
    let e = s.try_encode().unwrap_err();
    assert!(
        matches!(
            e,
            lcm_bridge::EncodeError::SizeConflict {
                first_len: 2,
                len: 1,
                ..
            }
        ),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.contains("umbrella.planner_status_t.num_bodies")
            && text.contains("body_names has 2")
            && text.contains("staleness_s has 1"),
        "{text}"
    );
    // Rows of a 2-D array that disagree.
    let a = umbrella_test::AllTypes {
        flags: vec![true, false],
        many: vec![Default::default(), Default::default()],
        names: vec![vec!["x".into()], vec![]],
        grid: vec![[0; 3]],
        cols: [vec![1.0], vec![2.0]],
        ..Default::default()
    };
    let e = a.try_encode().unwrap_err();
    assert!(e.to_string().contains("umbrella_test.all_types_t.m"), "{e}");
    // More elements than the size member's type counts.
    let n = umbrella_test::Node {
        children: vec![umbrella_test::Node::default(); 200],
        ..Default::default()
    };
    let e = n.try_encode().unwrap_err();
    assert!(
        matches!(
            e,
            lcm_bridge::EncodeError::SizeOverflow {
                len: 200,
                size_type: "int8_t",
                ..
            }
        ),
        "{e}"
    );
    let n = umbrella_test::Node {
        children: vec![umbrella_test::Node::default(); 127],
        ..Default::default()
    };
    assert_eq!(
        umbrella_test::Node::decode(&n.encode())
            .unwrap()
            .num_children,
        127
    );
}

/// The cargo-fuzz crate needs nightly, so CI does not build it; this keeps it in
/// step with the library: every target is listed in `fuzz/Cargo.toml` and calls
/// one of the entry points below, which must keep the `fn(&[u8])` signature.
#[test]
fn fuzz_targets_match_the_entry_points() {
    type EntryPoint = (&'static str, fn(&[u8]));
    let entry_points: [EntryPoint; 4] = [
        ("decoders", fuzzing::decoders),
        ("datagrams", fuzzing::datagrams),
        ("log", fuzzing::log),
        ("fragments", fuzzing::fragments),
    ];
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let manifest = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
    let mut targets: Vec<String> = std::fs::read_dir(dir.join("fuzz_targets"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    targets.sort();
    let mut names: Vec<&str> = entry_points.iter().map(|(n, _)| *n).collect();
    names.sort();
    assert_eq!(
        targets,
        names.iter().map(|n| format!("{n}.rs")).collect::<Vec<_>>()
    );
    for (name, f) in entry_points {
        let src =
            std::fs::read_to_string(dir.join("fuzz_targets").join(format!("{name}.rs"))).unwrap();
        assert!(src.contains("#![no_main]"), "{name}");
        assert!(
            src.contains(&format!("lcm_bridge::fuzzing::{name}(data);"))
                && src.contains("libfuzzer_sys::fuzz_target!(|data: &[u8]|"),
            "fuzz/fuzz_targets/{name}.rs must call lcm_bridge::fuzzing::{name}(data)"
        );
        assert!(
            manifest.contains(&format!(
                "[[bin]]\nname = \"{name}\"\npath = \"fuzz_targets/{name}.rs\""
            )),
            "fuzz/Cargo.toml lacks the [[bin]] of {name}"
        );
        f(b"");
        f(&[0xff; 64]);
    }
}

#[test]
fn mutated_encodings_never_panic_decoders() {
    let cases = loop_cases(20_000);
    let mut rng = SampleRng::new(0xdec0de);
    let (mut ok, mut err) = (0usize, 0usize);
    for i in 0..cases {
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
    assert_eq!(ok + err, cases);
    assert!(
        cases < 1000 || err > cases / 4,
        "mutations should mostly break messages ({ok} ok / {err} err)"
    );
}

#[test]
fn mutated_datagrams_never_panic_transport() {
    let cases = loop_cases(10_000);
    let mut rng = SampleRng::new(0xda7a);
    let mut lcm = Lcm::new("memq://").unwrap();
    lcm.subscribe("CHAN.*").unwrap();
    lcm.subscribe_msg::<umbrella::Dispatch>("TYPED_.*").unwrap();
    let from: SocketAddr = "127.0.0.1:7667".parse().unwrap();
    let mut delivered = 0;
    for i in 0..cases {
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
    assert!(cases < 1000 || delivered > cases / 3, "{s:?}");
    assert!(
        cases < 1000 || (s.dropped_malformed > 0 && s.dropped_fingerprint > 0),
        "{s:?}"
    );
    eprintln!("{cases} mutated message sets: {s:?}");
}

#[test]
fn mutated_logs_never_panic_reader() {
    let cases = loop_cases(2_000);
    let mut rng = SampleRng::new(0x106);
    let mut w = LogWriter::new(Vec::new());
    for (i, t) in ALL_TYPES.iter().enumerate() {
        w.write_event(i as i64, t.lcm_name, &(t.sample_encoded)(&mut rng))
            .unwrap();
    }
    let log = w.into_inner().unwrap();
    for _ in 0..cases {
        let bad = mutate(&mut rng, &log);
        fuzzing::log(&bad);
    }
}
