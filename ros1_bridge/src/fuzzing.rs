//! Never-panic entry points over arbitrary bytes, for the property tests
//! (`tests/fuzz_props.rs`) and any longer fuzzing: the parsers a hostile peer or file reaches.
//! Each must return normally on any input; the only panics are assertions of invariants that
//! hold for every input (what decodes re-encodes stably).

use std::io::{BufReader, Cursor, Read, Write};

use crate::bag::{BagReader, BagWriter, Connection};
use crate::node::tcpros;
use crate::node::xmlrpc::{self, Value};
use crate::node::{TypeInfo, http, receive_topic};
use crate::wire::RosMessage;

/// A TCPROS connection header body (without its length prefix): parsing never panics, and a
/// parsed header encodes to a body that parses back to the same fields.
pub fn tcpros_header(data: &[u8]) {
    if let Ok(h) = tcpros::parse_header(data) {
        let fields: Vec<(&str, &str)> = h.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
        let bytes = tcpros::encode_header(&fields);
        let back = tcpros::read_header(&mut bytes.as_slice()).expect("encoded header parses");
        assert_eq!(back, h, "TCPROS header does not re-encode stably");
    }
}

/// A TCPROS byte stream: a length-prefixed header, then frames (at most 4 KiB each), read until
/// the bytes run out; every frame read re-frames to the bytes it came from.
pub fn tcpros_stream(data: &[u8]) {
    let mut r = data;
    if tcpros::read_header(&mut r).is_err() {
        return;
    }
    loop {
        let before = r;
        match tcpros::read_frame(&mut r, 4096) {
            Ok(f) => {
                let framed = tcpros::frame(&f);
                assert_eq!(&before[..framed.len()], &framed[..]);
            }
            Err(e) => {
                let _ = e.to_string();
                break;
            }
        }
    }
}

/// A stream that reads from `input` and swallows what is written.
struct Peer<'a> {
    input: &'a [u8],
    written: usize,
}

impl Read for Peer<'_> {
    fn read(&mut self, b: &mut [u8]) -> std::io::Result<usize> {
        self.input.read(b)
    }
}

impl Write for Peer<'_> {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.written += b.len();
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The subscriber side of a TCPROS connection fed `data` by a hostile publisher: the header
/// exchange, the md5sum check and the frames. Never panics; every message it hands over was a
/// whole frame of at most the limit.
pub fn subscriber(data: &[u8]) {
    let mut peer = Peer {
        input: data,
        written: 0,
    };
    let ty = TypeInfo::of::<crate::msgs::geometry_msgs::PoseStamped>();
    let mut n = 0u64;
    let end = receive_topic(&mut peer, "/fuzz", "/topic", &ty, 1024, &mut |m| {
        assert!(m.len() <= 1024);
        n += 1;
    });
    assert!(peer.written > 0, "the subscriber sends its header first");
    let _ = end.to_string();
    if let crate::node::SubscriberError::Closed { after }
    | crate::node::SubscriberError::Frame { after, .. } = end
    {
        assert_eq!(after, n);
    }
}

/// Re-encoding of a parsed XML-RPC value must be stable (doubles that are not finite encode as
/// 0, so values are compared in their encoded form).
fn check_value_stable(v: &Value) {
    let once = xmlrpc::method_response(v);
    let back = xmlrpc::parse_response(&once).expect("encoded response parses");
    assert_eq!(
        xmlrpc::method_response(&back),
        once,
        "XML-RPC value does not re-encode stably"
    );
}

/// An XML-RPC document (as text, invalid UTF-8 replaced): parsed as a call and as a response;
/// what parses re-encodes stably.
pub fn xmlrpc(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok((method, params)) = xmlrpc::parse_call(&text) {
        let once = xmlrpc::method_call(&method, &params);
        let (m2, p2) = xmlrpc::parse_call(&once).expect("encoded call parses");
        assert_eq!(m2, method.trim());
        assert_eq!(
            xmlrpc::method_call(&m2, &p2),
            once,
            "XML-RPC call does not re-encode stably"
        );
    }
    match xmlrpc::parse_response(&text) {
        Ok(v) => check_value_stable(&v),
        Err(e) => {
            let _ = e.to_string();
        }
    }
}

/// An HTTP request as the slave API server reads it: the header block, then the body.
pub fn http_request(data: &[u8]) {
    let mut r = BufReader::new(data);
    match http::read_head(&mut r) {
        Ok(Some(head)) => {
            assert!(!head.first.is_empty());
            if let Ok(body) = http::read_body(&mut r, head.content_length) {
                assert!(body.len() <= http::MAX_BODY);
                if let Some(n) = head.content_length {
                    assert_eq!(body.len(), n);
                }
            }
        }
        Ok(None) => {}
        Err(e) => {
            let _ = e.to_string();
        }
    }
}

/// Deserialize `data` as every message type this crate knows; what decodes re-encodes to the
/// same bytes.
pub fn ros_messages(data: &[u8]) {
    fn one<M: RosMessage>(data: &[u8]) {
        match M::deserialize(data) {
            Ok(m) => assert_eq!(m.serialize(), data, "{} does not re-encode", M::TYPE),
            Err(e) => {
                let _ = e.to_string();
            }
        }
    }
    use crate::msgs::*;
    one::<std_msgs::Header>(data);
    one::<geometry_msgs::PoseStamped>(data);
    one::<geometry_msgs::TwistStamped>(data);
    one::<nav_msgs::Odometry>(data);
    one::<umbrella_msgs::Dispatch>(data);
    one::<umbrella_msgs::PlanSummary>(data);
    one::<umbrella_msgs::TaskEvent>(data);
    one::<std_msgs_extra::StringMsg>(data);
    one::<visualization_msgs::MarkerArray>(data);
    one::<diagnostic_msgs::DiagnosticArray>(data);
}

/// A bag file held in memory: opened and read to the end, each message decoded by its type.
/// A bag that reads without error is written again by [`BagWriter`] (when the writer accepts
/// its connections) and must read back to the same messages.
pub fn bag(data: &[u8]) {
    let Ok(reader) = BagReader::from_bytes("fuzz.bag", data.to_vec()) else {
        return;
    };
    let _ = (reader.message_count(), reader.time_range(), reader.topics());
    let mut messages = Vec::new();
    for m in reader.messages() {
        match m {
            Ok(m) => {
                let _ = m.decode::<crate::msgs::geometry_msgs::PoseStamped>();
                let _ = m.decode::<crate::msgs::nav_msgs::Odometry>();
                let _ = m.decode::<crate::msgs::umbrella_msgs::Dispatch>();
                messages.push(m);
            }
            Err(e) => {
                assert!(e.to_string().contains("fuzz.bag"), "{e}");
                return;
            }
        }
    }
    // Write what was read, and read it back.
    let Ok(mut w) = BagWriter::new(Cursor::new(Vec::new())) else {
        return;
    };
    let mut ids = std::collections::BTreeMap::new();
    for m in &messages {
        let c: &Connection = &m.connection;
        let id = match ids.entry(c.id) {
            std::collections::btree_map::Entry::Occupied(e) => *e.get(),
            std::collections::btree_map::Entry::Vacant(e) => match w.add_connection_full(c.clone())
            {
                Ok(id) => *e.insert(id),
                Err(_) => return,
            },
        };
        if w.write(id, m.time, &m.data).is_err() {
            return;
        }
    }
    let Ok(out) = w.finish() else { return };
    let again = BagReader::from_bytes("rewritten.bag", out.into_inner())
        .expect("a bag the writer wrote opens");
    let back: Vec<_> = again
        .messages()
        .map(|m| m.expect("a bag the writer wrote reads"))
        .collect();
    assert_eq!(back.len(), messages.len());
    for (a, b) in messages.iter().zip(&back) {
        assert_eq!(
            (a.topic(), a.msg_type(), a.time),
            (b.topic(), b.msg_type(), b.time)
        );
        assert_eq!(a.data, b.data);
        assert_eq!(a.connection.md5sum, b.connection.md5sum);
    }
}
