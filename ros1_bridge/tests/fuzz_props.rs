//! Property-based fuzzing of everything a hostile ROS peer or file reaches: the TCPROS header
//! parser and framing (and the subscriber side of a connection), the XML-RPC parser, the HTTP
//! request reader, the message decoders and the bag reader. Random and mutated inputs must
//! never panic, and what parses must re-encode stably (see [`ros1_bridge::fuzzing`]).
//!
//! Each target runs a few thousand cases by default; `PROPTEST_CASES` sets the count of every
//! target for long runs (`PROPTEST_CASES=1000000 cargo test --workspace --features milp --test
//! fuzz_props -- --test-threads 1 <target>`).

use std::io::Cursor;
use std::sync::OnceLock;

use proptest::prelude::*;
use proptest::sample::Index;
use ros1_bridge::fuzzing;
use ros1_bridge::msgs::geometry_msgs::PoseStamped;
use ros1_bridge::msgs::umbrella_msgs::Dispatch;
use ros1_bridge::node::tcpros;
use ros1_bridge::node::xmlrpc::{self, Value};
use ros1_bridge::{BagWriter, RosMessage, RosTime};

/// Cases per target: `PROPTEST_CASES` when set, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(default)
}

fn config(default: u32) -> ProptestConfig {
    ProptestConfig {
        cases: cases(default),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// One edit of a valid input: what it does, where, with which value.
#[derive(Debug, Clone)]
struct Edit {
    kind: u8,
    at: Index,
    value: u64,
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(
        (any::<u8>(), any::<Index>(), any::<u64>()).prop_map(|(kind, at, value)| Edit {
            kind,
            at,
            value,
        }),
        1..6,
    )
}

/// Apply edits: bit flips, byte overwrites, truncation, insertion, deletion, and 1/2/4/8-byte
/// little-endian windows set to boundary values (length prefixes and counts).
fn mutate(input: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut v = input.to_vec();
    for e in edits {
        if v.is_empty() {
            v.push(e.value as u8);
            continue;
        }
        let i = e.at.index(v.len());
        match e.kind % 8 {
            0 => v[i] ^= 1 << (e.value % 8),
            1 => v[i] = e.value as u8,
            2 => v.truncate(i),
            3 => {
                let n = (e.value % 16) as usize;
                let bytes = e.value.to_le_bytes();
                for k in 0..n {
                    v.insert(i, bytes[k % 8]);
                }
            }
            4 => {
                let n = ((e.value % 16) as usize).min(v.len() - i);
                v.drain(i..i + n);
            }
            _ => {
                let w = [1usize, 2, 4, 8][(e.value % 4) as usize];
                if v.len() >= w {
                    let i = i.min(v.len() - w);
                    let val: u64 = match (e.value >> 2) % 6 {
                        0 => 0,
                        1 => u64::MAX,
                        2 => 1 << (w * 8 - 1),
                        3 => (e.value >> 8) % 300,
                        4 => (1 << (w * 8 - 1)) - 1,
                        _ => e.value >> 5,
                    };
                    v[i..i + w].copy_from_slice(&val.to_le_bytes()[..w]);
                }
            }
        }
    }
    v
}

fn bytes(max: usize) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), 0..max)
}

fn valid_header() -> Vec<u8> {
    tcpros::encode_header(&[
        ("callerid", "/vrpn"),
        ("topic", "/vrpn_client_node/a1/pose"),
        ("md5sum", PoseStamped::MD5),
        ("type", PoseStamped::TYPE),
        ("latching", "0"),
    ])
}

fn valid_stream() -> Vec<u8> {
    let mut s = valid_header();
    let mut m = PoseStamped::default();
    for i in 0..3 {
        m.header.seq = i;
        m.header.frame_id = "world".into();
        s.extend(tcpros::frame(&m.serialize()));
    }
    s
}

fn sample_values() -> Vec<Value> {
    vec![
        Value::from("/umbrella"),
        Value::Int(-3),
        Value::Array(vec![Value::Array(vec!["TCPROS".into()])]),
        Value::Struct(vec![("a<b".into(), Value::Double(1.5))]),
        Value::Bool(true),
        Value::from("x & y <z>\r\n"),
        Value::Base64("aGk=".into()),
        Value::Nil,
    ]
}

/// XML-ish text: tokens of the XML-RPC vocabulary, entities and odd characters.
fn xmlish() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("<methodCall>".to_string()),
        Just("</methodCall>".to_string()),
        Just("<methodResponse>".to_string()),
        Just("</methodResponse>".to_string()),
        Just("<methodName>".to_string()),
        Just("</methodName>".to_string()),
        Just("<params>".to_string()),
        Just("</params>".to_string()),
        Just("<param>".to_string()),
        Just("</param>".to_string()),
        Just("<value>".to_string()),
        Just("</value>".to_string()),
        Just("<array><data>".to_string()),
        Just("</data></array>".to_string()),
        Just("<struct>".to_string()),
        Just("</struct>".to_string()),
        Just("<member><name>".to_string()),
        Just("</name>".to_string()),
        Just("</member>".to_string()),
        Just("<i4>".to_string()),
        Just("</i4>".to_string()),
        Just("<double>".to_string()),
        Just("</double>".to_string()),
        Just("<boolean>".to_string()),
        Just("</boolean>".to_string()),
        Just("<string>".to_string()),
        Just("</string>".to_string()),
        Just("<base64>".to_string()),
        Just("</base64>".to_string()),
        Just("<nil/>".to_string()),
        Just("<string/>".to_string()),
        Just("<fault>".to_string()),
        Just("</fault>".to_string()),
        Just("<?xml version='1.0'?>".to_string()),
        Just("<!-- c -->".to_string()),
        Just("&amp;".to_string()),
        Just("&#x1F980;".to_string()),
        Just("&#0;".to_string()),
        Just("&#xD800;".to_string()),
        Just("&bogus;".to_string()),
        Just("faultCode".to_string()),
        Just("1e309".to_string()),
        Just("-2147483648".to_string()),
        Just("NaN".to_string()),
        "[ a-z0-9<>/&;#=\"'\\.\\-]{0,6}",
        "\\PC{0,3}",
    ];
    prop::collection::vec(token, 0..40).prop_map(|t| t.concat())
}

/// HTTP-ish requests: request lines, headers (Content-Length especially), blank lines, bodies.
fn httpish() -> impl Strategy<Value = Vec<u8>> {
    let token = prop_oneof![
        Just(b"POST / HTTP/1.1\r\n".to_vec()),
        Just(b"GET / HTTP/1.0\r\n".to_vec()),
        Just(b"Host: x\r\n".to_vec()),
        Just(b"Content-Length: 5\r\n".to_vec()),
        Just(b"content-length:0\r\n".to_vec()),
        Just(b"Content-Length: 99999999999999999999\r\n".to_vec()),
        Just(b"Content-Length: 16777217\r\n".to_vec()),
        Just(b"Content-Length: -1\r\n".to_vec()),
        Just(b"\r\n".to_vec()),
        Just(b"\n".to_vec()),
        Just(b"hello".to_vec()),
        Just(vec![0xff, 0xfe]),
        prop::collection::vec(any::<u8>(), 0..12),
    ];
    prop::collection::vec(token, 0..16).prop_map(|t| t.concat())
}

/// A small bag: two connections (one latched), several chunks, then the index.
fn valid_bag() -> &'static [u8] {
    static BAG: OnceLock<Vec<u8>> = OnceLock::new();
    BAG.get_or_init(|| {
        let mut w = BagWriter::new(Cursor::new(Vec::new()))
            .unwrap()
            .with_chunk_threshold(600);
        let p = w
            .add_connection_for::<PoseStamped>("/vrpn_client_node/a1/pose", false)
            .unwrap();
        let d = w
            .add_connection_for::<Dispatch>("/uav1/umbrella/dispatch", true)
            .unwrap();
        for i in 0..12u32 {
            let mut m = PoseStamped::default();
            m.header.seq = i;
            m.header.stamp = RosTime::new(100 + i, 5);
            m.header.frame_id = "world".into();
            m.pose.position.x = i as f64 * 0.5;
            w.write_message(p, m.header.stamp, &m).unwrap();
            if i % 4 == 0 {
                let disp = Dispatch {
                    robot: "uav1".into(),
                    ..Dispatch::default()
                };
                w.write_message(d, RosTime::new(100 + i, 7), &disp).unwrap();
            }
        }
        w.finish().unwrap().into_inner()
    })
}

proptest! {
    #![proptest_config(config(5_000))]

    /// Arbitrary TCPROS header bodies.
    #[test]
    fn tcpros_headers_never_panic(data in bytes(200)) {
        fuzzing::tcpros_header(&data);
    }

    /// Mutated valid TCPROS headers (body only) parse or fail cleanly, and re-encode stably.
    #[test]
    fn mutated_tcpros_headers_never_panic(e in edits()) {
        fuzzing::tcpros_header(&mutate(&valid_header()[4..], &e));
    }

    /// Arbitrary and mutated TCPROS streams (header, then frames).
    #[test]
    fn tcpros_streams_never_panic(data in bytes(300), e in edits()) {
        fuzzing::tcpros_stream(&data);
        fuzzing::tcpros_stream(&mutate(&valid_stream(), &e));
    }

    /// A hostile publisher on the other end of a subscriber connection.
    #[test]
    fn hostile_publishers_never_panic_the_subscriber(data in bytes(300), e in edits()) {
        fuzzing::subscriber(&data);
        fuzzing::subscriber(&mutate(&valid_stream(), &e));
    }

    /// XML-ish documents parse as calls and responses or fail cleanly.
    #[test]
    fn xmlrpc_documents_never_panic(doc in xmlish()) {
        fuzzing::xmlrpc(doc.as_bytes());
    }

    /// Mutated valid calls, responses and faults.
    #[test]
    fn mutated_xmlrpc_never_panic(which in 0..3u8, e in edits()) {
        let doc = match which {
            0 => xmlrpc::method_call("requestTopic", &sample_values()),
            1 => xmlrpc::method_response(&Value::Array(sample_values())),
            _ => xmlrpc::fault_response(-1, "no <such> & method"),
        };
        fuzzing::xmlrpc(&mutate(doc.as_bytes(), &e));
    }

    /// HTTP requests as the slave API server reads them.
    #[test]
    fn http_requests_never_panic(req in httpish()) {
        fuzzing::http_request(&req);
    }

    /// Arbitrary and mutated serialized messages through every decoder.
    #[test]
    fn ros_messages_never_panic(data in bytes(200), e in edits()) {
        fuzzing::ros_messages(&data);
        let mut m = PoseStamped::default();
        m.header.frame_id = "map".into();
        fuzzing::ros_messages(&mutate(&m.serialize(), &e));
        let d = Dispatch {
            robot: "ugv2".into(),
            group: vec!["ugv2".into(), "uav1".into()],
            ..Dispatch::default()
        };
        fuzzing::ros_messages(&mutate(&d.serialize(), &e));
    }

    /// Mutated bags: open and read to the end, or fail with an error naming the file; a bag
    /// that reads is written again and reads back the same.
    #[test]
    fn mutated_bags_never_panic_the_reader(e in edits()) {
        fuzzing::bag(&mutate(valid_bag(), &e));
    }

    /// Bags truncated anywhere.
    #[test]
    fn truncated_bags_never_panic_the_reader(at in any::<Index>()) {
        let bag = valid_bag();
        fuzzing::bag(&bag[..at.index(bag.len())]);
    }

    /// Garbage after a valid format line.
    #[test]
    fn random_bags_never_panic_the_reader(data in bytes(300)) {
        let mut b = ros1_bridge::bag::BAG_MAGIC.to_vec();
        b.extend_from_slice(&data);
        fuzzing::bag(&b);
    }
}

#[test]
fn the_valid_inputs_are_valid() {
    // The mutation bases must parse, or the mutated targets test nothing.
    assert_eq!(
        tcpros::parse_header(&valid_header()[4..]).unwrap()["md5sum"],
        PoseStamped::MD5
    );
    let r = ros1_bridge::BagReader::from_bytes("base.bag", valid_bag().to_vec()).unwrap();
    assert_eq!(r.messages().count(), 15);
    assert!(r.chunks().len() >= 3, "{:?}", r.chunks());
    assert!(xmlrpc::parse_call(&xmlrpc::method_call("x", &sample_values())).is_ok());
    fuzzing::bag(valid_bag());
    fuzzing::tcpros_stream(&valid_stream());
    fuzzing::subscriber(&valid_stream());
}
